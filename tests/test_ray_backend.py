"""The Ray backend on a local Ray instance (2 CPUs, started once for the module): the local
backend's episodes, resume through the journal, a killed actor's batch played again once,
an unreachable address, a sweep, devices a cluster lacks."""

import json
import logging
import re
import shlex
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from agent_packages import install_agent_package

from cortexmt.catalogue import ObservationConfig
from cortexmt.cli.eval import main as eval_main
from cortexmt.evaluation import EvalConfig, EvaluationError, evaluate

ray = pytest.importorskip("ray")

TASK = "dmc-reacher-easy"
SCHEMA = json.loads((Path(__file__).parents[1] / "leaderboard" / "schema.json").read_text())

# Actors are processes of the Ray instance, which does not see this test's environment
# variables: the agents read their instructions from files beside their module.
AGENTS = '''
import json
import os
import signal
from pathlib import Path

import numpy as np
import torch
from cortexmt.agents import Agent

HERE = Path(__file__).parent


class TinyTorch(Agent):
    """A small convolutional policy on the pixels, the same initial weights in every process."""

    def __init__(self, checkpoint=None, device="cpu"):
        torch.manual_seed(0)
        self.device = torch.device(device)
        self.net = torch.nn.Sequential(
            torch.nn.Conv2d(9, 8, 5, stride=4), torch.nn.ReLU(), torch.nn.Flatten(),
            torch.nn.Linear(8 * 7 * 7, 30), torch.nn.Tanh(),
        ).to(self.device)

    def reset(self, task, seeds, simulators=None):
        pass

    @torch.no_grad()
    def act(self, observations):
        pixels = torch.from_numpy(observations["pixels"]).to(self.device)
        images = pixels.permute(0, 1, 4, 2, 3).flatten(1, 2).float() / 255.0
        return self.net(images).cpu().numpy()


class Logged(Agent):
    """Zero actions, no pixels. Logs each batch it is reset for; is interrupted (as by Ctrl-C)
    on the batch holding the seed in ``stop-at``; is killed (SIGKILL) on the batch holding
    the seed in ``die-at``, only the first time if ``die-once`` exists."""

    needs_pixels = False

    def __init__(self, checkpoint=None):
        pass

    def reset(self, task, seeds, simulators=None):
        with open(HERE / "batches.log", "a") as log:
            log.write(json.dumps(list(seeds)) + "\\n")
        if _seed_in("stop-at", seeds):
            raise KeyboardInterrupt
        if _seed_in("die-at", seeds) and _first_death():
            os.kill(os.getpid(), signal.SIGKILL)

    def act(self, observations):
        return np.zeros((len(observations["proprio"]), 30))


def _seed_in(name, seeds):
    path = HERE / name
    return path.exists() and int(path.read_text()) in seeds


def _first_death():
    if not (HERE / "die-once").exists():
        return True
    try:
        os.close(os.open(HERE / "died", os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return False
    return True
'''

ENTRY_POINTS = """
[cortexmt.agents]
tiny-torch = ray_test_agents:TinyTorch
logged = ray_test_agents:Logged
"""

