"""``cortexmt-leaderboard verify``: results files made here by the harness on cheap agents
(no pixels, adroit-pen's 100-step episodes), then played again and checked."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import numpy as np
import pytest
from agent_packages import install_agent_package
from frozen_agents import fake_episode

import cortexmt.verify as verify_module
from cortexmt.catalogue import ObservationConfig
from cortexmt.cli.leaderboard import main
from cortexmt.evaluation import EvalConfig, evaluate
from cortexmt.provenance import CPU_FIELDS, cpu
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
    assert f"| 400* | {recorded['score']!r} | {recorded['return']!r} |" in out
    assert out.rstrip().endswith(
        "all equal: 1 of 1 replayed episodes equal (1 chosen, the rest "
        "their batchmates in batches of 10)"
    )
    assert "episodes chosen per task: 1 (--seed 7)" in out


def test_batches_replayed_by_two_workers_are_the_same_episodes(tmp_path, capsys):
    path = run(tmp_path, episodes=4, batch_size=1)
    alone = verify(capsys, path, "--episodes", "4", "--seed", "0")
    shared = verify(capsys, path, "--episodes", "4", "--seed", "0", "--workers", "2")
    assert alone[0] == shared[0] == 0 and alone[1] == shared[1]
    assert "all equal: 4 of 4 replayed episodes equal" in shared[1]
    with pytest.raises(SystemExit):
        main(["verify", str(path), "--workers", "0"])
    assert "--workers must be >= 1, got 0" in capsys.readouterr().err


def test_a_seed_chooses_the_same_episodes_and_none_draws_one(tmp_path, capsys):
    path = run(tmp_path, episodes=4, batch_size=1)
    chosen = [verify(capsys, path, "--episodes", "2", "--seed", "3")[1] for _ in range(2)]
    assert chosen[0] == chosen[1] and chosen[0].count("* |") == 2
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 0 and "episodes chosen per task: 1 (--seed " in out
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
    assert f"| 401* | {tampered if field == 'score' else recorded['score']!r}" in out
    assert f"{TASK} seed 401: recorded score" in out and "| NO |" in out
    assert out.count("| yes |") == 1  # seed 400 still checks out
    assert "MISMATCH: 1 of 2 replayed episodes equal" in out


def test_a_batch_coupled_agent_is_replayed_in_its_whole_batch(tmp_path, capsys):
    # No --batch-size in the command: the default (10) is read at the results' commit.
    path = run(tmp_path, "coupled", episodes=3)
    assert "--batch-size" not in json.loads(path.read_text())["command"]
    code, out, err = verify(capsys, path, "--episodes", "1", "--seed", "1")
    assert code == 0, out + err
    assert "batch size 10 (cortexmt-eval's default at commit" in out
    assert "all equal: 3 of 3 replayed episodes equal (1 chosen" in out


def test_a_command_that_is_not_the_harness_is_refused_for_its_unknown_batch_size(tmp_path, capsys):
    path = run(tmp_path, "coupled", episodes=1)
    edit(path, lambda data: data.update(command="python my_benchmark.py"))
    code, _, err = verify(capsys, path, "--episodes", "1")
    assert code == 1
    assert "refused: the file records the command 'python my_benchmark.py'" in err
    assert "lockstep batch size its episodes were played in is unknown" in err


def test_weights_that_changed_since_the_run_are_refused(tmp_path, capsys):
    weights = tmp_path / "weights.bin"
    weights.write_bytes(b"the weights of the run")
    path = run(tmp_path, "weighted", checkpoint=str(weights))
    assert verify(capsys, path, "--episodes", "1")[0] == 0
    recorded = json.loads(path.read_text())["checkpoint"]["sha256"]
    weights.write_bytes(b"other weights at the same path")
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert code == 1 and out == ""
    assert f"refused: checkpoint {weights}: its SHA-256 is " in err
    assert f"the results were played with {recorded}" in err
    kept = tmp_path / "kept.bin"  # the run's weights, found elsewhere
    kept.write_bytes(b"the weights of the run")
    assert verify(capsys, path, "--episodes", "1", "--checkpoint", str(kept))[0] == 0
    code, _, err = verify(capsys, path, "--episodes", "1", "--checkpoint", str(weights))
    assert code == 1 and "its SHA-256 is " in err


def test_a_run_records_its_cpu_and_another_cpu_is_refused(tmp_path, capsys):
    import torch  # loaded, as for a torch agent: its kernels' instruction set is recorded

    path = run(tmp_path, episodes=1)
    hardware = json.loads(path.read_text())["hardware"]
    here = cpu()
    assert {k: hardware[k] for k in here} == here and "cpu_vendor" in here
    assert here["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 0 and f"CPU: {' / '.join(here.values())} (as recorded)" in out
    edit(path, lambda data: data["hardware"].update(cpu_model="Another CPU"))
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert code == 1 and out == ""
    assert "refused: the run was played on another CPU or torch build (" in err
    assert "Another CPU" in err


def test_a_run_records_its_torch_build_and_another_build_is_refused(tmp_path, capsys):
    import torch

    path = run(tmp_path, episodes=1)
    assert json.loads(path.read_text())["hardware"]["torch_build"] == torch.__version__
    edit(path, lambda data: data["hardware"].update(torch_build="2.14.1+cpu"))
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert code == 1 and out == "" and "2.14.1+cpu; here " in err


def test_another_cpus_run_is_checked_statistically_and_a_shifted_one_fails(tmp_path, capsys):
    """--statistical replays another CPU's run instead of refusing it, and passes it while its
    scores differ by chance only: one edited episode of six passes (the mode's stated limit),
    five fail, and scores that all differ by the same amount fail too (no spread to excuse it)."""
    path = run(tmp_path, episodes=6, batch_size=3)
    edit(path, lambda data: data["hardware"].update(cpu_model="Another CPU"))
    assert verify(capsys, path, "--episodes", "6")[0] == 1  # bit for bit: refused
    code, out, err = verify(capsys, path, "--episodes", "6", "--statistical")
    assert code == 0, out + err
    assert "compared as paired samples, not bit for bit" in out
    assert "consistent: replayed - recorded score +0.00 ± 0.00" in out
    assert "6 of 6 replayed episodes equal" in out
    original = [e["score"] for e in json.loads(path.read_text())["tasks"][TASK]["episodes"]]
    assert original == [0.0] * 6  # random actions never hold the pen: each edit is -100

    def raise_scores(count):
        def change(data):
            for episode in data["tasks"][TASK]["episodes"][:count]:
                episode["score"] = 100.0

        return change

    edit(path, raise_scores(1))
    code, out, _ = verify(capsys, path, "--episodes", "6", "--statistical")
    assert code == 0 and "consistent: replayed - recorded score -16.67 ± 16.67" in out
    edit(path, raise_scores(5))
    code, out, _ = verify(capsys, path, "--episodes", "6", "--statistical")
    assert code == 1 and "INCONSISTENT: replayed - recorded score -83.33 ± 16.67" in out
    assert "further from these than another CPU's rounding explains" in out
    edit(path, raise_scores(6))
    code, out, _ = verify(capsys, path, "--episodes", "6", "--statistical")
    assert code == 1 and "INCONSISTENT: replayed - recorded score -100.00 ± 0.00" in out


def test_a_file_that_does_not_record_its_cpu_is_replayed_with_a_note(tmp_path, capsys):
    path = run(tmp_path, episodes=1)
    edit(path, lambda data: [data["hardware"].pop(k, None) for k in CPU_FIELDS])
    code, out, _ = verify(capsys, path, "--episodes", "1")
    assert code == 0 and "CPU played on: not recorded (files of this age; here " in out


def test_other_simulator_versions_are_refused(tmp_path, capsys, monkeypatch):
    path = run(tmp_path, episodes=1)
    real = verify_module.installed_versions()
    monkeypatch.setattr(verify_module, "installed_versions", lambda: {**real, "mujoco": "3.9.9"})
    code, out, err = verify(capsys, path, "--episodes", "1")
    assert code == 1 and out == ""
    expected = f"refused: simulator pins differ: mujoco {real['mujoco']} at the results' commit"
    assert f"{expected}, 3.9.9 installed" in err


def test_pins_of_a_commit_not_in_the_checkout_cannot_be_checked():
    note = verify_module.check_simulators("0" * 40)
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
    code, _, err = verify(capsys, path, "--episodes", "1")
    assert code == 1
    assert f"refused: {UNSEEN}: its adaptation is not in the results file" in err
    assert "needs its demonstrations under $CORTEXMT_HOME: no dataset for" in err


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
    # Statistically (another CPU adapts to other arrays), the episodes are played with the
    # new adaptation and their scores compared.
    code, out, err = verify(capsys, path, "--episodes", "1", "--statistical")
    assert f"{UNSEEN}: adapted again, other arrays than the recorded file" in out
    assert "| - | - | NO |" not in out and "adaptation of" not in out
    assert code == 0 and "consistent: replayed - recorded score +0.00 (a task has 1" in out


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
