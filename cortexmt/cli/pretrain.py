"""``cortexmt-pretrain``: MAE pretraining of the cpu-scale encoder (resumable, exportable)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from cortexmt.catalogue import known_task_names
from cortexmt.policies.encoders import WEIGHTS_DIR, get_encoder_spec, shipped_encoders
from cortexmt.policies.encoders import pretrain as pretraining
from cortexmt.policies.encoders.mae import MAEConfig
from cortexmt.policies.encoders.pretrain import (
    ENCODER,
    MAETrainer,
    PretrainConfig,
    PretrainingError,
    export,
    frame_pool,
    plot_loss,
    train,
)
from cortexmt.provenance import cortexmt_home
from cortexmt.runfolder import recorded_command


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="cortexmt-pretrain",
        description=pretraining.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    defaults = PretrainConfig()
    parser.add_argument(
        "--steps", type=int, default=None, help="default: the steps --encoder is registered with"
    )
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--checkpoint-every", type=int, default=100)
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument(
        "--export",
        type=Path,
        nargs="?",
        const=WEIGHTS_DIR,
        default=None,
        help=f"write the weights and model card there (default {WEIGHTS_DIR})",
    )
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument(
        "--encoder",
        default=ENCODER,
        choices=shipped_encoders(),
        help="the name it exports under, and its architecture",
    )
    args = parser.parse_args(argv)
    spec = get_encoder_spec(args.encoder)
    registered = spec.pretraining_steps or defaults.steps
    if args.steps is None:
        args.steps = registered
    for name in ("steps", "batch_size", "checkpoint_every"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.export is not None and args.steps != registered:
        parser.error(
            f"--encoder {spec.name} is registered as {registered} steps of pretraining, got "
            f"--steps {args.steps}: its exported weights would say what they are not "
            "(run without --export, or register an encoder of that length)"
        )
    if args.threads:
        torch.set_num_threads(args.threads)
    config = PretrainConfig(
        steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed
    )
    workdir = args.workdir or cortexmt_home() / "pretrain" / spec.name
    workdir.mkdir(parents=True, exist_ok=True)
    from cortexmt.datasets import DatasetError

    try:
        pool = frame_pool(spec.config.image_size, workdir / "frames")
    except DatasetError as error:
        print(f"cortexmt-pretrain: {error}", file=sys.stderr)
        return 1
    print(f"frame pool: {len(pool)} frames of {len(known_task_names())} known tasks")
    trainer = MAETrainer(MAEConfig(encoder=spec.config), config, workdir, spec.preprocessing)
    try:
        resumed = trainer.resume()
    except PretrainingError as error:
        print(f"cortexmt-pretrain: {error}", file=sys.stderr)
        return 1
    if resumed:
        print(f"resumed at step {trainer.step} from {trainer.checkpoint_path}")
    train(trainer, pool, args.checkpoint_every)
    plot_loss(workdir / "log.csv", workdir / "loss.png", spec.name)
    if args.export is not None:
        command = recorded_command("cortexmt-pretrain", argv)
        path = export(trainer, len(pool), args.export, command, spec)
        plot_loss(workdir / "log.csv", args.export / spec.companion("-loss.png"), spec.name)
        print(f"exported {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
