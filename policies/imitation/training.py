"""What both agents' training runs share: the optimiser's state on disk, validation through
the harness, and choosing the epoch to ship.

A work folder holds ``epochNNN.safetensors`` per epoch, the optimiser state
(:data:`STATE_FILE`, safetensors, no pickle), the state of an epoch cut short
(:data:`PARTIAL_FILE`, so that a long epoch loses at most a few minutes), ``log.csv``
(:data:`LOG_FIELDS`) and the validation results; :func:`select_best` copies the best
validated epoch to ``best.safetensors``. :func:`run_epochs` is the loop of such a run; under
several processes rank 0 alone writes, logs and validates.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import ObservationConfig
from cortexmt.runfolder import CsvLog, peak_rss_gb, recorded_command

#: The work folder's resume file (optimiser, epoch, configuration); its presence means a run.
STATE_FILE = "state.safetensors"
#: An epoch cut short (:class:`PartialEpoch`): written every ``checkpoint_every`` steps of
#: an epoch and removed once the epoch's own checkpoint is written.
PARTIAL_FILE = "partial.safetensors"
LOG_FIELDS = ("epoch", "loss", "seconds", "peak_rss_gb", "val_tasks_avg")


class TrainingError(RuntimeError):
    """A work folder or a starting checkpoint does not fit the run asked for."""


def run_log(workdir: Path) -> CsvLog:
    return CsvLog(workdir / "log.csv", LOG_FIELDS, "epoch")


def epoch_file(workdir: Path, epoch: int) -> Path:
    return workdir / f"epoch{epoch:03d}.safetensors"


def canonical(value) -> str:
    return json.dumps(value, sort_keys=True)


def optimiser_tensors(optimiser: torch.optim.Optimizer, scaler=None) -> tuple[dict, dict]:
    """The optimiser's state as safetensors content (no pickle): one tensor per parameter and
    statistic, the parameter groups in the metadata, and a float16 run's gradient ``scaler``
    (its scale goes on where it was)."""
    state = optimiser.state_dict()
    tensors = {
        f"{name}.{index}": value.detach().clone().contiguous()
        for index, statistics in state["state"].items()
        for name, value in statistics.items()
    }
    metadata = {"param_groups": canonical(state["param_groups"])}
    if scaler is not None:
        metadata["grad_scaler"] = canonical(scaler.state_dict())
    return tensors, metadata


def restore_optimiser(
    optimiser: torch.optim.Optimizer, tensors: dict, metadata: dict, scaler=None
) -> None:
    """Puts :func:`optimiser_tensors`'s content back into ``optimiser`` (and ``scaler``)."""
    if scaler is not None and "grad_scaler" in metadata:
        scaler.load_state_dict(json.loads(metadata["grad_scaler"]))
    statistics: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        name, index = key.rsplit(".", 1)
        statistics.setdefault(int(index), {})[name] = value
    groups = json.loads(metadata["param_groups"])
    optimiser.load_state_dict({"state": statistics, "param_groups": groups})


def save_optimiser(
    path: Path, optimiser: torch.optim.Optimizer, epoch: int, config: dict, scaler=None
):
    """The run's resume file: the optimiser's state, its epoch and run configuration."""
    from safetensors.torch import save_file

    tensors, metadata = optimiser_tensors(optimiser, scaler)
    metadata |= {"epoch": str(epoch), "config": canonical(config)}
    write_atomically(path, lambda tmp: save_file(tensors, tmp, metadata))


@contextmanager
def _run_state(path: Path):
    """The open state file; a damaged one (a truncated copy, a foreign file) is a
    :class:`TrainingError` naming it, since the run cannot resume from it."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), "pt") as handle:
            yield handle
    except (SafetensorError, OSError, KeyError, ValueError) as error:
        raise TrainingError(
            f"{path}: unreadable run state ({type(error).__name__}: {error}); the run cannot "
            "resume from it: restore the file, or use a new --workdir"
        ) from None


def saved_run(path: Path) -> tuple[int, dict]:
    """(epoch, run configuration) of a :func:`save_optimiser` file, tensors unread, so a
    different run is refused before its state meets this optimiser."""
    with _run_state(path) as handle:
        metadata = handle.metadata() or {}
        return int(metadata["epoch"]), json.loads(metadata["config"])


def load_optimiser(path: Path, optimiser: torch.optim.Optimizer, scaler=None) -> None:
    """Restores :func:`save_optimiser`'s state into ``optimiser`` (and ``scaler``)."""
    with _run_state(path) as handle:
        metadata = handle.metadata() or {}
        tensors = {key: handle.get_tensor(key) for key in list(handle.keys())}
    restore_optimiser(optimiser, tensors, metadata, scaler)


