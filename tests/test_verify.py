"""``cortexmt-leaderboard verify``: results files made here by the harness on cheap agents
(no pixels, adroit-pen's 100-step episodes), then played again and checked."""

from __future__ import annotations

import hashlib
import json
import re
import shlex
import sys
from pathlib import Path

import numpy as np
import pytest
from agent_packages import install_agent_package
from frozen_agents import fake_episode

import cortexmt.verification.machine as machine
from cortexmt.catalogue import ObservationConfig
from cortexmt.cli.leaderboard import main
from cortexmt.evaluation import EvalConfig, evaluate
from cortexmt.provenance import CPU_FIELDS, cpu, git_commit
from cortexmt.verification.weights import PROJECT
from cortexmt.verify import file_hashes

TASK = "adroit-pen"  # 100 steps: the cheapest episodes
UNSEEN = "metaworld-door-close"

TEST_AGENTS = '''
import zlib
from pathlib import Path

import numpy as np

from cortexmt.agents import Agent


class Weighted(Agent):
    """Actions drawn from its checkpoint's bytes, one generator per episode."""

    needs_pixels = False

    def __init__(self, checkpoint=None):
        self.key = zlib.crc32(Path(checkpoint).read_bytes()) if checkpoint else 0

    def generator(self, seeds, seed):
        return np.random.default_rng([self.key, seed])

    def reset(self, task, seeds, simulators=None):
        self.generators = [self.generator(seeds, s) for s in seeds]

    def act(self, observations):
        return np.stack([g.uniform(-1, 1, 30) for g in self.generators])


class Coupled(Weighted):
    """An episode's actions depend on its batchmates, as a batched torch forward pass's
    bits can."""

    def generator(self, seeds, seed):
        return np.random.default_rng([sum(seeds), len(seeds), seed])


class Adapting(Weighted):
    """Few-shot: adapts an offset of its actions from the demos' actions; SIZE numbers."""

    SIZE = 8

    def __init__(self, checkpoint=None):
        super().__init__(checkpoint)
        self.offsets = {}

    def adapt(self, task, demonstrations, method):
        mean = demonstrations.actions.mean(axis=0)
        return {"embedding": np.resize(mean, self.SIZE).astype(np.float32)}

    def set_adaptation(self, task, state):
        self.offsets[task.name] = float(state["embedding"].sum())
        self.task = task.name

    def reset(self, task, seeds, simulators=None):
        super().reset(task, seeds, simulators)
        self.offset = self.offsets.get(task.name, 0.0)

    def act(self, observations):
        return np.clip(super().act(observations) + self.offset, -1, 1)


class BigAdapting(Adapting):
    """Too many numbers to be written into the results file: only the file's hash is."""

    SIZE = 5000


class Seeing(Weighted):
    """Actions that depend on the frames: an episode repeats only at the same scale."""

    needs_pixels = True

    def act(self, observations):
        shade = observations["pixels"].mean(axis=(1, 2, 3, 4)) / 127.5 - 1.0
        return np.clip(super().act(observations) + shade[:, None], -1, 1)
'''

ENTRY_POINTS = """
[cortexmt.agents]
weighted = verify_agents:Weighted
coupled = verify_agents:Coupled
adapting = verify_agents:Adapting
big-adapting = verify_agents:BigAdapting
seeing = verify_agents:Seeing
"""


@pytest.fixture(autouse=True)
def agents(tmp_path, monkeypatch):
    """The agents above, registered through entry points as a user's package would be."""
    install_agent_package(
        tmp_path / "site",
        "verify-agents",
        {"verify_agents": TEST_AGENTS},
        ENTRY_POINTS,
        monkeypatch,
    )


@pytest.fixture
def demos(monkeypatch):
    """Two demonstrations of every task (none on disk); ``demos.missing()`` removes them."""
    import cortexmt.datasets as datasets

    episodes = [fake_episode(seed, 12) for seed in range(2)]
    monkeypatch.setattr(datasets, "load_episodes", lambda task, size=96, home=None: episodes)

    def missing(task, size=96, home=None):
        raise datasets.DatasetError(f"no dataset for {task} (test)")

    demos.missing = lambda: monkeypatch.setattr(datasets, "load_episodes", missing)
    return demos


