"""Data-parallel training (``torchrun --nproc-per-node 2 --no-python cortexmt-train``, gloo
on the CPU) computes what one process computes, writes what one process writes, resumes
like it, and a failing rank stops the run; ``--device`` and ``--amp``.

Two processes and one draw the same global batches and differ only in the order of
floating-point sums (each process encodes its own share; DDP sums the gradients), so they
agree within tolerances, not bit for bit, and how far rounding carries over 30 steps
depends on the CPU: the top adapter's biases and the BatchNorm's running mean have a loss
gradient of zero up to rounding (the BatchNorm removes any constant shift of its input),
and Adam turns rounding into steps of up to the learning rate. So the two-process run is
held to the spread of one process against itself at another thread count, measured in the
same test (with floors, :data:`LOSS_TOLERANCE`): on an Intel machine two processes were
within 5e-8 of one in their losses and 9e-8 in the optimiser's moments where one process
at 2 threads was 2e-6 from itself at 1; on an AMD EPYC, 6.1e-6 and 8.8e-5 where 1 against
2 threads gave 6.2e-5 and 6.9e-4 (training moves the loss by 6e-2 over the 30 steps).
Checkpoints are compared by what they compute:
actions within 4e-5 after 20 steps and 2e-4 after 30 (:data:`ACTION_TOLERANCE` 1e-3; one
epoch of training moves them by 0.17).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from ddp_worker import episodes, prepare
from frozen_agents import TASKS
from safetensors import safe_open
from safetensors.torch import load_file

#: The least difference allowed between one process and two on a step's loss, and on an
#: optimiser statistic: more where one process differs more from itself at 2 threads.
LOSS_TOLERANCE = 1e-6
#: Largest difference allowed between the actions of their checkpoints (eval mode).
ACTION_TOLERANCE = 1e-3
WORKER = Path(__file__).parent / "ddp_worker.py"
#: The run: warm-up epoch on cached encoder outputs (i.i.d. batches, middle adapters held),
#: then full steps through the last block from a cached frozen prefix (runs of 8 samples).
RUN = ["--preset", "c-middle-c-top-last1", "--tasks", *TASKS, "--batch-size", "16", "--demos", "2"]
RUN += ["--steps-per-epoch", "10", "--warmup-epochs", "1", "--val-every", "1"]


def environment(tmp_path: Path, **env) -> dict:
    return {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "CORTEXMT_HOME": str(tmp_path / "home"),  # never the user's cache
        **env,
    }


def torchrun(tmp_path: Path, argv: list[str], **env) -> None:
    """The worker under ``torchrun --nproc-per-node 2``; it must succeed."""
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    command += ["--nproc-per-node", "2", str(WORKER), *argv]
    done = subprocess.run(
        command, env=environment(tmp_path, **env), capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr[-3000:]


def launch_ranks(tmp_path: Path, argv: list[str], wait: float = 60, **env) -> list:
    """The worker as 2 processes started with the variables torchrun would give them (as a
    cluster scheduler starts ranks): [(return code, output)] by rank, once rank 0 ended
    (within ``wait`` seconds); a rank still running after rank 0 failed is ended, as
    torchrun ends the others when one fails."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = str(probe.getsockname()[1])
    ranks, outputs = [], [tmp_path / f"rank{rank}.txt" for rank in range(2)]
    for rank, output in enumerate(outputs):
        variables = {"RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": "2"}
        variables |= {"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": port}
        with open(output, "w") as stream:
            ranks.append(
                subprocess.Popen(
                    [sys.executable, str(WORKER), *argv],
                    env=environment(tmp_path, **env, **variables),
                    stdout=stream,
                    stderr=subprocess.STDOUT,
                )
            )
    grace = 10 if ranks[0].wait(timeout=wait) == 0 else 1  # a hang fails the test here
    for rank in ranks[1:]:
        try:
            rank.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            rank.kill()
    return [(rank.wait(), output.read_text()) for rank, output in zip(ranks, outputs, strict=True)]


