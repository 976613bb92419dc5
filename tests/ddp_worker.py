"""``cortexmt-train`` on tiny demonstrations and a tiny encoder, in a process of its own:
what ``tests/test_ddp.py`` launches under ``torchrun`` (and calls in-process for the
one-process reference, through :func:`prepare`).

Nothing here reads a dataset or a shipped weight: the datasets are ``frozen_agents``'s
random episodes, the encoder its 2-block ViT, validation a stand-in that records which rank
ran it. ``CORTEXMT_TEST_LOSSES`` names a JSON file the main rank appends each epoch's
per-step losses to; ``CORTEXMT_TEST_FAIL=rank:step:raise|hang`` makes that rank fail (or
hang) at that step of the run.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from frozen_agents import SMALL, TASKS, encoders_task, fake_episode  # noqa: E402


def episodes() -> dict:
    """Two random episodes of 12 and 13 steps per task (as the ``data`` fixture)."""
    return {
        task: [fake_episode(10 * i + j, 12 + j) for j in range(2)] for i, task in enumerate(TASKS)
    }


def prepare(setattr_, losses: Path | None, fail: str | None = None) -> None:
    """Puts the tiny world in place with ``setattr_`` (pytest's ``monkeypatch.setattr``
    in-process, plain ``setattr`` in a worker)."""
    import cortexmt.datasets as datasets
    from cortexmt.policies import encoders
    from cortexmt.policies.adapters import configuration_adapters
    from cortexmt.policies.adapters import training_adapters as training
    from cortexmt.policies.encoders import EncoderSpec, Preprocessing

    demos = episodes()
    spec = EncoderSpec("small-test", SMALL, Preprocessing(None, 32), "safetensors", None, "test")
    setattr_(encoders, "ENCODERS", {**encoders.ENCODERS, spec.name: spec})
    presets = {**configuration_adapters.PRESETS, "c-middle-c-top-last1": {"adapted_blocks": 1}}
    setattr_(configuration_adapters, "PRESETS", presets)
    # Copies: DemoWindows releases the frames of the episodes it is given.
    setattr_(
        datasets, "load_episodes", lambda task, *args: [dict(e) for e in demos[encoders_task(task)]]
    )
    small = encoders.make_encoder
    setattr_(training, "make_encoder", lambda name: small("small-test", pretrained=False))

    def validate(agent, checkpoint, tasks, episodes, out, observation, threads=None):
        rank = os.environ.get("RANK", "0")
        (out.parent / f"validated-by-rank{rank}-{out.stem}").touch()
        return {"tasks": {"t": {"mean": float(out.stem[-3:])}}}

    setattr_(training, "score_on_validation_seeds", validate)
    train_epoch = training.AdaptersTrainer.train_epoch

    def recorded(trainer, progress=True):
        loss = train_epoch(trainer, progress)
        if losses is not None and trainer.runtime.is_main:
            previous = json.loads(losses.read_text()) if losses.exists() else []
            losses.write_text(json.dumps(previous + trainer.step_losses))
        return loss

    setattr_(training.AdaptersTrainer, "train_epoch", recorded)
    if fail:
        _inject(setattr_, training, fail)


def _inject(setattr_, training, fail: str) -> None:
    """Rank ``rank`` raises (or sleeps for minutes) at its ``step``-th step."""
    rank, step, how = fail.split(":")
    if os.environ.get("RANK") != rank:
        return
    step_once, calls = training.imitation_step, []

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == int(step):
            if how == "hang":
                time.sleep(300)
            raise RuntimeError(f"injected failure at step {step}")
        return step_once(*args, **kwargs)

    setattr_(training, "imitation_step", failing)


if __name__ == "__main__":
    env = os.environ
    losses = Path(env["CORTEXMT_TEST_LOSSES"]) if "CORTEXMT_TEST_LOSSES" in env else None
    prepare(setattr, losses, env.get("CORTEXMT_TEST_FAIL"))
    from cortexmt.cli.train import main

    raise SystemExit(main(sys.argv[1:]))
