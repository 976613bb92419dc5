"""The harness on cheap episodes: a DMC task scored by the random agent."""

import hashlib
import json
import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from agent_packages import install_agent_package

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
    mean = float(np.mean(_scores(first)))  # one task completes no aggregate: subsets only
    assert first["aggregates"] == {"dmc_subset": mean, "tasks_avg_subset": mean}
    assert json.loads((tmp_path / "a.json").read_text())["command"] == ""
    assert not list(tmp_path.glob("*.partial.*"))  # the journal goes once results are written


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

    def install(width=30, value="0.0"):
        modules = {
            "my_agents": AGENT_MODULE.format(width=width, value=value),
            "journal_agents": JOURNAL_AGENT_MODULE,
        }
        entry_points = """
            [cortexmt.agents]
            zero = my_agents:ZeroAgent
            broken = my_agents:BrokenAgent
            logging = journal_agents:LoggingAgent
            """
        package = install_agent_package(
            tmp_path / "site", "my-agents", modules, entry_points, monkeypatch
        )
        (package / "default-weights.bin").write_bytes(b"default weights")
        return package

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

    from cortexmt.workers import share_cores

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
    # The call is the run's recorded command, so the file meets the results schema.
    assert by_name["command"] == (
        f"cortexmt.evaluate('random', tasks=['{TASK}'], split='val', episodes=1, workers=1)"
    )
    assert results["command"].startswith("cortexmt.evaluate(<")
    schema = json.loads((Path(__file__).parents[1] / "leaderboard" / "schema.json").read_text())
    jsonschema.validate(by_name, schema)
    with pytest.raises(ValueError, match="workers must be 1"):
        evaluate_agent(agent, tasks=[TASK], episodes=1, workers=2)
    with pytest.raises(TypeError, match="an Agent object or a registered name"):
        evaluate_agent(StillAgent(), tasks=[TASK], episodes=1)


def test_the_python_api_and_cortexmt_eval_share_one_set_of_defaults():
    import inspect

    import cortexmt
    from cortexmt.cli.eval import _parser
    from cortexmt.evaluation import evaluate_agent

    protocol = {"split": EvalConfig.split, "episodes": EvalConfig.episodes}
    assert protocol == {"split": "test", "episodes": 100}  # the paper's: 100 test episodes
    for function in (cortexmt.evaluate, evaluate_agent):
        parameters = inspect.signature(function).parameters
        assert {key: parameters[key].default for key in protocol} == protocol, function
    parser = _parser()
    assert {key: parser.get_default(key) for key in protocol} == protocol


def test_a_run_on_some_tasks_gets_its_averages_marked_as_a_subset(tmp_path):
    from cortexmt.evaluation import evaluate_agent
    from cortexmt.leaderboard import _check_numbers

    tasks = [TASK, "metaworld-hammer"]
    out = tmp_path / "two.json"
    results = evaluate_agent("random", tasks=tasks, split="val", episodes=2, out=out)
    means = {name: results["tasks"][name]["mean"] for name in tasks}
    # The README's own line: no KeyError on a subset, and the key says what it averages.
    assert results["aggregates"] == {
        "dmc_subset": means[TASK],
        "metaworld_subset": means["metaworld-hammer"],
        "tasks_avg_subset": (means[TASK] + means["metaworld-hammer"]) / 2,
    }
    # The validator recomputes the aggregates the same way: the file's numbers hold.
    _check_numbers(out, json.loads(out.read_text()))


# --- resumed runs: the journal, the checkpoint it was played with, one process per --out ---

JOURNAL_AGENT_MODULE = '''
import json
import os
import time
from pathlib import Path

import numpy as np
from cortexmt.agents import Agent

DEFAULT = Path(__file__).with_name("default-weights.bin")


class LoggingAgent(Agent):
    """Zero actions. Appends each batch's seeds to $AGENT_LOG; is interrupted (as by Ctrl-C)
    on a batch holding seed $STOP_AT; with $HOLD set, the first process to start a batch
    waits there until the file $HOLD exists (the second one does not wait)."""

    needs_pixels = False

    def __init__(self, checkpoint=None):
        self.path = Path(checkpoint) if checkpoint else DEFAULT

    def config(self):
        return {"checkpoint": str(self.path)}

    def reset(self, task, seeds, simulators=None):
        with open(os.environ["AGENT_LOG"], "a") as log:
            log.write(json.dumps(list(seeds)) + "\\n")
        if int(os.environ.get("STOP_AT", -1)) in seeds:
            raise KeyboardInterrupt
        hold = os.environ.get("HOLD")
        if hold and _first_to_start(hold + ".started"):
            deadline = time.time() + 120
            while not os.path.exists(hold) and time.time() < deadline:
                time.sleep(0.05)

    def act(self, observations):
        return np.zeros((len(observations["proprio"]), 30))


def _first_to_start(marker):
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return False
    return True
'''


