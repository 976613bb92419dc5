"""``cortexmt-train-expert``: state-based SAC for a DMC task's expert (resumable)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cortexmt.catalogue import get_task, select_tasks
from cortexmt.envs.experts import dmc
from cortexmt.envs.experts.dmc import (
    DEFAULT_STEPS,
    DEFAULT_STOP_SCORE,
    WEIGHTS,
    SACConfig,
    train,
)
from cortexmt.envs.experts.mlp import SquashedMLP
from cortexmt.provenance import cortexmt_home
from cortexmt.runfolder import recorded_command


def main(argv: list[str] | None = None) -> int:
    dmc_tasks = [spec.name for spec in select_tasks("dmc")]
    parser = argparse.ArgumentParser(
        prog="cortexmt-train-expert", description=dmc.__doc__.splitlines()[0]
    )
    parser.add_argument("--task", required=True, choices=dmc_tasks)
    parser.add_argument("--steps", type=int, help="total environment steps (default: per task)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint-every", type=int, default=25_000)
    parser.add_argument(
        "--stop-score", type=float, help="stop at this validation score (default: per task)"
    )
    parser.add_argument(
        "--weights-dir",
        type=Path,
        default=WEIGHTS,
        help="where the actor is exported (default: the shipped weights)",
    )
    args = parser.parse_args(argv)
    spec = get_task(args.task)
    config = SACConfig(
        total_steps=args.steps or DEFAULT_STEPS[spec.name],
        seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        stop_score=args.stop_score
        if args.stop_score is not None
        else DEFAULT_STOP_SCORE[spec.name],
    )
    if config.total_steps <= 0 or config.checkpoint_every <= 0:
        parser.error("--steps and --checkpoint-every must be positive")
    command = recorded_command("cortexmt-train-expert", argv)
    path = train(spec, config, cortexmt_home(), command, args.weights_dir)
    print(json.dumps(SquashedMLP.load(path).card, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
