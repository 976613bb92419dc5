"""``cortexmt-train``: behaviour cloning of the multi-task adapter policy from the datasets.

Batches are made of short runs of consecutive samples (``--chunk``): neighbours share two of
their three frames, so each distinct frame of a batch is encoded once and the windows are
assembled from those representations (one frame pass per distinct frame instead of three
per sample). Randomness of step ``s`` in epoch ``k`` depends only on ``(seed, k, s)``;
a checkpoint (weights, optimiser, epoch) is written after every epoch, so a resumed run
ends where an uninterrupted one would. Every ``--val-every`` epochs the epoch's checkpoint
is scored on validation seeds by the harness and the best is kept as ``best.safetensors``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import CATALOGUE
from cortexmt.policies.adapters.checkpoint import load_policy, save_policy
from cortexmt.policies.adapters.configuration_adapters import PRESETS, preset
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy, imitation_step
from cortexmt.policies.encoders import EncoderOutput, make_encoder, shipped_encoders
from cortexmt.provenance import cortexmt_home, git_commit

#: The work folder's resume file (optimiser, epoch, configuration); its presence means a run.
STATE_FILE = "state.safetensors"
TASK_WEIGHTINGS = ("length", "sqrt", "uniform")


@dataclass(frozen=True)
class TrainConfig:
    preset: str = "c-middle-c-top"
    tasks: tuple[str, ...] = field(
        default_factory=lambda: tuple(s.name for s in CATALOGUE.select("known"))
    )
    epochs: int = 6
    batch_size: int = 64
    #: Consecutive samples per run inside a batch (they share frames).
    chunk: int = 16
    lr: float = 3e-4
    seed: int = 0
    val_every: int = 2
    val_episodes: int = 5
    #: Optimiser steps per epoch; ``None``: one pass over the samples.
    steps_per_epoch: int | None = None
    #: First epochs in which the middle adapters stay the identity (zero-initialised and
    #: not updated): the encoder's outputs are then fixed, so they are computed once and
    #: those epochs train aggregation, top adapter, policy and embedding on the cache at a
    #: fraction of a full step's cost. Presets without middle adapters always use the cache.
    warmup_epochs: int = 0
    #: A checkpoint of the same configuration to start from (a fresh optimiser), e.g. to
    #: train the middle adapters of a warmed-up run at another rate without its warm-up.
    init_from: str | None = None
    #: The frozen encoder, when not the preset's own (e.g. ``mae-tiny-cortexmt-10k``).
    encoder: str | None = None
    #: How often each task is drawn: ``length`` (in proportion to its samples), ``sqrt``
    #: (to the square root of that count) or ``uniform`` (every task equally often).
    task_weighting: str = "length"

    def __post_init__(self) -> None:
        if self.task_weighting not in TASK_WEIGHTINGS:
            raise ValueError(
                f"task_weighting must be one of {TASK_WEIGHTINGS}, got {self.task_weighting!r}"
            )
        if self.batch_size % self.chunk:
            raise ValueError(
                f"batch_size must be a multiple of chunk, got {self.batch_size} and {self.chunk}"
            )
        for name in ("epochs", "batch_size", "chunk", "val_every", "val_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.warmup_epochs < 0:
            raise ValueError(f"warmup_epochs must be >= 0, got {self.warmup_epochs}")


class ChunkSampler:
    """Batches of ``chunk`` consecutive samples of one episode, from random starts; with
    ``task_ids`` and a ``weighting`` other than ``length``, a start's task is drawn with
    that weight and the start uniformly within its task."""

    def __init__(
        self,
        windows: np.ndarray,
        chunk: int,
        task_ids: np.ndarray | None = None,
        weighting: str = "length",
    ) -> None:
        first_step = windows[:, 0] == windows[:, -1]  # t = 0 repeats its first frame
        episode = np.cumsum(first_step)
        last = np.arange(len(windows)) + chunk - 1
        valid = last < len(windows)
        valid[valid] = episode[valid] == episode[last[valid]]
        self.starts = np.flatnonzero(valid)
        self.chunk = chunk
        if len(self.starts) == 0:
            raise ValueError(f"no episode is {chunk} steps long")
        self.probabilities = None  # ``length``: every start equally likely
        if weighting != "length":
            self.probabilities = start_probabilities(task_ids[self.starts], weighting)

    def batch(self, batch_size: int, generator: np.random.Generator) -> np.ndarray:
        starts = generator.choice(self.starts, size=batch_size // self.chunk, p=self.probabilities)
        return (starts[:, None] + np.arange(self.chunk)[None, :]).reshape(-1)


def start_probabilities(task_of_start: np.ndarray, weighting: str) -> np.ndarray:
    """Each start's probability when tasks are weighted ``sqrt`` or ``uniform``."""
    counts = np.bincount(task_of_start).astype(float)
    task_weight = np.sqrt(counts) if weighting == "sqrt" else (counts > 0).astype(float)
    probabilities = task_weight[task_of_start] / counts[task_of_start]
    return probabilities / probabilities.sum()