@pytest.fixture
def logging_agent(third_party, tmp_path, monkeypatch):
    """The ``logging`` agent installed; returns the seeds of the batches it was reset for."""
    site = third_party()
    log = tmp_path / "batches.log"
    monkeypatch.setenv("AGENT_LOG", str(log))

    def batches() -> list[list[int]]:
        return [json.loads(line) for line in log.read_text().splitlines()]

    batches.site = site
    return batches


def _journal(out) -> Path:
    return out.with_name(out.name + ".partial.sqlite")


def _interrupt(config: EvalConfig, out, monkeypatch, stop_at: int = 402) -> None:
    """Runs ``config`` until the batch holding seed ``stop_at``, which a Ctrl-C stops."""
    monkeypatch.setenv("STOP_AT", str(stop_at))
    with pytest.raises(KeyboardInterrupt):
        evaluate(config, out, progress=False)
    monkeypatch.delenv("STOP_AT")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def test_resume_keeps_finished_batches(logging_agent, tmp_path, monkeypatch):
    config = _config(agent="logging")
    reference = evaluate(config, tmp_path / "ref.json", progress=False)
    out = tmp_path / "r.json"
    _interrupt(config, out, monkeypatch)
    resumed = evaluate(config, out, progress=False)
    # [400, 401] ran once in the interrupted run and was not played again
    assert logging_agent() == [[400, 401], [402], [400, 401], [402], [402]]
    assert resumed["tasks"] == reference["tasks"]
    assert [p.name for p in tmp_path.glob("r.json*")] == ["r.json"]


class _Clock:
    """``time`` for the harness: ten seconds pass between two readings."""

    def __init__(self) -> None:
        self.now = 0.0

    def time(self) -> float:
        self.now += 10.0
        return self.now


def test_a_resumed_runs_wall_time_counts_the_interrupted_calls_play(
    logging_agent, tmp_path, monkeypatch
):
    import cortexmt.evaluation

    monkeypatch.setattr(cortexmt.evaluation, "time", _Clock())
    config, out = _config(agent="logging"), tmp_path / "r.json"
    _interrupt(config, out, monkeypatch)  # batch [400, 401] played: 10 s
    resumed = evaluate(config, out, progress=False)  # batch [402] played: 10 s more
    assert resumed["wall_time_s"] == 20.0


def test_ctrl_c_in_the_cli_is_one_line_saying_where_the_batches_are(
    logging_agent, tmp_path, monkeypatch, capsys
):
    from cortexmt.cli.eval import main

    out = tmp_path / "r.json"
    command = ["--agent", "logging", "--tasks", TASK, "--split", "val", "--episodes", "3"]
    command += ["--batch-size", "2", "--workers", "1", "--out", str(out)]
    monkeypatch.setenv("STOP_AT", "402")
    assert main(command) == 130
    err = capsys.readouterr().err.splitlines()[-1]
    assert err == (
        f"cortexmt-eval: interrupted; the finished batches are kept in {_journal(out)}: "
        "rerun the same command to go on"
    )
    monkeypatch.delenv("STOP_AT")
    assert main(command) == 0 and logging_agent() == [[400, 401], [402], [402]]


def test_a_journal_from_another_run_is_refused(logging_agent, tmp_path, monkeypatch):
    out = tmp_path / "r.json"
    _interrupt(_config(agent="logging", episodes=4), out, monkeypatch)
    with pytest.raises(JournalError, match="belongs to a different run.*episodes"):
        evaluate(_config(agent="logging"), out, progress=False)