def run(tmp_path: Path, agent: str = "random", name: str = "run.json", **options) -> Path:
    """A results file of the harness, with the command line that reproduces it."""
    defaults = {
        "tasks": (TASK,),
        "split": "val",
        "episodes": 2,
        "observation": ObservationConfig(32),
    }
    fields = {**defaults, **options}
    arguments = ["--agent", agent, "--tasks", *fields["tasks"], "--split", fields["split"]]
    arguments += ["--episodes", str(fields["episodes"]), *fields["observation"].command_line()]
    for key in ("checkpoint", "batch_size", "fewshot_demos", "adapt"):
        if key in fields:
            arguments += [f"--{key.replace('_', '-')}", str(fields[key])]
    command = shlex.join(["cortexmt-eval", *arguments])
    out = tmp_path / name
    evaluate(EvalConfig(agent=agent, command=command, **fields), out, progress=False)
    return out


def verify(capsys, path: Path, *arguments: str) -> tuple[int, str, str]:
    code = main(["verify", str(path), *arguments])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return code, captured.out, captured.err


def edit(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def test_one_episode_of_a_small_submission_verifies(tmp_path, capsys):
    path = run(tmp_path, episodes=1)
    code, out, err = verify(capsys, path, "--episodes", "1", "--seed", "7")
    assert code == 0, out + err
    recorded = json.loads(path.read_text())["tasks"][TASK]["episodes"][0]
    assert f"| 400 | {recorded['score']!r} | {recorded['return']!r} |" in out
    assert out.rstrip().endswith(
        "exact: 1 of 1 replayed episodes bit-equal (batches of 10) on the run's CPU and torch build"
    )
    assert "at least 1 episodes per task in whole batches chosen by --seed 7" in out
    assert "fewer than" not in out
    code, out, _ = verify(capsys, path)  # the default, 20 per task
    assert code == 0 and "1 of 1 tasks have fewer than 20 episodes in the file" in out


def test_batches_replayed_by_two_workers_are_the_same_episodes(tmp_path, capsys):
    path = run(tmp_path, episodes=4, batch_size=1)
    alone = verify(capsys, path, "--episodes", "4", "--seed", "0")
    shared = verify(capsys, path, "--episodes", "4", "--seed", "0", "--workers", "2")
    assert alone[0] == shared[0] == 0 and alone[1] == shared[1]
    assert "exact: 4 of 4 replayed episodes bit-equal" in shared[1]
    with pytest.raises(SystemExit):
        main(["verify", str(path), "--workers", "0"])
    assert "--workers must be >= 1, got 0" in capsys.readouterr().err


def replayed_seeds(out: str) -> list[str]:
    return [
        line.split(" | ")[0].lstrip("| ") for line in out.splitlines() if line.startswith("| 4")
    ]


def test_a_seed_chooses_the_same_batches_and_none_draws_one(tmp_path, capsys):
    path = run(tmp_path, episodes=4, batch_size=1)
    chosen = [verify(capsys, path, "--episodes", "2", "--seed", "3")[1] for _ in range(2)]
    assert chosen[0] == chosen[1] and len(replayed_seeds(chosen[0])) == 2
    others = {
        tuple(replayed_seeds(verify(capsys, path, "--episodes", "2", "--seed", str(s))[1]))
        for s in range(8)
    }
    assert len(others) > 1  # batches drawn at random, not always the first ones
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 0 and "chosen by --seed " in out
    # Options may also come before the file, as in `verify --seed 3 RUN.json`.
    assert main(["verify", "--episodes", "2", "--seed", "3", str(path)]) == 0
    assert capsys.readouterr().out == chosen[0]


@pytest.mark.parametrize("field", ["return", "score"])
def test_a_tampered_episode_is_a_mismatch(tmp_path, capsys, field):
    path = run(tmp_path, batch_size=1)
    recorded = json.loads(path.read_text())["tasks"][TASK]["episodes"][1]
    tampered = {"return": recorded["return"] + 1e-9, "score": 100.0}[field]

    def tamper(data):
        data["tasks"][TASK]["episodes"][1][field] = tampered

    edit(path, tamper)
    code, out, _ = verify(capsys, path, "--episodes", "2", "--seed", "0")
    assert code == 1
    assert f"| 401 | {tampered if field == 'score' else recorded['score']!r}" in out
    assert f"{TASK} seed 401: recorded score" in out and "| NO |" in out
    assert out.count("| yes |") == 1  # seed 400 still checks out
    assert "mismatch: 1 of 2 replayed episodes bit-equal" in out


def test_a_batch_coupled_agent_is_replayed_in_its_whole_batch(tmp_path, capsys):
    # No --batch-size in the command: the default (10) is read at the results' commit.
    path = run(tmp_path, "coupled", episodes=3)
    assert "--batch-size" not in json.loads(path.read_text())["command"]
    code, out, err = verify(capsys, path, "--episodes", "1", "--seed", "1")
    assert code == 0, out + err
    assert "batch size 10 (cortexmt-eval's default at commit" in out
    assert "exact: 3 of 3 replayed episodes bit-equal (batches of 10)" in out


def test_a_command_that_is_not_the_harness_is_not_verifiable_for_its_unknown_batch_size(
    tmp_path, capsys
):
    path = run(tmp_path, "coupled", episodes=1)
    edit(path, lambda data: data.update(command="python my_benchmark.py"))
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 3
    assert "not-verifiable: the file records the command 'python my_benchmark.py'" in out
    assert "lockstep batch size its episodes were played in is unknown" in out


def test_weights_are_found_by_hash_and_changed_ones_are_not_verifiable(tmp_path, capsys):
    """The recorded path is only a hint: the weights are looked for by SHA-256 in the
    checkout's policies/weights/, $CORTEXMT_HOME/weights/ and --weights-dir folders."""
    published = tmp_path / "published"
    published.mkdir()
    weights = published / "weights.safetensors"
    weights.write_bytes(b"the weights of the run")
    path = run(tmp_path, "weighted", checkpoint=str(weights))
    recorded = json.loads(path.read_text())["checkpoint"]["sha256"]
    code, out, err = verify(capsys, path, "--episodes", "1", "--weights-dir", str(published))
    assert code == 0, out + err
    assert f"weights {recorded[:8]}: {weights} (found by hash" in out
    # At the recorded path but not in a searched folder: not found, though the path exists.
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 3 and f"not-verifiable: weights {recorded[:8]} not published" in out
    # Moved away from the recorded path, into another folder given: found there.
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    weights.rename(elsewhere / "renamed.safetensors")
    assert verify(capsys, path, "--episodes", "1", "--weights-dir", str(elsewhere))[0] == 0
    # Other bytes at the recorded path: never loaded, not verifiable.
    weights.write_bytes(b"other weights at the same path")
    (elsewhere / "renamed.safetensors").unlink()
    code, out, _ = verify(capsys, path, "--episodes", "1", "--weights-dir", str(published))
    assert code == 3 and f"weights {recorded[:8]} not published" in out
    assert f"(the run recorded {weights})" in out
    # --checkpoint still works, held to the hash.
    kept = tmp_path / "kept.bin"
    kept.write_bytes(b"the weights of the run")
    assert verify(capsys, path, "--episodes", "1", "--checkpoint", str(kept))[0] == 0
    code, _, err = verify(capsys, path, "--episodes", "1", "--checkpoint", str(weights))
    assert code == 1 and "refused: checkpoint " in err and "its SHA-256 is " in err


def test_weights_under_cortexmt_home_are_found(tmp_path, capsys, monkeypatch):
    home = tmp_path / "home"
    (home / "weights").mkdir(parents=True)
    weights = tmp_path / "run.safetensors"
    weights.write_bytes(b"weights published in the cache")
    path = run(tmp_path, "weighted", checkpoint=str(weights))
    weights.rename(home / "weights" / "cached.safetensors")
    monkeypatch.setenv("CORTEXMT_HOME", str(home))
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert code == 0, out + err
    assert str(home / "weights" / "cached.safetensors") in out


def test_another_cpu_or_torch_build_is_compared_as_paired_samples(tmp_path, capsys):
    import torch  # loaded, as for a torch agent: its kernels' instruction set is recorded

    path = run(tmp_path, episodes=1)
    hardware = json.loads(path.read_text())["hardware"]
    here = cpu()
    assert {k: hardware[k] for k in here} == here and "cpu_vendor" in here
    assert here["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert hardware["torch_build"] == torch.__version__
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 0 and f"CPU: {' / '.join(here.values())} (as recorded)" in out
    for field, other in (("cpu_model", "Another CPU"), ("torch_build", "2.14.1+cpu")):
        edit(path, lambda data, f=field, o=other: data["hardware"].update({f: o}))
        code, out, err = verify(capsys, path, "--episodes", "1")
        assert code == 0, out + err
        assert f"{other}" in out and "compared as paired samples, not bit for bit" in out
        assert out.rstrip().splitlines()[-1].startswith("reproduced: replayed - recorded")


def another_cpus_run(tmp_path, **options) -> Path:
    path = run(tmp_path, **options)
    edit(path, lambda data: data["hardware"].update(cpu_model="Another CPU"))
    return path


def set_scores(path: Path, scores: list[float], task: str = TASK) -> None:
    def change(data):
        for episode, score in zip(data["tasks"][task]["episodes"], scores, strict=True):
            episode["score"] = score

    edit(path, change)


def test_another_cpus_run_is_reproduced_within_the_margin_by_a_tost(tmp_path, capsys):
    """Replayed scores that differ from the recorded ones by noise, as another CPU's do, are
    shown equivalent; the report gives the difference, its paired error, the interval and
    the TOST's p-value, and the share of bit-equal episodes."""
    path = another_cpus_run(tmp_path, episodes=6, batch_size=3)
    original = [e["score"] for e in json.loads(path.read_text())["tasks"][TASK]["episodes"]]
    assert original == [0.0] * 6  # random actions never hold the pen
    set_scores(path, [2.0, 0.0, 2.0, 0.0, 2.0, 0.0])  # replayed - recorded: -2, 0, -2, ...
    code, out, err = verify(capsys, path, "--episodes", "6")
    assert code == 0, out + err
    verdict = out.rstrip().splitlines()[-1]
    assert verdict.startswith(
        "reproduced: replayed - recorded Tasks avg -1.00 ± 0.45 (paired standard error), 90 % "
        "interval [-1.90, -0.10] within ±6 (TOST p = "
    )
    assert verdict.endswith("; 3 of 6 replayed episodes bit-equal (batches of 3)")


def test_a_shifted_result_on_another_cpu_is_not_reproduced(tmp_path, capsys):
    """One edited episode of six passed the old --statistical check (within 3 errors of 0);
    the TOST cannot show it within the margin, nor six edited ones."""
    path = another_cpus_run(tmp_path, episodes=6, batch_size=3)
    set_scores(path, [100.0] + [0.0] * 5)
    code, out, _ = verify(capsys, path, "--episodes", "6")
    assert code == 1
    assert "not-reproduced: replayed - recorded Tasks avg -16.67 ± 16.67" in out
    assert "NOT within ±6" in out and "further from these than another CPU's rounding" in out
    set_scores(path, [100.0] * 6)
    code, out, _ = verify(capsys, path, "--episodes", "6")
    assert code == 1 and "not-reproduced: replayed - recorded Tasks avg -100.00 ± 0.00" in out


def test_one_task_moved_on_its_own_is_not_reproduced(tmp_path, capsys):
    """A 10-point shift of one task of two moves the mean over tasks by 5, inside the margin;
    the per-task check finds it (every difference of that task the same)."""
    path = another_cpus_run(tmp_path, tasks=(TASK, "adroit-relocate"), episodes=3)
    set_scores(path, [10.0] * 3, task="adroit-relocate")
    code, out, _ = verify(capsys, path, "--episodes", "3")
    assert code == 1
    assert "within ±6" in out and "moved beyond chance (Holm, 1 %): adroit-relocate -10.00" in out
    assert out.rstrip().splitlines()[-1].startswith("not-reproduced:")


def test_a_margin_can_be_given(tmp_path, capsys):
    path = another_cpus_run(tmp_path, episodes=6, batch_size=3)
    set_scores(path, [2.0, 0.0, 2.0, 0.0, 2.0, 0.0])
    assert verify(capsys, path, "--episodes", "6", "--margin", "1")[0] == 1  # -1.9 is outside
    with pytest.raises(SystemExit):
        main(["verify", str(path), "--margin", "0"])
    assert "--margin must be > 0 points, got 0.0" in capsys.readouterr().err


def test_a_file_that_does_not_record_its_cpu_is_compared_as_paired_samples(tmp_path, capsys):
    path = run(tmp_path, episodes=1)
    edit(path, lambda data: [data["hardware"].pop(k, None) for k in CPU_FIELDS])
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 0 and "CPU played on: not recorded (files of this age; here " in out
    assert out.rstrip().splitlines()[-1].startswith("reproduced: ")


def test_other_simulator_versions_are_not_verifiable(tmp_path, capsys, monkeypatch):
    path = run(tmp_path, episodes=1)
    real = machine.installed_versions()
    monkeypatch.setattr(machine, "installed_versions", lambda: {**real, "mujoco": "3.9.9"})
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 3
    expected = f"not-verifiable: simulator pins differ: mujoco {real['mujoco']} at the results'"
    assert f"{expected} commit, 3.9.9 installed" in out


def test_a_commit_that_is_no_commit_id_is_refused_and_git_writes_nothing(
    tmp_path, capsys, monkeypatch
):
    """A results file is untrusted: its commit went to `git show COMMIT:PATH` unchecked, and
    `--output=x.txt` made git write a file."""
    path = run(tmp_path, episodes=1)
    edit(path, lambda data: data.update(commit="--output=x.txt"))
    monkeypatch.chdir(tmp_path)

    def written():
        return [*PROJECT.glob("x.txt*"), *tmp_path.glob("x.txt*")]

    assert written() == []
    try:
        code, out, err = verify(capsys, path, "--episodes", "1")
        assert written() == []
    finally:
        for file in written():
            file.unlink()
    assert code == 1 and out == ""
    assert err.strip() == (
        f"cortexmt-leaderboard verify: refused: {path}: field commit: expected 40 lowercase "
        "hex digits (a git commit id), got '--output=x.txt'"
    )


@pytest.mark.parametrize(
    ("field", "change", "expected"),
    [
        ("commit", lambda d: d.update(commit=d["commit"].upper()), "40 lowercase hex digits"),
        ("agent", lambda d: d.update(agent="evil..module:Agent"), "a registered agent name or"),
        (
            "agent_options",
            lambda d: d.update(agent_options={"checkpoint": "/elsewhere.safetensors"}),
            "a Python identifier other than checkpoint, device, search_path",
        ),
        (
            "tasks",
            lambda d: d["tasks"].update({"../../outside": d["tasks"][TASK]}),
            "CortexMT task names",
        ),
        (
            "command --batch-size",
            lambda d: d.update(command=d["command"] + " --batch-size=-1"),
            "a positive integer",
        ),
    ],
)
def test_recorded_values_that_reach_git_a_path_or_an_import_are_checked(
    tmp_path, capsys, field, change, expected
):
    path = run(tmp_path, episodes=1)
    edit(path, change)
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert code == 1 and out == ""
    assert f"refused: {path}: field {field}: expected {expected}" in err
    assert len(err.strip().splitlines()) == 1


def test_an_agent_that_cannot_be_imported_is_not_verifiable(tmp_path, capsys):
    path = run(tmp_path, episodes=1)
    edit(path, lambda data: data.update(agent="not_installed_anywhere:Agent"))
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 3
    assert "not-verifiable: agent 'not_installed_anywhere:Agent' cannot be loaded here" in out


def test_an_agent_by_import_path_is_imported_from_agent_path(tmp_path, capsys, monkeypatch):
    """An outside agent (a folder of its own, not installed) recorded by import path."""
    from cortexmt.agents import SEARCH_PATH_VARIABLE

    monkeypatch.setenv(SEARCH_PATH_VARIABLE, "")  # restored after the test, as is sys.path
    monkeypatch.setattr(sys, "path", list(sys.path))
    folder = tmp_path / "outside"
    folder.mkdir()
    (folder / "verify_outside_agent.py").write_text(TEST_AGENTS)
    path = run(tmp_path, "weighted", episodes=1)  # the same class, registered
    edit(path, lambda data: data.update(agent="verify_outside_agent:Weighted"))
    try:
        code, out, _ = verify(capsys, path, "--episodes", "1")
        assert code == 3 and "no module named 'verify_outside_agent'" in out
        code, out, err = verify(capsys, path, "--episodes", "1", "--agent-path", str(folder))
        assert code == 0, out + err
        assert out.rstrip().splitlines()[-1].startswith("exact: 1 of 1")
    finally:
        sys.modules.pop("verify_outside_agent", None)
    code, _, err = verify(capsys, path, "--agent-path", str(tmp_path / "absent"))
    assert code == 1 and f"{tmp_path / 'absent'}: no such folder" in err


def test_pins_of_a_commit_not_in_the_checkout_cannot_be_checked():
    note = machine.check_simulators("0" * 40)
    assert note.startswith("simulator pins: cannot be checked, commit 0000")


def test_a_file_has_one_hash_per_order_of_its_metadata(tmp_path):
    from safetensors.numpy import save_file

    path = tmp_path / "a.safetensors"
    save_file({"e": np.arange(3, dtype=np.float32)}, str(path), {"a": "1", "b": "2", "c": "3"})
    hashes = file_hashes(path)
    assert len(hashes) == 6
    # The order safetensors wrote is one of them: the file's own hash.
    import hashlib

    assert hashlib.sha256(path.read_bytes()).hexdigest() in hashes


def test_a_few_shot_run_is_replayed_from_the_adaptation_it_records(tmp_path, capsys, demos):
    path = run(tmp_path, "adapting", tasks=(UNSEEN,), episodes=1, fewshot_demos=2)
    assert "state" in json.loads(path.read_text())["adaptation"]["tasks"][UNSEEN]
    demos.missing()  # the recorded state is enough: no demos needed
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert code == 0, out + err
    assert f"{UNSEEN}: adaptation from the results file's state" in out

    def other_state(data):
        data["adaptation"]["tasks"][UNSEEN]["state"]["embedding"][0] += 0.5

    edit(path, other_state)  # no longer the recorded file: adapting again needs the demos
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 3
    assert f"not-verifiable: {UNSEEN}: its adaptation is not in the results file" in out
    assert "needs its demonstrations under $CORTEXMT_HOME: no dataset for" in out


def test_a_few_shot_run_without_its_state_is_adapted_again_to_the_same_hash(
    tmp_path, capsys, demos, monkeypatch
):
    path = run(tmp_path, "big-adapting", tasks=(UNSEEN,), episodes=1, fewshot_demos=2)
    assert "state" not in json.loads(path.read_text())["adaptation"]["tasks"][UNSEEN]
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert code == 0, out + err
    assert f"{UNSEEN}: adapted again, the recorded file's hash" in out

    other = [fake_episode(seed + 10, 12) for seed in range(2)]
    for episode, seed in zip(other, range(2), strict=True):
        episode["seed"] = np.asarray(seed)  # same demo seeds, other arrays
    import cortexmt.datasets as datasets

    monkeypatch.setattr(datasets, "load_episodes", lambda task, size=96, home=None: other)
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 1
    assert f"adaptation of {UNSEEN} differs: adapted again from demos [0, 1]" in out
    assert "| - | - | NO |" in out
    # On another CPU (which adapts to other arrays), the episodes are played with the new
    # adaptation and their scores compared.
    edit(path, lambda data: data["hardware"].update(cpu_model="Another CPU"))
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert f"{UNSEEN}: adapted again, other arrays than the recorded file" in out
    assert "| - | - | NO |" not in out and "adaptation of" not in out
    assert code == 0 and "reproduced: replayed - recorded Tasks avg +0.00 ± 0.00" in out


def test_an_adaptation_file_is_the_same_bytes_every_time_it_is_written(tmp_path):
    """Its hash goes into the results file: safetensors' several metadata entries came out
    in another order from one write to the next, and so under another hash."""
    import hashlib

    from cortexmt import fewshot

    state = {"embedding": np.arange(8, dtype=np.float32)}
    digests = {
        hashlib.sha256(
            fewshot.write_adaptation(
                tmp_path / f"{i}.safetensors", state, 1.5, [0, 1], "te-search"
            ).read_bytes()
        ).hexdigest()
        for i in range(8)
    }
    assert len(digests) == 1
    record = fewshot.record(tmp_path / "0.safetensors", state)
    assert record["demo_seeds"] == [0, 1] and record["seconds"] == 1.5


def test_a_run_is_replayed_at_its_scale_and_a_version_1_file_still_verifies(tmp_path, capsys):
    path = run(tmp_path, "seeing", episodes=1, observation=ObservationConfig(32, 40))
    assert json.loads(path.read_text())["render_size"] == 40
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert code == 0, out + err
    edit(path, lambda data: data.update(render_size=48))  # other frames, other actions
    assert verify(capsys, path, "--episodes", "1")[0] == 1

    def version_1(data):
        del data["render_size"]
        data["schema_version"] = 1

    old = run(tmp_path, "seeing", name="old.json", episodes=1)  # 32 px, no crop
    edit(old, version_1)  # as files written before render_size read
    code, out, err = verify(capsys, old, "--episodes", "1")
    assert code == 0, out + err


def board_run(tmp_path: Path) -> tuple[Path, Path]:
    """A leaderboard folder with the project's schema and one results file in it."""
    root = tmp_path / "board"
    (root / "submissions" / "random").mkdir(parents=True)
    (root / "schema.json").write_text((PROJECT / "leaderboard" / "schema.json").read_text())
    return root, run(tmp_path, episodes=2, name="board/submissions/random/val-2ep.json")


def test_record_writes_a_new_verdict_record_each_time(tmp_path, capsys):
    from cortexmt.verification import latest_verdicts

    root, path = board_run(tmp_path)
    code, out, err = verify(capsys, path, "--episodes", "1", "--seed", "5", "--root", str(root))
    assert code == 0 and "record:" not in out and not (root / "verification").exists()
    written = []
    for _ in range(2):
        code, out, err = verify(capsys, path, "--episodes", "1", "--record", "--root", str(root))
        assert code == 0, out + err
        written.append(Path(out.rstrip().splitlines()[-1].removeprefix("record: ")))
    assert written[0] != written[1] and all(p.is_file() for p in written)
    assert written[0].parent == root / "verification" / "records" / "random"
    assert re.fullmatch(r"val-2ep--\d{8}T\d{6}Z(-\d+)?\.json", written[0].name)
    record = json.loads(written[1].read_text())
    assert record["schema"] == "cortexmt-verification/1"
    assert record["results_file"] == "submissions/random/val-2ep.json"
    assert record["results_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert record["verdict"] == "exact" and record["reason"].startswith("2 of 2 replayed")
    assert (record["episodes_per_task"], record["episodes_replayed"], record["bit_equal"]) == (
        1,
        2,
        2,
    )
    assert record["difference"] is None and record["margin"] is None  # bit for bit: no test
    assert record["cpu"] == cpu() and record["commit"] == git_commit()
    assert record["command"].startswith(f"cortexmt-leaderboard verify {path} --episodes 1 --seed")
    assert record["command"].endswith("--record") and record["wall_time_s"] >= 0
    assert latest_verdicts(root) == {"submissions/random/val-2ep.json": record}
    # The same file played on another CPU: a new record, the newest, with the test's numbers.
    edit(path, lambda data: data["hardware"].update(cpu_model="Another CPU"))
    assert latest_verdicts(root) == {}  # the records checked other bytes
    code, out, _ = verify(capsys, path, "--episodes", "2", "--record", "--root", str(root))
    assert code == 0
    record = json.loads(Path(out.rstrip().splitlines()[-1].removeprefix("record: ")).read_text())
    assert record["verdict"] == "reproduced" and record["margin"] == 6.0
    assert record["difference"] == 0.0 and record["paired_error"] == 0.0
    assert latest_verdicts(root)["submissions/random/val-2ep.json"] == record
    assert len(list((root / "verification" / "records" / "random").iterdir())) == 3


def test_record_is_refused_for_a_file_outside_the_leaderboard(tmp_path, capsys):
    root, _ = board_run(tmp_path)
    outside = run(tmp_path, episodes=1, name="outside.json")
    code, out, err = verify(capsys, outside, "--record", "--root", str(root))
    assert code == 1 and out == ""
    assert f"refused: {outside} is not a results file of the leaderboard at {root}" in err


def test_not_verifiable_is_recorded_too(tmp_path, capsys):
    root, path = board_run(tmp_path)
    edit(path, lambda data: data.update(agent="not_installed_anywhere:Agent"))
    code, out, _ = verify(capsys, path, "--record", "--root", str(root))
    assert code == 3
    record = json.loads(Path(out.rstrip().splitlines()[-1].removeprefix("record: ")).read_text())
    assert record["verdict"] == "not-verifiable" and "cannot be loaded here" in record["reason"]
    assert record["episodes_replayed"] == 0 and record["mode"] is None
    assert "chosen by --seed " in out and "; not replayed" in out