CONTROL_FILES = ("batches.log", "stop-at", "die-at", "die-once", "died")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The test agents installed, and a Ray instance whose actors find them."""
    folder = tmp_path_factory.mktemp("site")
    with pytest.MonkeyPatch.context() as patch:
        install_agent_package(
            folder, "ray-test-agents", {"ray_test_agents": AGENTS}, ENTRY_POINTS, patch
        )
        ray.init(
            num_cpus=2,
            include_dashboard=False,
            object_store_memory=200 * 2**20,
            logging_level=logging.WARNING,
            runtime_env={"env_vars": {"PYTHONPATH": str(folder)}},
        )
        try:
            yield folder
        finally:
            ray.shutdown()


@pytest.fixture
def agents(site):
    """The files the agents read and write, reset for each test; returns the batches the
    ``logged`` agent was reset for."""
    for name in CONTROL_FILES:
        (site / name).unlink(missing_ok=True)

    def logged() -> list[list[int]]:
        log = site / "batches.log"
        return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []

    logged.site = site
    return logged


def _config(**kwargs) -> EvalConfig:
    defaults = dict(agent="logged", tasks=(TASK,), split="val", episodes=3, batch_size=2)
    return EvalConfig(**{**defaults, "threads": 1, "command": "a test", **kwargs})


@pytest.mark.parametrize("agent", ["random", "tiny-torch"])
def test_ray_actors_play_the_local_backend_episodes(agents, tmp_path, agent):
    small = dict(agent=agent, observation=ObservationConfig(32), episodes=2, batch_size=1)
    local = evaluate(_config(**small), tmp_path / "l.json", progress=False)
    config = _config(**small, backend="ray", workers=2)
    remote = evaluate(config, tmp_path / "r.json", progress=False)
    assert remote["tasks"] == local["tasks"]  # every score and return, bit for bit
    assert remote["hardware"]["backend"] == "ray" and remote["hardware"]["workers"] == 2
    jsonschema.validate(json.loads((tmp_path / "r.json").read_text()), SCHEMA)
    assert not list(tmp_path.glob("*.partial.*"))


def test_an_interrupted_ray_run_resumes_from_its_journal(agents, tmp_path):
    out = tmp_path / "r.json"
    (agents.site / "stop-at").write_text("402")
    with pytest.raises(KeyboardInterrupt):  # one actor: [400, 401] finishes first
        evaluate(_config(backend="ray", workers=1), out, progress=False)
    assert agents() == [[400, 401], [402]]
    (agents.site / "stop-at").unlink()
    resumed = evaluate(_config(backend="ray", workers=2), out, progress=False)
    assert agents() == [[400, 401], [402], [402]]  # the journalled batch is not played again
    reference = evaluate(_config(), tmp_path / "ref.json", progress=False)
    assert resumed["tasks"] == reference["tasks"]
    assert [p.name for p in tmp_path.glob("r.json*")] == ["r.json"]


def test_a_killed_actor_batch_is_played_again_once(agents, tmp_path, caplog):
    (agents.site / "die-at").write_text("402")
    (agents.site / "die-once").touch()
    with caplog.at_level(logging.WARNING, logger="cortexmt.ray_backend"):
        results = evaluate(_config(backend="ray", workers=2), tmp_path / "r.json", progress=False)
    seeds = [e["seed"] for e in results["tasks"][TASK]["episodes"]]
    assert seeds == [400, 401, 402]  # every episode once: the lost batch is not doubled
    assert sorted(agents()) == [[400, 401], [402], [402]]
    (report,) = [r.getMessage() for r in caplog.records if r.name == "cortexmt.ray_backend"]
    assert f"a Ray actor died while playing {TASK} [402]" in report and "once" in report


def test_a_batch_whose_actor_dies_twice_stops_the_run_naming_it(agents, tmp_path):
    (agents.site / "die-at").write_text("400")
    config = _config(episodes=1, backend="ray", workers=2)
    with pytest.raises(EvaluationError, match=rf"{TASK} \[400\]: its worker died twice \(pid"):
        evaluate(config, tmp_path / "r.json", progress=False)
    assert agents() == [[400], [400]]


def _cli(capsys, *arguments: str) -> tuple[int, list[str]]:
    """``cortexmt-eval`` in this process: its exit code and its stderr lines, progress bars
    (``\\r``-separated redraws) left out."""
    code = eval_main(["--tasks", TASK, "--split", "val", *arguments])
    stderr = capsys.readouterr().err
    assert "Traceback" not in stderr
    lines = [line for line in stderr.splitlines() if not re.search(r"\d+/\d+ \[", line)]
    return code, [line for line in lines if line]


def test_an_unreachable_address_is_one_line_naming_it(capsys, tmp_path):
    out = str(tmp_path / "r.json")
    command = ["--agent", "random", "--backend", "ray", "--address", "127.0.0.1:1", "--out", out]
    code, lines = _cli(capsys, *command)
    assert code == 1
    assert lines == [
        "cortexmt-eval: no Ray cluster reachable at 127.0.0.1:1 (Connection refused): start one "
        "with `ray start --head`, or check --address"
    ]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "device, message",
    [
        ("cuda", "--device cuda: the Ray cluster has no GPU"),
        ("cuda:1", "--device cuda:1 names a GPU of one machine; with --backend ray use --device"),
    ],
)
def test_a_device_the_cluster_lacks_is_one_line(agents, capsys, tmp_path, device, message):
    out = str(tmp_path / "r.json")
    command = ["--agent", "tiny-torch", "--backend", "ray", "--device", device, "--out", out]
    code, lines = _cli(capsys, "--image-size", "32", "--episodes", "1", *command)
    assert code == 1 and len(lines) == 1 and lines[0].startswith(f"cortexmt-eval: {message}")


def test_a_sweep_on_ray_writes_each_run_as_its_own_command_would(agents, capsys, tmp_path):
    sweep = tmp_path / "sweep.toml"
    first, second = tmp_path / "seed0.json", tmp_path / "seed1.json"
    sweep.write_text(
        f'[[runs]]\nagent = "random"\nout = "{first}"\n\n'
        f'[[runs]]\nagent = "random"\nagent_options = {{ seed = 1 }}\nout = "{second}"\n'
    )
    shared = ["--episodes", "2", "--batch-size", "1", "--backend", "ray", "--threads", "1"]
    code, _ = _cli(capsys, "--sweep", str(sweep), *shared)
    assert code == 0
    runs = [json.loads(out.read_text()) for out in (first, second)]
    for results in runs:
        jsonschema.validate(results, SCHEMA)
    assert runs[0]["tasks"] != runs[1]["tasks"]  # two agents' episodes, each in its own file
    command = shlex.split(runs[1]["command"])
    assert command == ["cortexmt-eval", "--tasks", TASK, "--split", "val", *shared] + [
        "--agent",
        "random",
        "--agent-option",
        "seed=1",
        "--out",
        str(second),
    ]
    command[-1] = str(tmp_path / "again.json")
    assert eval_main(command[1:]) == 0  # the recorded command makes this run alone
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["tasks"] == runs[1]["tasks"] and again["agent_options"] == {"seed": "1"}
    assert not list(tmp_path.glob("*.partial.*"))


def test_the_local_backend_does_not_import_ray(tmp_path):
    out = tmp_path / "r.json"
    program = (
        "import sys; from cortexmt.cli.eval import main; "
        f"code = main(['--agent', 'random', '--tasks', '{TASK}', '--episodes', '1', "
        f"'--out', {str(out)!r}]); "
        "assert code == 0 and 'ray' not in sys.modules, sorted(sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