def embedding_rows(tasks: Sequence[str]) -> np.ndarray:
    """Task-embedding row of each position in ``tasks`` (DemoWindows numbers tasks by position;
    the rows are the tasks' indices among the 12 known tasks, whatever subset is trained)."""
    return np.array([CATALOGUE.index(task) for task in tasks])


def forward_distinct_frames(
    policy: AdaptersPolicy,
    data,
    index: np.ndarray,
    embedding: torch.Tensor,
    cache: EncoderOutput | None = None,
) -> torch.Tensor:
    """Actions for samples ``index`` given each sample's embedding ``(B, d_e)``, encoding each
    distinct frame of the batch once (a frame takes the embedding of a sample it belongs to;
    all of a frame's samples share its episode, hence its task). With ``cache`` (the encoder's
    output for every frame of ``data``, see :func:`encode_frames_once`) nothing is encoded."""
    windows = data.windows[index]
    distinct, inverse = np.unique(windows, return_inverse=True)
    inverse = torch.from_numpy(inverse.reshape(windows.shape))
    owner = torch.empty(len(distinct), dtype=torch.long)
    owner[inverse.reshape(-1)] = torch.arange(len(index)).repeat_interleave(windows.shape[1])
    frame_e = embedding[owner]
    if cache is None:
        images = policy.encoder.preprocessing(torch.from_numpy(data.frames[distinct]))
        out = policy.encode(images, frame_e)
    else:
        rows = torch.from_numpy(distinct)
        out = EncoderOutput(cls=cache.cls[rows], patches=cache.patches[rows])
    reps = policy.head(out, frame_e)
    proprio = torch.from_numpy(data.proprio[index]).float()
    return policy.act_from_representations(reps, inverse, proprio, embedding)


def encode_frames_once(encoder, frames: np.ndarray, batch: int = 256, progress: bool = True):
    """The frozen encoder's output for every frame (fp32, ~28 KB per frame at the cpu scale),
    valid while no middle adapter changes the tokens."""
    width, patches = encoder.width, encoder.config.num_patches
    cache = EncoderOutput(
        cls=torch.empty(len(frames), width), patches=torch.empty(len(frames), patches, width)
    )
    desc = "caching encoder outputs" if progress else None
    for start, out in encoder.encode_dataset(frames, batch, desc):
        cache.cls[start : start + len(out.cls)] = out.cls
        cache.patches[start : start + len(out.cls)] = out.patches
    return cache


def shared_forward(
    policy: AdaptersPolicy, data, index: np.ndarray, rows: np.ndarray, cache=None
) -> torch.Tensor:
    """Training's forward: the samples' learned task embeddings, distinct frames encoded once."""
    tasks = torch.from_numpy(rows[data.task_ids[index]])
    return forward_distinct_frames(policy, data, index, policy.task_embedding(tasks), cache)


def stacked_forward(policy: AdaptersPolicy, data, index: np.ndarray, rows: np.ndarray):
    """The same actions encoding three frames per sample (the baseline frame sharing beats)."""
    frames = torch.from_numpy(data.frames[data.windows[index]])
    e = policy.task_embedding(torch.from_numpy(rows[data.task_ids[index]]))
    return policy(frames, torch.from_numpy(data.proprio[index]).float(), e)


def build_policy(config: TrainConfig, encoder=None) -> AdaptersPolicy:
    model_config = preset(config.preset, **({"encoder": config.encoder} if config.encoder else {}))
    torch.manual_seed(config.seed)
    encoder = encoder or make_encoder(model_config.encoder)
    return AdaptersPolicy(model_config, encoder)


