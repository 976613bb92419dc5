"""Faults the harness turns into one-line errors (or survives): misbehaving agents, bad paths,
hangs, dying and orphaned workers, oversubscribed threads, damaged staged episodes."""

import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from agent_packages import install_agent_package
from waiting import wait_until

from cortexmt.catalogue import ObservationConfig
from cortexmt.cli.eval import main as eval_main
from cortexmt.evaluation import EvalConfig, EvaluationError, evaluate

TASK = "dmc-reacher-easy"

FAULTY_AGENTS = '''
import json
import os
import signal
import time

import numpy as np
from cortexmt.agents import Agent


def _log(**entry):
    """Appends one JSON line to $AGENT_LOG: what the process playing a batch saw."""
    entry.update(pid=os.getpid(), omp=os.environ.get("OMP_NUM_THREADS"))
    with open(os.environ["AGENT_LOG"], "a") as log:
        log.write(json.dumps(entry) + "\\n")


class Still(Agent):
    """Zero actions, no pixels; logs each batch it is reset for."""

    needs_pixels = False

    def __init__(self, checkpoint=None):
        pass

    def reset(self, task, seeds, simulators=None):
        _log(seeds=list(seeds))

    def act(self, observations):
        return np.zeros((len(observations["proprio"]), 30))


class RaisesInAct(Still):
    def act(self, observations):
        self.steps = getattr(self, "steps", 0) + 1
        if self.steps == 3:
            raise RuntimeError("boom in act")
        return super().act(observations)


class RaisesInReset(Still):
    def reset(self, task, seeds, simulators=None):
        raise ValueError("cannot start")


class RaisesInInit(Still):
    def __init__(self, checkpoint=None):
        raise OSError("no accelerator found")


def not_an_agent(checkpoint=None):
    return object()


class ReadsPixels(Still):
    """Declares it needs no pixels, then reads them."""

    def act(self, observations):
        return np.zeros((len(observations["pixels"]), 30))


class Hangs(Still):
    """Hangs in its second act (for at most 30 s, so that a harness without a limit ends)."""

    def act(self, observations):
        self.steps = getattr(self, "steps", 0) + 1
        if self.steps == 2:
            time.sleep(30)
        return super().act(observations)


class Mortal(Still):
    """Killed (SIGKILL, as by the kernel's OOM killer) when reset for a batch holding seed
    $DIE_AT: only the first time if $DIE_ONCE names a marker file, else every time."""

    def reset(self, task, seeds, simulators=None):
        super().reset(task, seeds, simulators)
        if int(os.environ["DIE_AT"]) in seeds and _first(os.environ.get("DIE_ONCE")):
            os.kill(os.getpid(), signal.SIGKILL)


class Holds(Still):
    """Writes its pid to $PID_DIR and plays on at full CPU for up to 60 s."""

    def reset(self, task, seeds, simulators=None):
        open(os.path.join(os.environ["PID_DIR"], str(os.getpid())), "w").close()
        deadline = time.time() + 60
        while time.time() < deadline:
            sum(range(10_000))


def _first(marker):
    if marker is None:
        return True
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        return False
    return True
'''

#: A module whose import fails (a missing driver, say): found, then refused in one line.
FAULTY_IMPORT = 'raise RuntimeError("needs a GPU driver")\n'

ENTRY_POINTS = """
[cortexmt.agents]
still = faulty_agents:Still
raises-on-import = faulty_import:Agent
raises-in-act = faulty_agents:RaisesInAct
raises-in-reset = faulty_agents:RaisesInReset
raises-in-init = faulty_agents:RaisesInInit
not-an-agent = faulty_agents:not_an_agent
reads-pixels = faulty_agents:ReadsPixels
hangs = faulty_agents:Hangs
mortal = faulty_agents:Mortal
holds = faulty_agents:Holds
"""


@pytest.fixture
def agents(tmp_path, monkeypatch):
    """The agents above, registered through entry points as a user's package would be;
    returns a reader of the log they write (one dict per batch reset)."""
    site = install_agent_package(
        tmp_path / "site",
        "faulty-agents",
        {"faulty_agents": FAULTY_AGENTS, "faulty_import": FAULTY_IMPORT},
        ENTRY_POINTS,
        monkeypatch,
    )
    log = tmp_path / "agent.log"
    monkeypatch.setenv("AGENT_LOG", str(log))

    def logged() -> list[dict]:
        return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []

    logged.site = site
    return logged