def test_a_run_stopped_before_its_first_batch_leaves_no_journal(tmp_path):
    with pytest.raises(ValueError, match="takes no option"):
        evaluate(_config(agent_options=(("typo", "1"),)), tmp_path / "r.json", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_a_resumed_run_whose_checkpoint_changed_is_refused(logging_agent, tmp_path, monkeypatch):
    weights = tmp_path / "weights.bin"
    weights.write_bytes(b"first weights")
    config = _config(agent="logging", checkpoint=str(weights))
    out = tmp_path / "r.json"
    _interrupt(config, out, monkeypatch)
    weights.write_bytes(b"second weights")  # the same path, other weights
    first, second = _sha256(b"first weights"), _sha256(b"second weights")
    with pytest.raises(JournalError, match=f"checkpoint.*{first}.*{second}"):
        evaluate(config, out, progress=False)
    assert not out.exists()


def test_the_same_weights_at_another_path_resume(logging_agent, tmp_path, monkeypatch):
    """A worktree of the same commit elsewhere holds the shipped weights at another path."""
    first, second = tmp_path / "a" / "weights.bin", tmp_path / "b" / "weights.bin"
    for path in (first, second):
        path.parent.mkdir()
        path.write_bytes(b"the same weights")
    out = tmp_path / "r.json"
    _interrupt(_config(agent="logging", checkpoint=str(first)), out, monkeypatch)
    resumed = evaluate(_config(agent="logging", checkpoint=str(second)), out, progress=False)
    assert logging_agent() == [[400, 401], [402], [402]]  # [400, 401] not played again
    assert resumed["checkpoint"] == {"path": str(second), "sha256": _sha256(b"the same weights")}


def test_a_run_resumed_on_another_cpu_is_refused(logging_agent, tmp_path, monkeypatch):
    import cortexmt.evaluation as evaluation

    config = _config(agent="logging")
    out = tmp_path / "r.json"
    _interrupt(config, out, monkeypatch)
    here = evaluation.cpu()
    monkeypatch.setattr(evaluation, "cpu", lambda: {**here, "cpu_model": "Another CPU"})
    with pytest.raises(JournalError, match="belongs to a different run.*cpu"):
        evaluate(config, out, progress=False)
    monkeypatch.setattr(evaluation, "cpu", lambda: here)
    assert evaluate(config, out, progress=False)["hardware"]["cpu_vendor"] == here["cpu_vendor"]


def test_a_run_on_default_weights_records_their_path_and_hash(logging_agent, tmp_path):
    results = evaluate(_config(agent="logging", episodes=1), tmp_path / "r.json", progress=False)
    default = logging_agent.site / "default-weights.bin"
    assert results["checkpoint"] == {"path": str(default), "sha256": _sha256(b"default weights")}


def test_a_shipped_agent_default_checkpoint_is_recorded_with_its_encoder():
    from cortexmt.evaluation import checkpoint_path, checkpoint_record
    from cortexmt.policies.single_task.agent import DEFAULT_CHECKPOINT

    card = json.loads(DEFAULT_CHECKPOINT.with_suffix(".json").read_text())
    record = checkpoint_record(checkpoint_path(None, load_agent("single-task-cls")))
    assert record == {
        "path": str(DEFAULT_CHECKPOINT),
        "sha256": card["sha256"],
        "encoder": card["encoder"],  # the encoder the checkpoint names, by name and hash
    }
    fingerprint = _config(agent="single-task-cls").fingerprint(record)
    assert fingerprint["checkpoint"] == {k: record[k] for k in ("sha256", "encoder")}


def _edit_entry(journal: Path, seeds: list[int], edit) -> None:
    """Rewrites the journal's entry for the batch ``seeds`` as ``edit(seeds, episodes)``."""
    with sqlite3.connect(journal) as db:
        (text,) = db.execute(
            "SELECT episodes FROM batches WHERE seeds = ?", (json.dumps(seeds),)
        ).fetchone()
        new_seeds, episodes = edit(seeds, json.loads(text))
        db.execute(
            "UPDATE batches SET seeds = ?, episodes = ? WHERE seeds = ?",
            (json.dumps(new_seeds), json.dumps(episodes), json.dumps(seeds)),
        )
    db.close()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s, e: (s, []), r"\[400, 401\]: 0 episodes, expected 2"),
        (lambda s, e: ([400, 999], e), r"\[400, 999\] is not a batch of this run"),
        (lambda s, e: (s, [e[0], dict(e[1], seed=999)]), r"seeds \[400, 999\], expected"),
        (lambda s, e: (s, [e[0], dict(e[1], score=42.0)]), "score 42.0 does not follow"),
        (lambda s, e: (s, [e[0], dict(e[1], score="high")]), "score 'high' is not a number"),
        (lambda s, e: (s, [e[0], {"seed": 401}]), "fields"),
    ],
    ids=["no-episodes", "other-seeds", "edited-seed", "edited-score", "text-score", "fields"],
)
def test_a_tampered_journal_entry_is_refused(logging_agent, tmp_path, monkeypatch, edit, message):
    config = _config(agent="logging")
    out = tmp_path / "r.json"
    _interrupt(config, out, monkeypatch)
    _edit_entry(_journal(out), [400, 401], edit)
    with pytest.raises(JournalError, match=message):
        evaluate(config, out, progress=False)
    assert logging_agent() == [[400, 401], [402]]  # nothing played on a journal not trusted


def test_a_second_process_on_the_same_out_is_refused(logging_agent, tmp_path):
    """The first run waits inside its first batch (holding the journal) until released."""
    out, release = tmp_path / "r.json", tmp_path / "release"
    env = {**os.environ, "PYTHONPATH": str(logging_agent.site), "HOLD": str(release)}
    command = [sys.executable, "-m", "cortexmt.cli.eval", "--agent", "logging"]
    command += ["--tasks", TASK, "--split", "val", "--episodes", "2", "--out", str(out)]
    first = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        while not Path(f"{release}.started").exists():
            assert first.poll() is None and time.time() < deadline, first.stderr.read()
            time.sleep(0.05)
        second = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    finally:
        release.touch()
        _, stderr = first.communicate(timeout=120)
    assert second.returncode == 1
    assert f"another cortexmt-eval is running on {out}" in second.stderr
    assert first.returncode == 0, stderr
    assert logging_agent() == [[400, 401]]  # the second process played nothing
    assert [p.name for p in tmp_path.glob("r.json*")] == ["r.json"]