@dataclasses.dataclass(frozen=True)
class PartialEpoch:
    """An epoch cut short: the steps it had taken and the state after them. Randomness of
    step ``s`` of epoch ``k`` depends only on ``(seed, k, s)``, so an epoch resumed from here
    ends where an uninterrupted one would."""

    epoch: int  # the epochs finished before it (its index from 0)
    step: int  # its steps taken
    losses: list  # the loss of each of those steps
    config: dict  # the run's training configuration
    observation: dict  # the frames' scale
    policy: dict  # the trained tensors (a checkpoint's, no frozen encoder)
    optimiser: tuple  # (tensors, metadata) of :func:`optimiser_tensors`


def save_partial_epoch(path: Path, partial: PartialEpoch) -> None:
    from safetensors.torch import save_file

    optimiser, metadata = partial.optimiser
    tensors = {f"policy/{k}": v.detach().clone().contiguous() for k, v in partial.policy.items()}
    tensors |= {f"optimiser/{k}": v for k, v in optimiser.items()}
    metadata = metadata | {
        "epoch": str(partial.epoch),
        "step": str(partial.step),
        "losses": json.dumps(partial.losses),
        "config": canonical(partial.config),
        "observation": canonical(partial.observation),
    }
    write_atomically(path, lambda tmp: save_file(tensors, tmp, metadata))


def read_partial_epoch(path: Path) -> PartialEpoch:
    """A :func:`save_partial_epoch` file; a damaged one is a :class:`TrainingError`."""
    with _run_state(path) as handle:
        metadata = dict(handle.metadata() or {})
        parts: dict[str, dict] = {"policy": {}, "optimiser": {}}
        for key in list(handle.keys()):
            part, name = key.split("/", 1)
            parts[part][name] = handle.get_tensor(key)
        return PartialEpoch(
            epoch=int(metadata.pop("epoch")),
            step=int(metadata.pop("step")),
            losses=json.loads(metadata.pop("losses")),
            config=json.loads(metadata.pop("config")),
            observation=json.loads(metadata.pop("observation")),
            policy=parts["policy"],
            optimiser=(parts["optimiser"], metadata),
        )


def check_resumed_amp(workdir: Path, metadata: dict, amp: str | None) -> None:
    """A run continues in the precision it trained in (its last checkpoint's ``metadata``
    records it); its device and process count may change, its numbers would not."""
    trained = (metadata["extra"].get("runtime") or {}).get("amp")
    if trained != amp:
        raise TrainingError(
            f"{workdir} holds a run trained with --amp {trained or 'off'}, not {amp or 'off'}; "
            "resume it with the same --amp, or use a new --workdir"
        )


def changed_fields(config: dict, saved: dict, defaults: dict, ignore=("epochs",)) -> list[str]:
    """The fields in which a run asked for differs from the one saved (a field the saved run
    predates counts as its default)."""
    return sorted(
        k
        for k, v in config.items()
        if k not in ignore and canonical(v) != canonical(saved.get(k, defaults[k]))
    )


def score_on_validation_seeds(
    agent: str,
    checkpoint: Path,
    tasks: Sequence[str],
    episodes: int,
    out: Path,
    observation: ObservationConfig,
    threads: int | None = None,
) -> dict:
    """Scores ``checkpoint`` on validation seeds through the harness (journalled, resumable),
    at the ``observation`` scale it was trained at; the results file records the
    ``cortexmt-eval`` command that reproduces it. ``threads`` (a run's ``--threads``, keeping
    to its share of the machine): one worker at that many threads, which plays the episodes
    any worker count plays at them."""
    from cortexmt.evaluation import EvalConfig, evaluate

    # Training waits for validation, so its workers may take every core it was given.
    workers = 1 if threads is not None else min(2, os.cpu_count() or 1)
    arguments = ["--agent", agent, "--checkpoint", str(checkpoint), "--tasks", *tasks]
    arguments += ["--split", "val", "--episodes", str(episodes), "--batch-size", str(episodes)]
    arguments += [*observation.command_line(), "--workers", str(workers)]
    arguments += ["--threads", str(threads)] if threads is not None else []
    arguments += ["--out", str(out)]
    eval_config = EvalConfig(
        agent=agent,
        tasks=tuple(tasks),
        split="val",
        episodes=episodes,
        checkpoint=str(checkpoint),
        batch_size=episodes,
        workers=workers,
        threads=threads,
        observation=observation,
        command=recorded_command("cortexmt-eval", arguments),
    )
    # The run's own file: an epoch validated again after an interruption (its file written,
    # its log row not) is scored again on the same weights, not refused.
    return evaluate(eval_config, str(out), progress=False, overwrite=True)


def tasks_mean(results: dict) -> float:
    return float(np.mean([task["mean"] for task in results["tasks"].values()]))