def actions_gap(one: Path, two: Path) -> float:
    """The largest difference between two checkpoints' actions on every training sample."""
    import cortexmt.datasets as datasets
    from cortexmt.policies import encoders
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
    from cortexmt.policies.adapters.training_adapters import embedding_rows
    from cortexmt.policies.imitation.policy_files import load_policy

    encoder = encoders.make_encoder("small-test", pretrained=False)
    data = datasets.DemoWindows.from_episodes(episodes())
    index = np.arange(len(data))
    rows = torch.from_numpy(embedding_rows(TASKS)[data.task_positions[index]])
    actions = []
    for path in (one, two):
        policy, _ = load_policy(path, AdaptersPolicy, encoder=encoder)
        with torch.no_grad():
            actions.append(policy.act_on_samples(data, index, policy.task_embedding(rows)))
    return float((actions[0] - actions[1]).abs().max())


def moments_gap(one: Path, two: Path) -> float:
    a, b = load_file(one), load_file(two)
    assert a.keys() == b.keys()  # the same parameters have optimiser state
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)


def metadata(path: Path) -> dict:
    with safe_open(str(path), "pt") as handle:
        return handle.metadata()


@pytest.fixture
def one_thread():
    """The one-process run at the ranks' thread count (their OMP_NUM_THREADS=1): sums over
    2 threads round differently (6e-5 in the losses was seen when the suite ran unset)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_two_processes_train_validate_and_resume_as_one(tmp_path, monkeypatch, one_thread):
    from cortexmt.cli.train import main

    monkeypatch.setenv("CORTEXMT_HOME", str(tmp_path / "home"))
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    prepare(monkeypatch.setattr, tmp_path / "one.json")
    one, two = tmp_path / "one", tmp_path / "two"
    losses = {"CORTEXMT_TEST_LOSSES": str(tmp_path / "two.json")}
    # 20 steps, then each run resumed and extended by an epoch of 10 more.
    assert main([*RUN, "--epochs", "2", "--workdir", str(one)]) == 0
    torchrun(tmp_path, [*RUN, "--epochs", "2", "--workdir", str(two)], **losses)
    assert main([*RUN, "--epochs", "3", "--workdir", str(one)]) == 0
    resumed = launch_ranks(tmp_path, [*RUN, "--epochs", "3", "--workdir", str(two)], **losses)
    assert [code for code, _ in resumed] == [0, 0], resumed[0][1][-3000:]
    assert "resumed after epoch 2" in resumed[0][1]
    # The rounding spread of this CPU: the one-process run again, at 2 threads.
    torch.set_num_threads(2)
    assert main([*RUN, "--epochs", "3", "--workdir", str(tmp_path / "one-2-threads")]) == 0
    recorded = json.loads((tmp_path / "one.json").read_text())
    one_losses, spread_losses = recorded[:30], recorded[30:]
    two_losses = json.loads((tmp_path / "two.json").read_text())
    assert len(one_losses) == len(two_losses) == len(spread_losses) == 30
    loss_gap, loss_spread = (
        max(abs(a - b) for a, b in zip(one_losses, other, strict=True))
        for other in (two_losses, spread_losses)
    )
    action_gaps = [
        actions_gap(one / f, two / f) for f in ("epoch002.safetensors", "epoch003.safetensors")
    ]
    state = "state.safetensors"
    state_gap = moments_gap(one / state, two / state)
    state_spread = moments_gap(one / state, tmp_path / "one-2-threads" / state)
    print(
        f"largest differences: losses {loss_gap:.1e} (1 against 2 threads {loss_spread:.1e}), "
        f"actions {action_gaps}, state {state_gap:.1e} (1 against 2 threads {state_spread:.1e})"
    )
    assert loss_gap <= max(LOSS_TOLERANCE, loss_spread)
    assert state_gap <= max(LOSS_TOLERANCE, state_spread)
    assert max(action_gaps) <= ACTION_TOLERANCE
    assert abs(one_losses[0] - one_losses[-1]) > 100 * LOSS_TOLERANCE  # the weights moved
    # Rank 0 alone validated, once per epoch; both runs keep epoch 3 as the best.
    validated = sorted(p.name for p in two.glob("validated-by-*"))
    assert validated == [f"validated-by-rank0-val-epoch00{e}" for e in (1, 2, 3)]
    assert (two / "best.safetensors").read_bytes() == (two / "epoch003.safetensors").read_bytes()
    runtime = json.loads(metadata(two / "epoch003.safetensors")["extra"])["runtime"]
    assert runtime == {"device": "cpu", "amp": None, "processes": 2}
    assert (two / "command.txt").read_text().startswith("cortexmt-train --preset")


def test_a_failing_rank_says_which_and_the_others_stop(tmp_path):
    """Rank 1 raises at its third step: it names itself; rank 0, in a collective with it,
    stops on its own (no launcher ends it here) and says why."""
    argv = [*RUN, "--epochs", "2", "--workdir", str(tmp_path / "run")]
    (zero, zero_err), (first, first_err) = launch_ranks(
        tmp_path, argv, CORTEXMT_TEST_FAIL="1:3:raise"
    )
    assert first == 1 and zero == 1
    assert "cortexmt-train: rank 1 of 2: failed: RuntimeError: injected failure at step 3" in (
        first_err
    )
    assert "cortexmt-train: rank 0 of 2: failed:" in zero_err
    assert "a collective with the other processes failed" in zero_err


def test_a_hung_rank_times_the_run_out(tmp_path):
    """Rank 1 hangs at its third step: rank 0 gives up after ``--dist-timeout`` seconds."""
    argv = [*RUN, "--epochs", "2", "--workdir", str(tmp_path / "run"), "--dist-timeout", "3"]
    start = time.perf_counter()
    (zero, zero_err), _ = launch_ranks(tmp_path, argv, wait=45, CORTEXMT_TEST_FAIL="1:3:hang")
    assert zero == 1 and time.perf_counter() - start < 45
    assert "cortexmt-train: rank 0 of 2: failed:" in zero_err and "Timed out" in zero_err


def test_a_device_this_machine_lacks_is_a_usage_error(capsys):
    from cortexmt.cli.train import main

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA: the message for its absence cannot show")
    with pytest.raises(SystemExit) as exit_info:
        main(["--device", "cuda"])
    assert exit_info.value.code == 2
    assert "--device cuda: torch finds no CUDA device on this machine" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--amp", "float16"])
    assert "--amp float16 needs --device cuda" in capsys.readouterr().err


def test_single_task_heads_refuse_torchrun(capsys, monkeypatch):
    from cortexmt.cli.train import main

    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    with pytest.raises(SystemExit) as exit_info:
        main(["--agent", "single-task-cls"])
    assert exit_info.value.code == 2
    assert "trains in one process: run it without torchrun" in capsys.readouterr().err


def test_a_global_batch_that_does_not_split_is_refused(data, small_encoder, tmp_path):
    from frozen_agents import config

    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer
    from cortexmt.policies.imitation.distributed import Runtime
    from cortexmt.policies.imitation.training import TrainingError

    with pytest.raises(TrainingError, match="must split evenly between the 3 processes"):
        AdaptersTrainer(config(), data, tmp_path, small_encoder, runtime=Runtime(world_size=3))


def test_bfloat16_autocast_trains_records_itself_and_resumes_only_in_kind(
    data, small_encoder, tmp_path
):
    from frozen_agents import config

    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer
    from cortexmt.policies.imitation.distributed import Runtime
    from cortexmt.policies.imitation.training import TrainingError

    amp = Runtime(amp="bfloat16")
    trainer = AdaptersTrainer(config(epochs=1), data, tmp_path, small_encoder, runtime=amp)
    assert torch.isfinite(torch.tensor(trainer.train_epoch(progress=False)))
    extra = json.loads(metadata(trainer.save())["extra"])
    assert extra["runtime"] == amp.record()
    with pytest.raises(TrainingError, match="trained with --amp bfloat16, not off"):
        AdaptersTrainer(config(epochs=2), data, tmp_path, small_encoder).resume()
    again = AdaptersTrainer(config(epochs=2), data, tmp_path, small_encoder, runtime=amp)
    assert again.resume() and again.epoch == 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("amp", [None, "bfloat16", "float16"])
def test_training_on_cuda(data, small_encoder, tmp_path, amp):
    from frozen_agents import config

    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer
    from cortexmt.policies.imitation.distributed import Runtime, resolve_device

    runtime = Runtime(resolve_device("cuda"), amp)
    run = config(epochs=2, warmup_epochs=1, preset="c-middle-c-top")
    trainer = AdaptersTrainer(run, data, tmp_path, small_encoder, runtime=runtime)
    for _ in range(2):
        assert torch.isfinite(torch.tensor(trainer.train_epoch(progress=False)))
    trainer.save()
    resumed = AdaptersTrainer(run, data, tmp_path, small_encoder, runtime=runtime)
    assert resumed.resume() and resumed.epoch == 2
    assert (resumed.scaler is None) == (amp != "float16")