class Trainer:
    def __init__(self, config: TrainConfig, data, workdir: Path, encoder=None) -> None:
        self.config, self.data, self.workdir = config, data, workdir
        workdir.mkdir(parents=True, exist_ok=True)
        # DemoWindows numbers tasks by position in ``tasks``; the embedding rows are the
        # tasks' indices among the 12 known tasks, whatever subset is trained on.
        self.embedding_rows = embedding_rows(config.tasks)
        self.policy = build_policy(config, encoder)
        self.optimizer = torch.optim.Adam(
            [p for p in self.policy.parameters() if p.requires_grad], lr=config.lr
        )
        self.sampler = ChunkSampler(
            data.windows, config.chunk, data.task_ids, config.task_weighting
        )
        self.epoch = 0
        self._cache: EncoderOutput | None = None
        middle = self.policy.middle
        if config.warmup_epochs and middle and not all(a.is_identity for a in middle):
            raise ValueError("warmup_epochs needs middle adapters that start as the identity")

    def _start_from(self, path: Path) -> None:
        policy, _ = load_policy(path, encoder=self.policy.encoder, kind="adapters")
        if policy.config != self.policy.config:
            theirs, ours = policy.config.to_dict(), self.policy.config.to_dict()
            changed = sorted(k for k in ours if theirs[k] != ours[k])
            raise ValueError(
                f"{path} holds a policy with other {', '.join(changed)} than preset "
                f"{self.config.preset!r}"
            )
        self.policy.load_state_dict(policy.state_dict())

    def uses_cache(self) -> bool:
        """Whether this epoch's encoder outputs are fixed (no middle adapter, or warm-up)."""
        return self.policy.middle is None or self.epoch < self.config.warmup_epochs

    def cache(self, progress: bool = True) -> EncoderOutput | None:
        if not self.uses_cache():
            self._cache = None  # warm-up over: free the memory
            return None
        if self._cache is None:
            frames = self.data.frames
            self._cache = encode_frames_once(self.policy.encoder, frames, progress=progress)
        return self._cache

    @property
    def steps_per_epoch(self) -> int:
        return self.config.steps_per_epoch or max(1, len(self.data) // self.config.batch_size)

    def state_path(self) -> Path:
        return self.workdir / STATE_FILE

    def save(self) -> Path:
        checkpoint = save_policy(
            self.workdir / f"epoch{self.epoch:03d}.safetensors",
            self.policy,
            {"epoch": self.epoch, "train": asdict(self.config), "commit": git_commit()},
        )
        save_optimiser(self.state_path(), self.optimizer, self.epoch, asdict(self.config))
        return checkpoint

    def resume_or_start(self) -> bool:
        """Continues the work folder's run (True) or starts one, from ``init_from`` when
        given (False). A resumed run never rereads ``init_from``: its own epochs replaced it,
        and the file may be gone."""
        if self.resume():
            return True
        if self.config.init_from:
            self._start_from(Path(self.config.init_from))
        return False

    def resume(self) -> bool:
        """Continues the run in ``workdir``, if any. A run may be extended (more ``epochs``);
        any other change of configuration is refused, naming the fields."""
        if not self.state_path().exists():
            return False
        epoch, saved = saved_run(self.state_path())
        defaults = asdict(TrainConfig())  # runs saved before a field existed had its default
        changed = sorted(
            k
            for k, v in asdict(self.config).items()
            if k != "epochs" and _json(v) != _json(saved.get(k, defaults[k]))
        )
        if changed:
            raise SystemExit(
                f"{self.workdir} holds a run with other {', '.join(changed)}; use a new --workdir"
            )
        load_optimiser(self.state_path(), self.optimizer)
        policy, _ = load_policy(
            self.workdir / f"epoch{epoch:03d}.safetensors", encoder=self.policy.encoder
        )
        self.policy.load_state_dict(policy.state_dict())
        self.epoch = epoch
        return True

    def train_epoch(self, progress: bool = True) -> float:
        from tqdm import tqdm

        cache = self.cache(progress)
        self.policy.train()
        losses = []
        steps = self.steps_per_epoch
        for step in tqdm(
            range(steps),
            desc=f"epoch {self.epoch + 1}/{self.config.epochs}",
            unit="step",
            disable=not progress,
        ):
            generator = np.random.default_rng([self.config.seed, self.epoch, step])
            index = self.sampler.batch(self.config.batch_size, generator)
            predicted = shared_forward(self.policy, self.data, index, self.embedding_rows, cache)
            losses.append(imitation_step(self.optimizer, predicted, self.data, index))
        self.epoch += 1
        return float(np.mean(losses))


def _json(value) -> str:
    return json.dumps(value, sort_keys=True)


def save_optimiser(path: Path, optimiser: torch.optim.Optimizer, epoch: int, config: dict):
    """The optimiser's state as safetensors (no pickle): one tensor per parameter and
    statistic, the parameter groups, epoch and run configuration in the metadata."""
    from safetensors.torch import save_file

    state = optimiser.state_dict()
    tensors = {
        f"{name}.{index}": value.detach().clone().contiguous()
        for index, statistics in state["state"].items()
        for name, value in statistics.items()
    }
    metadata = {
        "param_groups": _json(state["param_groups"]),
        "epoch": str(epoch),
        "config": _json(config),
    }
    write_atomically(path, lambda tmp: save_file(tensors, tmp, metadata))


def saved_run(path: Path) -> tuple[int, dict]:
    """(epoch, run configuration) of a :func:`save_optimiser` file, tensors unread, so a
    different run is refused before its state meets this optimiser."""
    from safetensors import safe_open

    with safe_open(str(path), "pt") as handle:
        metadata = handle.metadata()
    return int(metadata["epoch"]), json.loads(metadata["config"])


def load_optimiser(path: Path, optimiser: torch.optim.Optimizer) -> None:
    """Restores :func:`save_optimiser`'s state into ``optimiser``."""
    from safetensors import safe_open

    with safe_open(str(path), "pt") as handle:
        groups = json.loads(handle.metadata()["param_groups"])
        statistics: dict[int, dict[str, torch.Tensor]] = {}
        for key in list(handle.keys()):
            name, index = key.rsplit(".", 1)
            statistics.setdefault(int(index), {})[name] = handle.get_tensor(key)
    optimiser.load_state_dict({"state": statistics, "param_groups": groups})


def validate(checkpoint: Path, config: TrainConfig, out: Path) -> dict:
    return validate_agent("adapters", checkpoint, config, out)


def validate_agent(agent: str, checkpoint: Path, config: TrainConfig, out: Path) -> dict:
    """Scores ``checkpoint`` on validation seeds through the harness (journalled, resumable)."""
    from cortexmt.evaluation import EvalConfig, evaluate

    # Training waits for validation, so its workers may take every core.
    workers = min(2, os.cpu_count() or 1)
    # The results file records the cortexmt-eval command that reproduces it.
    command = shlex.join(
        ["cortexmt-eval", "--agent", agent, "--checkpoint", str(checkpoint)]
        + ["--tasks", *config.tasks, "--split", "val"]
        + ["--episodes", str(config.val_episodes), "--batch-size", str(config.val_episodes)]
        + ["--workers", str(workers), "--out", str(out)]
    )
    eval_config = EvalConfig(
        agent=agent,
        tasks=config.tasks,
        split="val",
        episodes=config.val_episodes,
        checkpoint=str(checkpoint),
        batch_size=config.val_episodes,
        workers=workers,
        command=command,
    )
    return evaluate(eval_config, str(out), progress=False)


def run(config: TrainConfig, data, workdir: Path, progress: bool = True, encoder=None) -> Path:
    trainer = Trainer(config, data, workdir, encoder)
    log = workdir / "log.csv"
    if trainer.resume_or_start():
        print(f"resumed after epoch {trainer.epoch} from {workdir}")
        logged = _logged_row(log, trainer.epoch)
        scored = _validate_if_due(trainer, log, logged)
        if scored is not logged:
            print(json.dumps(scored), flush=True)
    while trainer.epoch < config.epochs:
        start = time.perf_counter()
        loss = trainer.train_epoch(progress)
        trainer.save()
        row = {
            "epoch": trainer.epoch,
            "loss": round(loss, 6),
            "seconds": round(time.perf_counter() - start, 1),
            "peak_rss_gb": peak_rss_gb(),
        }
        _append(log, row)  # the epoch's record survives an interrupted validation
        print(json.dumps(_validate_if_due(trainer, log, row)), flush=True)
    best = select_best(workdir)
    plot_validation(log, workdir / "validation.png")
    return best


def _logged_row(log: Path, epoch: int) -> dict:
    """``epoch``'s row of the log without its empty cells (``{"epoch": epoch}`` if absent)."""
    rows = [r for r in read_log(log) if int(r["epoch"]) == epoch] if log.exists() else []
    return {**{k: v for k, v in (rows or [{}])[0].items() if v != ""}, "epoch": epoch}


def _validate_if_due(trainer: Trainer, log: Path, row: dict) -> dict:
    """Scores the trainer's epoch on validation seeds when it is due and ``row`` (its log
    record) has no score yet; returns the row, with the score when one was added. After an
    interruption during validation this is what scores the epoch on resume (the harness
    resumes its own journal)."""
    epoch, config = trainer.epoch, trainer.config
    due = epoch % config.val_every == 0 or epoch == config.epochs
    if not due or row.get("val_tasks_avg"):
        return row
    checkpoint = trainer.workdir / f"epoch{epoch:03d}.safetensors"
    results = validate(checkpoint, config, trainer.workdir / f"val-epoch{epoch:03d}.json")
    row = {**row, "val_tasks_avg": round(_tasks_mean(results), 3)}
    _append(log, row)
    return row


def peak_rss_gb() -> float:
    import resource

    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)