def select_best(workdir: Path) -> Path:
    """The validated epoch with the highest mean score (the latest on ties) -> best file.
    Epochs whose checkpoint was pruned (a committed run keeps only its latest) are skipped."""
    rows = [
        r
        for r in run_log(workdir).rows()
        if r.get("val_tasks_avg") and epoch_file(workdir, int(r["epoch"])).exists()
    ]
    if not rows:
        raise TrainingError(f"{workdir}: no validated epoch whose checkpoint is still there")
    best = max(rows, key=lambda r: (float(r["val_tasks_avg"]), int(r["epoch"])))
    source = epoch_file(workdir, int(best["epoch"]))
    target = workdir / "best.safetensors"
    write_atomically(target, lambda tmp: Path(tmp).write_bytes(source.read_bytes()))
    return target


def run_epochs(trainer, validate, progress: bool = True) -> Path:
    """The epochs of a resumable run, to ``trainer.config.epochs``: resumes (or starts),
    trains, writes each epoch's checkpoint and log row, has ``validate(trainer, row)`` score
    an epoch when due (it returns the row, with the score when it added one; a resumed
    epoch whose validation was cut short is scored first), then keeps the best epoch.
    Under several processes rank 0 alone writes, logs and validates while the others wait.
    Returns ``best.safetensors``."""
    runtime, workdir = trainer.runtime, trainer.workdir
    main, log = runtime.is_main, run_log(workdir)
    if trainer.resume_or_start() and main:
        print(f"resumed after epoch {trainer.epoch} from {workdir}")
        logged = logged_cells(log.row(trainer.epoch) or {"epoch": trainer.epoch})
        scored = validate(trainer, logged)
        if scored is not logged:
            print(json.dumps(scored), flush=True)
    runtime.wait_for_main()
    while trainer.epoch < trainer.config.epochs:
        start = time.perf_counter()
        loss = trainer.train_epoch(progress and main)
        if main:
            trainer.save()
            row = {
                "epoch": trainer.epoch,
                "loss": round(loss, 6),
                "seconds": round(time.perf_counter() - start, 1),
                "peak_rss_gb": peak_rss_gb(),
            }
            log.add(row)  # the epoch's record survives an interrupted validation
            print(json.dumps(validate(trainer, row)), flush=True)
        runtime.wait_for_main()
    if main:
        select_best(workdir)
        plot_validation(workdir, workdir / "validation.png")
    runtime.wait_for_main()
    return workdir / "best.safetensors"


def logged_cells(row: dict) -> dict:
    """A logged row without its empty cells, its epoch as a number."""
    return {**{k: v for k, v in row.items() if v != ""}, "epoch": int(row["epoch"])}


def plot_validation(workdir: Path, image: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = run_log(workdir).rows()
    figure, left = plt.subplots(figsize=(6, 3.5), dpi=110)
    left.plot([int(r["epoch"]) for r in rows], [float(r["loss"]) for r in rows], color="C0")
    left.set(xlabel="epoch", ylabel="training loss (masked MSE)")
    right = left.twinx()
    validated = [r for r in rows if r.get("val_tasks_avg")]
    right.plot(
        [int(r["epoch"]) for r in validated],
        [float(r["val_tasks_avg"]) for r in validated],
        "o-",
        color="C1",
    )
    right.set(ylabel="validation mean score")
    figure.tight_layout()
    write_atomically(image, lambda tmp: figure.savefig(tmp))
    plt.close(figure)


def export_checkpoint(best: Path, export: Path, workdir: Path, selection: str):
    """Copies ``best`` to ``export`` with its model card (``<export>.json``): how it was made,
    from the run's own records (command, configuration, commit, per-epoch loss, time, memory
    and validation scores) and how its epoch was kept (``selection``: the ``selection`` of
    the run's training configuration). Returns the card's path."""
    import hashlib

    from cortexmt.policies.imitation.policy_files import read_metadata, trained_observation
    from cortexmt.runfolder import model_card, write_model_card

    write_atomically(export, lambda tmp: Path(tmp).write_bytes(best.read_bytes()))
    metadata = read_metadata(export)
    rows = run_log(workdir).rows()
    card = model_card(
        "agent",
        export.name,
        (workdir / "command.txt").read_text().strip(),
        sha256=hashlib.sha256(export.read_bytes()).hexdigest(),
        model=metadata["kind"],
        config=metadata["config"],
        encoder=metadata["encoder"],
        observation=dataclasses.asdict(trained_observation(metadata)),
        selected_epoch=metadata["extra"].get("epoch"),
        selection=selection,
        train=metadata["extra"].get("train"),
        runtime=metadata["extra"].get("runtime"),
        trained_at_commit=metadata["extra"].get("commit"),
        training_seconds=round(sum(float(r["seconds"]) for r in rows), 1),
        epochs=rows,
    )
    return write_model_card(export.with_suffix(".json"), card)