def _config(**kwargs) -> EvalConfig:
    defaults = {"agent": "still", "tasks": (TASK,), "split": "val", "episodes": 3, "batch_size": 2}
    return EvalConfig(**{**defaults, **kwargs})


def _cli(capsys, out: Path, *arguments: str) -> tuple[int, str]:
    """``cortexmt-eval --out out`` in this process: its exit code and what it wrote to
    stderr other than its progress bar (``\\r``-separated redraws, ended by a newline)."""
    command = ["--tasks", TASK, "--split", "val", "--episodes", "1", "--out", str(out)]
    command += arguments
    code = eval_main(command)
    stderr = capsys.readouterr().err
    assert "Traceback" not in stderr
    lines = [
        line for line in stderr.splitlines() if line and not re.search(r"\| *\d+/\d+ \[", line)
    ]
    return code, "".join(f"{line}\n" for line in lines)


# --- agents that fail, and paths that cannot work: one line, exit code 1 -------------------


@pytest.mark.parametrize(
    "agent, message",
    [
        (
            "raises-in-act",
            rf"agent 'raises-in-act' on {TASK}, step 2: act raised RuntimeError: "
            "boom in act",
        ),
        (
            "raises-in-reset",
            rf"agent 'raises-in-reset' on {TASK}, reset for seeds \[400\]: "
            "reset raised ValueError: cannot start",
        ),
        (
            "raises-in-init",
            r"agent 'raises-in-init' \(faulty_agents:RaisesInInit\) could not be "
            "made: OSError: no accelerator found",
        ),
        (
            "not-an-agent",
            r"agent 'not-an-agent' \(faulty_agents:not_an_agent\) did not return a "
            r"cortexmt Agent \(got object\)",
        ),
        (
            "reads-pixels",
            rf"agent 'reads-pixels' on {TASK}, step 0: act read observations"
            r"\['pixels'\], but the agent declares needs_pixels = False",
        ),
        (
            "raises-on-import",
            r"agent 'raises-on-import' \(faulty_import:Agent\) could not be imported: "
            "RuntimeError: needs a GPU driver",
        ),
        (
            "faulty_import:Agent",
            r"agent 'faulty_import:Agent': module 'faulty_import' raised on import: "
            "RuntimeError: needs a GPU driver",
        ),
        (
            "faulty_agents:RaisesInAct",
            rf"agent 'faulty_agents:RaisesInAct' on {TASK}, step 2: act raised RuntimeError: "
            "boom in act",
        ),
    ],
    ids=[
        "act",
        "reset",
        "constructor",
        "not-an-agent",
        "pixels",
        "import",
        "import-by-path",
        "act-by-path",
    ],
)
def test_a_failing_agent_is_one_line_naming_it(agents, tmp_path, capsys, agent, message):
    code, stderr = _cli(capsys, tmp_path / "r.json", "--agent", agent)
    assert code == 1
    assert len(stderr.splitlines()) == 1 and re.match(f"cortexmt-eval: {message}", stderr), stderr
    assert not (tmp_path / "r.json").exists()


def test_a_missing_checkpoint_is_refused_before_anything_plays(agents, tmp_path, capsys):
    missing = tmp_path / "no-such.safetensors"
    code, stderr = _cli(
        capsys, tmp_path / "r.json", "--agent", "still", "--checkpoint", str(missing)
    )
    assert code == 1
    assert stderr == f"cortexmt-eval: checkpoint {missing}: no such file\n"
    assert agents() == []


def test_an_out_folder_is_refused_before_anything_plays(agents, tmp_path, capsys):
    folder = tmp_path / "results"
    folder.mkdir()
    code, stderr = _cli(capsys, folder, "--agent", "still")
    assert code == 1
    assert stderr.startswith(f"cortexmt-eval: --out {folder} is a folder; name the results file")
    assert len(stderr.splitlines()) == 1
    assert agents() == [] and list(folder.iterdir()) == []