def run_single_task(config: TrainConfig, data, workdir: Path) -> Path:
    """Row (a): cached CLS features, one MLP per task, then one validation run."""
    from cortexmt.policies.single_task.training import (
        SingleTaskTrainConfig,
        build_single_task,
        train_single_task,
    )

    train_config = SingleTaskTrainConfig(
        epochs=config.epochs, batch_size=config.batch_size, lr=config.lr, seed=config.seed
    )
    policies = build_single_task(config.tasks, make_encoder(preset(config.preset).encoder))
    start = time.perf_counter()
    losses = train_single_task(policies, data, train_config)
    path = save_policy(
        workdir / "best.safetensors",
        policies.eval(),
        {"train": asdict(train_config), "commit": git_commit(), "final_losses": losses},
    )
    results = validate_agent("single-task-cls", path, config, workdir / "val.json")
    row = {
        "epoch": config.epochs,
        "loss": round(float(np.mean(list(losses.values()))), 6),
        "seconds": round(time.perf_counter() - start, 1),
        "peak_rss_gb": peak_rss_gb(),
        "val_tasks_avg": round(_tasks_mean(results), 3),
    }
    _append(workdir / "log.csv", row)
    print(json.dumps(row), flush=True)
    return path


def _tasks_mean(results: dict) -> float:
    return float(np.mean([task["mean"] for task in results["tasks"].values()]))


