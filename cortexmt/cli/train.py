"""``cortexmt-train``: behaviour cloning of a built-in agent from the demonstration datasets.

``--agent adapters`` trains the multi-task adapter policy (one of the paper's Table 1
presets); ``--agent single-task-cls`` trains row (a), one MLP per task on cached CLS
features. Options that only one of them has are refused for the other. A rerun of the same
command resumes its work folder; a larger ``--epochs`` extends a finished adapters run.
The frozen encoder's outputs on the datasets' frames are kept in ``$CORTEXMT_HOME/features``
for the next run on the same frames and encoder. ``--image-size``/``--render-size`` choose
the datasets' observation scale (default 96 px, no crop): the checkpoints record it and
validation plays at it. ``--device cpu|cuda|cuda:N`` and ``--amp`` choose where and in which
precision it computes (recorded in the checkpoints and the model card).

``torchrun --nproc-per-node N --no-python cortexmt-train --agent adapters ...`` trains
data-parallel: the same global ``--batch-size`` split between the N processes, the same
computation as one process up to floating-point reduction order; rank 0 writes, logs and
validates. A rank that fails names itself, and the others stop (``--dist-timeout``).
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path

from cortexmt.cli import (
    add_observation_arguments,
    add_tasks_argument,
    observation_from,
    resolve_tasks,
)
from cortexmt.policies import TRAIN_CONFIGS
from cortexmt.provenance import cortexmt_home
from cortexmt.runfolder import recorded_command

AGENTS = tuple(TRAIN_CONFIGS)
#: Folder of ``$CORTEXMT_HOME`` keeping the frozen encoder's outputs on the datasets' frames
#: between runs (a few GB per encoder and cached depth; safe to delete).
FEATURE_STORE = "features"
#: Options of the adapters run alone (flag -> configuration field).
ADAPTERS_ONLY = {
    "--preset": "preset",
    "--chunk": "chunk",
    "--val-every": "val_every",
    "--warmup-epochs": "warmup_epochs",
    "--steps-per-epoch": "steps_per_epoch",
    "--init-from": "init_from",
    "--task-weighting": "task_weighting",
    "--middle-lr": "middle_lr",
    "--prefix-dtype": "prefix_dtype",
    "--freeze-norm": "freeze_norm",
    "--checkpoint-every": "checkpoint_every",  # how the run is kept, not what it trains
}
SHARED = {
    "--epochs": "epochs",
    "--batch-size": "batch_size",
    "--lr": "lr",
    "--seed": "seed",
    "--val-episodes": "val_episodes",
    "--encoder": "encoder",
    "--demos": "demos",
}


NUMBER_HELP = {
    "--demos": "demonstrations per task, the first N of each dataset (default: each task's "
    "protocol count, `cortexmt-tasks` column demos: 100 for Adroit and DMC, 25 for MetaWorld); "
    "a dataset with fewer is refused",
}


def build_parser() -> argparse.ArgumentParser:
    from cortexmt.policies.adapters.configuration_adapters import PRESETS
    from cortexmt.policies.encoders import shipped_encoders
    from cortexmt.policies.imitation.checks import PREFIX_DTYPE_NAMES, TASK_WEIGHTINGS

    parser = argparse.ArgumentParser(
        prog="cortexmt-train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--agent", default="adapters", choices=AGENTS)
    add_tasks_argument(parser)
    add_observation_arguments(parser)  # the datasets read, and the validation's scale
    # No defaults here: an unset option takes the agent's configuration default, and a set
    # one that the agent does not have is refused.
    numbers = {"--epochs", "--batch-size", "--seed", "--val-episodes", "--chunk", "--demos"}
    numbers |= {"--val-every", "--warmup-epochs", "--steps-per-epoch"}
    for flag in numbers:
        parser.add_argument(flag, type=int, default=None, help=NUMBER_HELP.get(flag))
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument(
        "--middle-lr", type=float, default=None, help="the middle adapters' rate (default --lr)"
    )
    parser.add_argument(
        "--prefix-dtype",
        default=None,
        choices=PREFIX_DTYPE_NAMES,
        help="storage of the cached frozen-prefix tokens (presets ...-lastK)",
    )
    parser.add_argument(
        "--freeze-norm",
        action="store_true",
        default=None,
        help="in epochs that encode frames (chunked batches), BatchNorm normalises with the "
        "running statistics of the run so far and keeps them",
    )
    parser.add_argument(
        "--encoder", default=None, choices=shipped_encoders(), help="a shipped frozen encoder"
    )
    parser.add_argument("--preset", default=None, choices=list(PRESETS), help="adapters only")
    parser.add_argument("--task-weighting", default=None, choices=TASK_WEIGHTINGS)
    parser.add_argument(
        "--init-from",
        default=None,
        help="start from a checkpoint of the same preset or of that preset without middle adapters",
    )
    parser.add_argument(
        "--device",
        default="cpu",
        help="cpu (default), cuda or cuda:N; under torchrun, cuda is each process's local GPU",
    )
    parser.add_argument(
        "--amp",
        nargs="?",
        const="bfloat16",
        default=None,
        choices=("bfloat16", "float16"),
        help="mixed precision (autocast): bfloat16 when given alone; float16 (CUDA only) "
        "with a gradient scaler",
    )
    parser.add_argument(
        "--dist-timeout",
        type=float,
        default=None,
        help="under torchrun: seconds a step's collective waits for the other processes "
        "before the run stops (default 600)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="math threads of the run's steps, cached encoder outputs and validation (one "
        "worker at this many): a run sharing the machine with another, e.g. 1 each of two "
        "runs on 2 cores (default: torch's own count, validation on two workers)",
    )
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="STEPS",
        help="adapters: save the epoch under way every STEPS steps, so that an interrupted "
        "run resumes from there (default 200; 0: at the ends of epochs only)",
    )
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--export", type=Path, default=None, help="copy the best checkpoint here")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from cortexmt.policies.imitation.distributed import stop
    from cortexmt.policies.imitation.training import PARTIAL_FILE, STATE_FILE

    parser = build_parser()
    args = parser.parse_args(argv)
    adapters = args.agent == "adapters"
    if not adapters:
        given = [flag for flag, name in ADAPTERS_ONLY.items() if getattr(args, name) is not None]
        if given:
            parser.error(f"{', '.join(given)}: options of --agent adapters, not {args.agent}")
    specs = resolve_tasks(parser, args.tasks)
    observation = observation_from(parser, args)
    if any(spec.setting != "known" for spec in specs):
        parser.error("the agents train on known tasks only")
    options = ADAPTERS_ONLY | SHARED if adapters else SHARED
    values = {name: getattr(args, name) for name in options.values()}
    values = {k: v for k, v in values.items() if v is not None}
    name = (values.get("preset") or "c-middle-c-top") if adapters else args.agent
    workdir = args.workdir or cortexmt_home() / "train" / f"{name}-s{values.get('seed', 0)}"
    resuming = (workdir / STATE_FILE).exists() or (workdir / PARTIAL_FILE).exists()
    if args.checkpoint_every is not None and args.checkpoint_every < 0:
        parser.error(
            f"--checkpoint-every must be a number of steps >= 0, got {args.checkpoint_every}"
        )
    if args.init_from and not resuming and not Path(args.init_from).is_file():
        parser.error(f"--init-from: no checkpoint at {args.init_from}")
    try:
        config = _config(args.agent, tuple(s.name for s in specs), values)
    except ValueError as error:
        parser.error(str(error))
    runtime = _runtime(parser, args)
    try:
        return _run(args, argv, config, observation, workdir, runtime)
    except Exception as error:
        if runtime.world_size == 1:
            raise
        return _rank_failed(runtime, error)
    finally:
        stop(runtime)


def _runtime(parser: argparse.ArgumentParser, args: argparse.Namespace):
    """The device, precision and, under torchrun, the process group this process joins;
    a device or precision this machine lacks is a usage error."""
    from cortexmt.policies.imitation import distributed

    _, local_rank, processes = distributed.launched_processes()
    if processes > 1 and args.agent != "adapters":
        parser.error(f"--agent {args.agent} trains in one process: run it without torchrun")
    if args.dist_timeout is not None and not args.dist_timeout > 0:
        parser.error(f"--dist-timeout must be a number of seconds > 0, got {args.dist_timeout}")
    if args.threads is not None and args.threads < 1:
        parser.error(f"--threads must be a whole number >= 1, got {args.threads}")
    try:
        device = distributed.resolve_device(args.device, local_rank, processes)
        distributed.check_amp(args.amp, device)
    except ValueError as error:
        parser.error(str(error))
    timeout = args.dist_timeout or distributed.STEP_TIMEOUT
    return distributed.start(device, args.amp, timeout, args.threads)


def _run(args, argv, config, observation, workdir: Path, runtime) -> int:
    from cortexmt.datasets import DatasetError, DemoWindows
    from cortexmt.policies.encoders import CheckpointError
    from cortexmt.policies.imitation.training import TrainingError

    try:
        data = DemoWindows(config.tasks, observation, demos=config.demos)
        workdir.mkdir(parents=True, exist_ok=True)
        if runtime.is_main:
            command = recorded_command("cortexmt-train", argv)
            (workdir / "command.txt").write_text(command + "\n")
        best = _train(args.agent, config, data, workdir, runtime, args.checkpoint_every)
        if args.export and runtime.is_main:
            from cortexmt.policies.imitation.training import export_checkpoint

            card = export_checkpoint(best, args.export, workdir, type(config).selection)
            print(f"exported {best} -> {args.export} (model card {card})")
    except (DatasetError, TrainingError, CheckpointError) as error:
        print(f"cortexmt-train: {runtime.label}{error}", file=sys.stderr)
        return 1
    return 0


#: What the messages of a collective broken by another process contain (gloo, NCCL).
_COLLECTIVE_SIGNS = ("gloo", "NCCL", "Connection closed by peer", "Timed out")


def _rank_failed(runtime, error: Exception) -> int:
    """One process of a data-parallel run failed: which rank and what (with the traceback
    unless a collective broke because another rank stopped first); the exit status makes
    torchrun stop the others."""
    import torch

    text = f"{type(error).__name__}: {error}"
    broken = isinstance(error, torch.distributed.DistError) or any(
        sign in text for sign in _COLLECTIVE_SIGNS
    )
    if broken:
        text += " (a collective with the other processes failed: see the first rank to fail)"
    else:
        traceback.print_exc()
    print(f"cortexmt-train: {runtime.label}failed: {text}", file=sys.stderr)
    return 1


def _config(agent: str, tasks: tuple[str, ...], values: dict):
    from cortexmt.policies import train_config_class

    cls = train_config_class(agent)
    known = {f.name for f in fields(cls)}
    return cls(tasks=tasks, **{k: v for k, v in values.items() if k in known})


def _train(agent: str, config, data, workdir: Path, runtime, checkpoint_every=None) -> Path:
    store = cortexmt_home() / FEATURE_STORE
    if agent == "adapters":
        from cortexmt.policies.adapters.training_adapters import (
            DEFAULT_CHECKPOINT_EVERY,
            train_adapters,
        )

        every = DEFAULT_CHECKPOINT_EVERY if checkpoint_every is None else checkpoint_every
        return train_adapters(
            config, data, workdir, feature_store=store, runtime=runtime, checkpoint_every=every
        )
    from cortexmt.policies.single_task.training_single_task import run_single_task

    return run_single_task(config, data, workdir, feature_store=store, runtime=runtime)


if __name__ == "__main__":
    raise SystemExit(main())