def test_a_hanging_agent_is_stopped_by_the_step_timeout(agents, tmp_path, capsys):
    started = time.monotonic()
    code, stderr = _cli(capsys, tmp_path / "r.json", "--agent", "hangs", "--step-timeout", "0.5")
    assert code == 1
    assert stderr == (
        f"cortexmt-eval: agent 'hangs' on {TASK}, step 1: act did not return within the step "
        "timeout (0.5 s)\n"
    )
    assert time.monotonic() - started < 20


def test_the_step_timeout_stops_a_hang_in_a_worker_process(agents, tmp_path):
    config = _config(agent="hangs", episodes=1, workers=2, step_timeout=0.5)
    with pytest.raises(EvaluationError, match=rf"'hangs' on {TASK}, step 1: act did not return"):
        evaluate(config, tmp_path / "r.json", progress=False)


def test_an_in_process_step_timeout_off_the_main_thread_is_refused(agents, tmp_path):
    """Its timer is a signal, which only the main thread receives."""
    from concurrent.futures import ThreadPoolExecutor

    config = _config(episodes=1, step_timeout=1.0)
    with ThreadPoolExecutor(1) as thread:
        run = thread.submit(evaluate, config, tmp_path / "r.json", progress=False)
        with pytest.raises(ValueError, match="main thread only"):
            run.result(timeout=60)
    assert agents() == []


def test_the_step_timeout_is_off_by_default_and_positive():
    assert EvalConfig(agent="still", tasks=(TASK,)).step_timeout is None
    with pytest.raises(ValueError, match="step_timeout must be > 0"):
        _config(step_timeout=0)


# --- worker processes: deaths, orphans, threads ---------------------------------------------


def test_a_worker_that_dies_mid_batch_is_reported_and_its_batch_played_again(
    agents, tmp_path, monkeypatch, caplog
):
    monkeypatch.setenv("DIE_AT", "402")
    monkeypatch.setenv("DIE_ONCE", str(tmp_path / "died"))
    out = tmp_path / "r.json"
    with caplog.at_level(logging.WARNING, logger="cortexmt.workers"):
        results = evaluate(_config(agent="mortal", workers=2), out, progress=False)
    seeds = [e["seed"] for e in results["tasks"][TASK]["episodes"]]
    assert seeds == [400, 401, 402]  # every episode once: the lost batch is not doubled
    assert sorted(entry["seeds"] for entry in agents()) == [[400, 401], [402], [402]]
    (report,) = [r.getMessage() for r in caplog.records if r.name == "cortexmt.workers"]
    assert f"playing {TASK} [402]" in report and "SIGKILL" in report
    assert "playing it again" in report
    assert json.loads(out.read_text())["tasks"] == results["tasks"]


def test_a_batch_whose_worker_dies_twice_stops_the_run_naming_it(agents, tmp_path, monkeypatch):
    monkeypatch.setenv("DIE_AT", "400")
    config = _config(agent="mortal", episodes=1, workers=2)
    message = rf"{TASK} \[400\]: its worker died twice \(killed by SIGKILL"
    with pytest.raises(EvaluationError, match=message):
        evaluate(config, tmp_path / "r.json", progress=False)
    assert [entry["seeds"] for entry in agents()] == [[400], [400]]  # played twice, not more