def _append(path: Path, row: dict) -> None:
    rows = read_log(path) if path.exists() else []
    rows = sorted(
        [r for r in rows if int(r["epoch"]) != row["epoch"]] + [row], key=lambda r: int(r["epoch"])
    )
    keys = ["epoch", "loss", "seconds", "peak_rss_gb", "val_tasks_avg"]

    def write(tmp):
        with open(tmp, "w", newline="") as stream:
            writer = csv.DictWriter(stream, fieldnames=keys)
            writer.writeheader()
            writer.writerows(rows)

    write_atomically(path, write)


def read_log(path: Path) -> list[dict]:
    with open(path) as stream:
        return list(csv.DictReader(stream))


def select_best(workdir: Path) -> Path:
    """The validated epoch with the highest mean score (the latest on ties) -> best file.
    Epochs whose checkpoint was pruned (a committed run keeps only its latest) are skipped."""
    rows = [
        r
        for r in read_log(workdir / "log.csv")
        if r.get("val_tasks_avg") and (workdir / f"epoch{int(r['epoch']):03d}.safetensors").exists()
    ]
    best = max(rows, key=lambda r: (float(r["val_tasks_avg"]), int(r["epoch"])))
    source = workdir / f"epoch{int(best['epoch']):03d}.safetensors"
    target = workdir / "best.safetensors"
    write_atomically(target, lambda tmp: Path(tmp).write_bytes(source.read_bytes()))
    return target


