"""The harness on cheap episodes: a DMC task scored by the random agent."""

import json
import sys
import textwrap

import numpy as np
import pytest

from cortexmt.agents import list_agents, load_agent
from cortexmt.evaluation import EvalConfig, EvaluationError, evaluate
from cortexmt.journal import JournalError

TASK = "dmc-reacher-easy"


def _config(**kwargs) -> EvalConfig:
    defaults = {"agent": "random", "tasks": (TASK,), "split": "val", "episodes": 3, "batch_size": 2}
    return EvalConfig(**{**defaults, **kwargs})


def _scores(results) -> list[float]:
    return [e["score"] for e in results["tasks"][TASK]["episodes"]]


def test_builtin_agents_are_registered():
    assert {"random", "random-pixels", "expert"} <= set(list_agents())
    with pytest.raises(KeyError, match="registered agents: .*random"):
        load_agent("no-such-agent")


def test_same_agent_and_seeds_give_identical_scores(tmp_path):
    first = evaluate(_config(), tmp_path / "a.json", progress=False)
    second = evaluate(_config(batch_size=1, workers=2), tmp_path / "b.json", progress=False)
    assert _scores(first) == _scores(second)  # batching and processes change nothing
    assert [e["seed"] for e in first["tasks"][TASK]["episodes"]] == [400, 401, 402]
    assert first["aggregates"] == {}  # one task completes no aggregate
    assert json.loads((tmp_path / "a.json").read_text())["command"] == ""
    assert not list(tmp_path.glob("*.partial.jsonl"))


def test_resume_keeps_finished_batches(tmp_path):
    out = tmp_path / "r.json"
    reference = evaluate(_config(), tmp_path / "ref.json", progress=False)
    journal = out.with_name(out.name + ".partial.jsonl")
    marked = [dict(e, score=42.0) for e in reference["tasks"][TASK]["episodes"][:2]]
    journal.write_text(
        json.dumps({"fingerprint": _config().fingerprint()})
        + "\n"
        + json.dumps({"task": TASK, "seeds": [400, 401], "episodes": marked})
        + "\n"
        + '{"task": "dmc-reacher-easy", "seeds": [402], "epis'  # cut by the interruption
    )
    resumed = evaluate(_config(), out, progress=False)
    # the journalled batch was not recomputed; the cut one was
    assert _scores(resumed) == [42.0, 42.0, _scores(reference)[2]]
    assert not journal.exists()


def test_a_journal_from_another_run_is_refused(tmp_path):
    out = tmp_path / "r.json"
    out.with_name(out.name + ".partial.jsonl").write_text(
        json.dumps({"fingerprint": _config(episodes=2).fingerprint()}) + "\n"
    )
    with pytest.raises(JournalError, match="belongs to a different run"):
        evaluate(_config(), out, progress=False)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"split": "train"}, "split must be one of"),
        ({"episodes": 101}, "episodes must be in 1..100"),
        ({"tasks": ("no-such-task",)}, "unknown CortexMT task"),
    ],
)
def test_bad_configs(change, message):
    with pytest.raises((ValueError, KeyError), match=message):
        _config(**change)


AGENT_MODULE = '''
import numpy as np
from cortexmt.agents import Agent


class ZeroAgent(Agent):
    """A third-party agent: pixels in, zero actions out."""

    def __init__(self, checkpoint=None):
        self.seen = None

    def reset(self, task, seeds, simulators=None):
        self.task = task

    def act(self, observations):
        assert observations["pixels"].shape[1:] == (3, 96, 96, 3)
        return np.zeros((len(observations["proprio"]), 30))


class BrokenAgent(ZeroAgent):
    needs_pixels = False

    def act(self, observations):
        return np.full((len(observations["proprio"]), {width}), {value})
'''


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    """A package that registers agents through entry points, as a user's would."""
    import importlib

    def install(width=30, value="0.0"):
        package = tmp_path / "site"
        package.mkdir(exist_ok=True)
        (package / "my_agents.py").write_text(AGENT_MODULE.format(width=width, value=value))
        info = package / "my_agents-1.0.dist-info"
        info.mkdir(exist_ok=True)
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-agents\nVersion: 1.0\n")
        (info / "entry_points.txt").write_text(
            textwrap.dedent(
                """
                [cortexmt.agents]
                zero = my_agents:ZeroAgent
                broken = my_agents:BrokenAgent
                """
            )
        )
        monkeypatch.syspath_prepend(str(package))
        sys.modules.pop("my_agents", None)
        importlib.invalidate_caches()

    return install