def _running(pid: int) -> bool:
    """Whether ``pid`` still runs (a zombie waiting for its new parent to reap it does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_a_stopped_run_stops_its_workers(agents, tmp_path, stop):
    """``cortexmt-eval`` stopped (or killed, as by the out-of-memory killer) while both
    workers play: none of them plays on. ``cortexmt-train``'s validation is the same harness."""
    pids = tmp_path / "pids"
    pids.mkdir()
    path = os.pathsep.join(filter(None, [str(agents.site), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PID_DIR": str(pids), "PYTHONPATH": path}
    command = [sys.executable, "-m", "cortexmt.cli.eval", "--agent", "holds", "--tasks", TASK]
    command += ["--split", "val", "--episodes", "2", "--batch-size", "1", "--workers", "2"]
    command += ["--out", str(tmp_path / "r.json")]
    run = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers: list[int] = []
    try:
        wait_until(lambda: len(list(pids.iterdir())) == 2, 120, lambda: run.stderr.read())
        workers = [int(p.name) for p in pids.iterdir()]
        run.send_signal(stop)
        run.wait(timeout=30)
        wait_until(lambda: not any(map(_running, workers)), 5, lambda: "workers play on")
    finally:
        for pid in filter(_running, workers):
            os.kill(pid, signal.SIGKILL)  # only what this test started
        if run.poll() is None:
            run.kill()
        run.wait()
        run.stderr.close()


def test_workers_threads_come_from_the_cores_they_share(agents, tmp_path, monkeypatch):
    """``OMP_NUM_THREADS=4`` set for training on 4 cores: each of 2 workers gets 2 threads."""
    import cortexmt.evaluation as evaluation

    monkeypatch.setattr(evaluation, "usable_cores", lambda: 4, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    results = evaluate(
        _config(workers=2, batch_size=1, episodes=2), tmp_path / "r.json", progress=False
    )
    assert [entry["omp"] for entry in agents()] == ["2", "2"]
    assert results["hardware"]["threads_per_worker"] == 2


def test_a_smaller_thread_count_the_user_set_is_kept(monkeypatch):
    import torch

    from cortexmt.workers import share_cores

    before = torch.get_num_threads()
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    monkeypatch.setenv("MKL_NUM_THREADS", "4")
    try:
        share_cores(2)  # 4 threads in each of several workers would oversubscribe the cores
        assert os.environ["OMP_NUM_THREADS"] == "2" == os.environ["MKL_NUM_THREADS"]
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        share_cores(2)
        assert os.environ["OMP_NUM_THREADS"] == "1" and torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


# --- collection: a damaged staged episode ---------------------------------------------------

COLLECT_TASK = "metaworld-drawer-open"
COLLECT_SCALE = ObservationConfig(8)


def _fake_episode(spec, seed, observation, make_expert):
    """A solved 4-step episode (success at the last step), cheap to 'record'."""
    rng = np.random.default_rng(seed)
    size = observation.image_size
    return {
        "frames": np.full((5, size, size, 3), seed, np.uint8),
        "proprio": rng.normal(size=(5, 30)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (4, 30)).astype(np.float32),
        "rewards": rng.normal(size=4),
        "success": np.array([False, False, False, True, True]),
        "terminated": np.asarray(False),
        "seed": np.asarray(seed),
    }


def _stage(home: Path, seeds) -> Path:
    from cortexmt.collection import _stage_episode
    from cortexmt.datasets import dataset_id

    staging = home / "staging" / dataset_id(COLLECT_TASK, COLLECT_SCALE)
    for seed in seeds:
        _stage_episode(COLLECT_TASK, seed, COLLECT_SCALE, str(staging), None)
    return staging


def test_a_truncated_staged_episode_is_named_and_recorded_again(tmp_path, monkeypatch, caplog):
    import cortexmt.collection as collection
    from cortexmt.datasets import load_episodes

    monkeypatch.setattr(collection, "record_episode", _fake_episode)
    staged = _stage(tmp_path, [0, 1]) / "episode_seed0001.npz"
    staged.write_bytes(staged.read_bytes()[:200])  # a copy cut short
    with caplog.at_level(logging.WARNING, logger="cortexmt.collection"):
        report = collection.collect(
            COLLECT_TASK, 2, None, observation=COLLECT_SCALE, home=tmp_path, progress=False
        )
    assert (report.episodes, report.newly_recorded) == (2, 1)
    (warning,) = [r.getMessage() for r in caplog.records]
    assert f"staged episode {staged} is unreadable" in warning and "recording it again" in warning
    episodes = load_episodes(COLLECT_TASK, COLLECT_SCALE, tmp_path)
    recorded = _fake_episode(None, 1, COLLECT_SCALE, None)
    assert np.array_equal(episodes[1]["actions"], recorded["actions"])


def test_a_staged_episode_unreadable_right_after_recording_is_refused(tmp_path, monkeypatch):
    import cortexmt.collection as collection
    from cortexmt.datasets import DatasetError

    monkeypatch.setattr(collection, "record_episode", _fake_episode)
    monkeypatch.setattr(collection, "_save_npz", lambda path, arrays: Path(path).write_bytes(b"PK"))
    message = r"staged episode .*episode_seed0000.npz is unreadable .* right after recording"
    with pytest.raises(DatasetError, match=message):
        collection.collect(
            COLLECT_TASK, 1, None, observation=COLLECT_SCALE, home=tmp_path, progress=False
        )