def plot_validation(log: Path, image: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_log(log)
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


def main(argv: Sequence[str] | None = None) -> int:
    from cortexmt.cli import add_tasks_argument
    from cortexmt.datasets import DatasetError, DemoWindows

    parser = argparse.ArgumentParser(
        prog="cortexmt-train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--agent", default="adapters", choices=["adapters", "single-task-cls"])
    parser.add_argument("--preset", default=TrainConfig.preset, choices=list(PRESETS))
    add_tasks_argument(parser)
    defaults = TrainConfig()
    for name in (
        "epochs",
        "batch_size",
        "chunk",
        "seed",
        "val_every",
        "val_episodes",
        "warmup_epochs",
    ):
        parser.add_argument(
            f"--{name.replace('_', '-')}", type=int, default=getattr(defaults, name)
        )
    parser.add_argument("--lr", type=float, default=defaults.lr)
    parser.add_argument("--steps-per-epoch", type=int, default=None)
    parser.add_argument(
        "--encoder",
        default=None,
        choices=shipped_encoders(),
        help="a shipped frozen encoder instead of the preset's",
    )
    parser.add_argument(
        "--task-weighting", default=defaults.task_weighting, choices=TASK_WEIGHTINGS
    )
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument(
        "--init-from", default=None, help="start from this checkpoint of the same preset"
    )
    parser.add_argument("--export", type=Path, default=None, help="copy the best checkpoint here")
    args = parser.parse_args(argv)
    name = args.preset if args.agent == "adapters" else args.agent
    workdir = args.workdir or cortexmt_home() / "train" / f"{name}-s{args.seed}"
    resuming = (workdir / STATE_FILE).exists()
    if args.init_from and not resuming and not Path(args.init_from).is_file():
        parser.error(f"--init-from: no checkpoint at {args.init_from}")
    specs = CATALOGUE.resolve(args.tasks)
    if any(spec.split != "known" for spec in specs):
        parser.error("the multi-task policy trains on known tasks only")
    try:
        config = TrainConfig(
            preset=args.preset,
            tasks=tuple(s.name for s in specs),
            epochs=args.epochs,
            batch_size=args.batch_size,
            chunk=args.chunk,
            lr=args.lr,
            seed=args.seed,
            val_every=args.val_every,
            val_episodes=args.val_episodes,
            steps_per_epoch=args.steps_per_epoch,
            warmup_epochs=args.warmup_epochs,
            init_from=args.init_from,
            encoder=args.encoder,
            task_weighting=args.task_weighting,
        )
    except ValueError as error:
        parser.error(str(error))
    try:
        data = DemoWindows(config.tasks)
    except DatasetError as error:
        print(f"cortexmt-train: {error}", file=sys.stderr)
        return 1
    command = shlex.join(["cortexmt-train", *(sys.argv[1:] if argv is None else argv)])
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "command.txt").write_text(command + "\n")
    if args.agent == "single-task-cls":
        best = run_single_task(config, data, workdir)
    else:
        best = run(config, data, workdir)
    if args.export:
        write_atomically(args.export, lambda tmp: Path(tmp).write_bytes(best.read_bytes()))
        card = write_card(workdir, best, args.export)
        print(f"exported {best} -> {args.export} (model card {card})")
    return 0


def write_card(workdir: Path, best: Path, export: Path) -> Path:
    """``<export>.json``: how the shipped checkpoint was made, from the run's own records
    (command, configuration, commit, per-epoch loss, time, memory and validation scores)."""
    import hashlib

    from cortexmt.policies.adapters.checkpoint import read_metadata

    metadata = read_metadata(best)
    rows = read_log(workdir / "log.csv")
    card = {
        "checkpoint": export.name,
        "sha256": hashlib.sha256(export.read_bytes()).hexdigest(),
        "kind": metadata["kind"],
        "command": (workdir / "command.txt").read_text().strip(),
        "config": metadata["config"],
        "encoder": metadata["encoder"],
        "selected_epoch": metadata["extra"].get("epoch"),
        "train": metadata["extra"].get("train"),
        "commit": metadata["extra"].get("commit"),
        "training_seconds": round(sum(float(r["seconds"]) for r in rows), 1),
        "epochs": rows,
        "selection": "highest validation mean score (val seeds 400+i), latest on ties",
        "machine": f"{os.cpu_count()} CPU cores",
    }
    path = export.with_suffix(".json")
    write_atomically(path, lambda tmp: Path(tmp).write_text(json.dumps(card, indent=1) + "\n"))
    return path


if __name__ == "__main__":
    raise SystemExit(main())
