"""``cortexmt-train``: behaviour cloning of a built-in agent from the demonstration datasets.

``--agent adapters`` trains the multi-task adapter policy (one of the paper's Table 1
presets); ``--agent single-task-cls`` trains row (a), one MLP per task on cached CLS
features. Options that only one of them has are refused for the other. A rerun of the same
command resumes its work folder; a larger ``--epochs`` extends a finished adapters run.
The frozen encoder's outputs on the datasets' frames are kept in ``$CORTEXMT_HOME/features``
for the next run on the same frames and encoder. ``--image-size``/``--render-size`` choose
the datasets' observation scale (default 96 px, no crop): the checkpoints record it and
validation plays at it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path

from cortexmt.cli import (
    add_observation_arguments,
    add_tasks_argument,
    observation_from,
    resolve_tasks,
)
from cortexmt.provenance import cortexmt_home
from cortexmt.runfolder import recorded_command

AGENTS = ("adapters", "single-task-cls")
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
}
SHARED = {
    "--epochs": "epochs",
    "--batch-size": "batch_size",
    "--lr": "lr",
    "--seed": "seed",
    "--val-episodes": "val_episodes",
    "--encoder": "encoder",
}


def build_parser() -> argparse.ArgumentParser:
    from cortexmt.policies.adapters.configuration_adapters import PRESETS
    from cortexmt.policies.encoders import shipped_encoders
    from cortexmt.policies.imitation.batches import TASK_WEIGHTINGS
    from cortexmt.policies.imitation.features import PREFIX_DTYPES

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
    numbers = {"--epochs", "--batch-size", "--seed", "--val-episodes", "--chunk"}
    numbers |= {"--val-every", "--warmup-epochs", "--steps-per-epoch"}
    for flag in numbers:
        parser.add_argument(flag, type=int, default=None)
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument(
        "--middle-lr", type=float, default=None, help="the middle adapters' rate (default --lr)"
    )
    parser.add_argument(
        "--prefix-dtype",
        default=None,
        choices=tuple(PREFIX_DTYPES),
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
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--export", type=Path, default=None, help="copy the best checkpoint here")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from cortexmt.datasets import DatasetError, DemoWindows
    from cortexmt.policies.encoders import CheckpointError
    from cortexmt.policies.imitation.training import STATE_FILE, TrainingError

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
    resuming = (workdir / STATE_FILE).exists()
    if args.init_from and not resuming and not Path(args.init_from).is_file():
        parser.error(f"--init-from: no checkpoint at {args.init_from}")
    try:
        config = _config(args.agent, tuple(s.name for s in specs), values)
    except ValueError as error:
        parser.error(str(error))
    try:
        data = DemoWindows(config.tasks, observation)
        workdir.mkdir(parents=True, exist_ok=True)
        command = recorded_command("cortexmt-train", argv)
        (workdir / "command.txt").write_text(command + "\n")
        best = _train(args.agent, config, data, workdir)
        if args.export:
            from cortexmt.policies.imitation.training import export_checkpoint

            card = export_checkpoint(best, args.export, workdir, _selection(args.agent))
            print(f"exported {best} -> {args.export} (model card {card})")
    except (DatasetError, TrainingError, CheckpointError) as error:
        print(f"cortexmt-train: {error}", file=sys.stderr)
        return 1
    return 0


def _config(agent: str, tasks: tuple[str, ...], values: dict):
    if agent == "adapters":
        from cortexmt.policies.adapters.configuration_adapters import AdaptersTrainConfig as cls
    else:
        from cortexmt.policies.single_task.configuration_single_task import (
            SingleTaskTrainConfig as cls,
        )
    known = {f.name for f in fields(cls)}
    return cls(tasks=tasks, **{k: v for k, v in values.items() if k in known})


def _train(agent: str, config, data, workdir: Path) -> Path:
    store = cortexmt_home() / FEATURE_STORE
    if agent == "adapters":
        from cortexmt.policies.adapters.training_adapters import train_adapters

        return train_adapters(config, data, workdir, feature_store=store)
    from cortexmt.policies.single_task.training_single_task import run_single_task

    return run_single_task(config, data, workdir, feature_store=store)


def _selection(agent: str) -> str:
    if agent == "adapters":
        from cortexmt.policies.imitation.training import SELECTION
    else:
        from cortexmt.policies.single_task.training_single_task import SELECTION
    return SELECTION


if __name__ == "__main__":
    raise SystemExit(main())