def test_third_party_agent_registered_by_entry_point_is_evaluated(third_party, tmp_path):
    third_party()
    assert "zero" in list_agents()
    results = evaluate(_config(agent="zero", episodes=2), tmp_path / "z.json", progress=False)
    assert results["needs_pixels"] and not results["privileged"]
    assert len(results["tasks"][TASK]["episodes"]) == 2


@pytest.mark.parametrize(
    "width, value, message",
    [
        (29, "0.0", r"actions of shape \(2, 29\), expected \(2, 30\)"),
        (30, "float('nan')", "non-finite"),
    ],
)
def test_misbehaving_agent_stops_the_run(third_party, tmp_path, width, value, message):
    third_party(width=width, value=value)
    with pytest.raises(EvaluationError, match=rf"agent 'broken' on {TASK}, step 0: {message}"):
        evaluate(_config(agent="broken", episodes=2), tmp_path / "b.json", progress=False)
    assert not (tmp_path / "b.json").exists()


def test_expert_agent_is_privileged_and_scores_metaworld(tmp_path):
    config = _config(agent="expert", tasks=("metaworld-drawer-open",), episodes=2)
    results = evaluate(config, tmp_path / "e.json", progress=False)
    assert results["privileged"]
    assert results["tasks"]["metaworld-drawer-open"]["mean"] == 100.0


def test_video_is_written_for_the_first_episode(tmp_path):
    evaluate(
        _config(episodes=2, video_dir=str(tmp_path / "v")), tmp_path / "r.json", progress=False
    )
    videos = list((tmp_path / "v").glob("*.mp4"))
    assert [v.name for v in videos] == [f"random_{TASK}_seed400.mp4"]
    assert videos[0].stat().st_size > 1000
    import imageio.v3 as iio

    assert len(iio.imread(videos[0])) == 501  # the reset frame and one per step
    assert np.asarray(iio.imread(videos[0])[0]).shape[-1] == 3


def test_workers_share_the_cores_unless_the_user_chose(monkeypatch):
    import os

    import torch  # a hard dependency: a broken install fails here, it does not skip

    from cortexmt.evaluation import share_cores

    before = torch.get_num_threads()
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("MKL_NUM_THREADS", raising=False)
    try:
        share_cores(3)
        assert os.environ["OMP_NUM_THREADS"] == "3" == os.environ["MKL_NUM_THREADS"]
        assert torch.get_num_threads() == 3
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        share_cores(2)
        assert os.environ["OMP_NUM_THREADS"] == "1" and torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


class StillAgent:
    """An agent object defined in the test itself: never registered anywhere."""


def test_an_agent_object_is_scored_from_python_without_a_file(tmp_path, monkeypatch):
    from cortexmt.agents import Agent
    from cortexmt.evaluation import evaluate_agent

    class Still(Agent):
        needs_pixels = False

        def reset(self, task, seeds, simulators=None):
            self.resets = getattr(self, "resets", 0) + 1

        def act(self, observations):
            return np.zeros((len(observations["proprio"]), 30))

    monkeypatch.chdir(tmp_path)
    agent = Still()
    results = evaluate_agent(agent, tasks=[TASK], split="val", episodes=2, batch_size=1)
    assert list(tmp_path.iterdir()) == []  # out=None: nothing written, journal included
    assert results["agent"] == "Still" and agent.resets == 2
    assert [e["seed"] for e in results["tasks"][TASK]["episodes"]] == [400, 401]
    by_name = evaluate_agent("random", tasks=[TASK], split="val", episodes=1, out="r.json")
    assert json.loads((tmp_path / "r.json").read_text()) == by_name
    with pytest.raises(ValueError, match="workers must be 1"):
        evaluate_agent(agent, tasks=[TASK], episodes=1, workers=2)
    with pytest.raises(TypeError, match="an Agent object or a registered name"):
        evaluate_agent(StillAgent(), tasks=[TASK], episodes=1)
