"""``cortexmt-pretrain``: MAE pretraining of the shipped cpu-scale encoder.

Frames come from the 12 **known** tasks only: their expert demonstrations (the last
``HELD_OUT_DEMOS`` of each dataset are kept out, for evaluation) plus expert rollouts with
noisy actions, which visit states the demonstrations never reach. Frames of the unseen tasks
are never read.

Everything lands in a work folder (default ``$CORTEXMT_HOME/pretrain/<encoder>``): the frame
pool (one file per task, built once), ``state.pt`` (weights, optimiser and step, every
``--checkpoint-every`` steps, atomically), ``log.csv`` and ``loss.png``. A re-run resumes
where the last checkpoint left off, and the batches and masks of a step depend only on
``(seed, step)``, so an interrupted run ends where an uninterrupted one would.
``--export DIR`` writes the encoder (timm key names), its decoder and a model card, under
the name ``--encoder`` gives: a registered CortexMT encoder whose weights ship (agents refer
to their encoder by name and file hash, so a longer run ships under a name of its own
instead of replacing the weights they were trained on).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import CATALOGUE, ObservationConfig, known_task_names
from cortexmt.policies.encoders import (
    EncoderSpec,
    Preprocessing,
    get_encoder_spec,
)
from cortexmt.policies.encoders.mae import MAEConfig, MaskedAutoencoder
from cortexmt.provenance import git_commit
from cortexmt.runfolder import CsvLog, model_card, write_model_card

#: The encoder the agents use by default, and the one pretraining writes unless told.
ENCODER = "mae-tiny-cortexmt"
#: Demonstrations per known task kept out of pretraining (the evaluation frames).
HELD_OUT_DEMOS = 5
#: Every how many steps a frame is taken: neighbouring frames are nearly identical.
FRAME_STRIDE = 2
#: Noisy-expert rollouts per task, their action noise, and their reset seeds (below the
#: validation seeds, above the ones demonstrations use).
NOISY_ROLLOUTS, ACTION_NOISE, NOISY_FIRST_SEED = 6, 0.5, 350


@dataclass(frozen=True)
class PretrainConfig:
    steps: int = 6000
    batch_size: int = 128
    #: MAE's base rate (1.5e-4 per 256 images) x4 for a small model, at batch 128.
    lr: float = 3e-4
    weight_decay: float = 0.05
    warmup_steps: int = 300
    seed: int = 0
    #: Random shift (pixels, replicate-padded) applied to every training frame.
    shift: int = 4


# --- frames ---------------------------------------------------------------------------


def split_demos(task: str, image_size: int, home: Path | None = None):
    """(pretraining demos, held-out demos) of a known task's dataset at ``image_size``
    (the encoder's input, uncropped)."""
    from cortexmt.datasets import load_episodes

    if CATALOGUE.get(task).setting != "known":
        raise ValueError(f"pretraining reads known tasks only, got {task}")
    episodes = load_episodes(task, ObservationConfig(image_size), home)
    if len(episodes) <= HELD_OUT_DEMOS:
        raise ValueError(f"{task}: {len(episodes)} demos, need more than {HELD_OUT_DEMOS}")
    return episodes[:-HELD_OUT_DEMOS], episodes[-HELD_OUT_DEMOS:]


def task_frames(task: str, image_size: int, pool_dir: Path, home: Path | None = None):
    """The task's pretraining frames, built once into ``pool_dir/<task>.npz``."""
    from cortexmt.collection import record_episode
    from cortexmt.envs.experts import make_expert

    path = pool_dir / f"{task}.npz"
    if path.exists():
        with np.load(path) as data:
            return data["frames"]
    demos, _ = split_demos(task, image_size, home)
    frames = [episode["frames"][::FRAME_STRIDE] for episode in demos]
    spec = CATALOGUE.get(task)
    for seed in range(NOISY_FIRST_SEED, NOISY_FIRST_SEED + NOISY_ROLLOUTS):
        observation = ObservationConfig(image_size)
        rollout = record_episode(spec, seed, observation, make_expert, action_noise=ACTION_NOISE)
        frames.append(rollout["frames"][::FRAME_STRIDE])
    pooled = np.concatenate(frames)
    write_atomically(path, lambda tmp: np.savez(tmp, frames=pooled))
    return pooled


def frame_pool(image_size: int, pool_dir: Path, progress: bool = True) -> np.ndarray:
    from tqdm import tqdm

    tasks = known_task_names()
    pool = []
    for task in tqdm(tasks, desc="frame pool", unit="task", disable=not progress):
        pool.append(task_frames(task, image_size, pool_dir))
    return np.concatenate(pool)


# --- training -------------------------------------------------------------------------


def shift_images(images: torch.Tensor, shift: int, generator: torch.Generator) -> torch.Tensor:
    """Random translations of up to ``shift`` pixels (DrQ-style), one per image."""
    if shift == 0:
        return images
    n, _, height, width = images.shape
    padded = torch.nn.functional.pad(images, (shift,) * 4, mode="replicate")
    dy = torch.randint(0, 2 * shift + 1, (n,), generator=generator)
    dx = torch.randint(0, 2 * shift + 1, (n,), generator=generator)
    rows = (dy[:, None] + torch.arange(height)[None]).view(n, 1, height, 1)
    cols = (dx[:, None] + torch.arange(width)[None]).view(n, 1, 1, width)
    batch = torch.arange(n).view(n, 1, 1, 1)
    channels = torch.arange(3).view(1, 3, 1, 1)
    return padded[batch, channels, rows, cols]


def learning_rate(config: PretrainConfig, step: int) -> float:
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return float(config.lr * 0.5 * (1.0 + np.cos(np.pi * min(1.0, progress))))


class PretrainingError(RuntimeError):
    """A work folder holds another run than the one asked for."""


class MAETrainer:
    def __init__(
        self,
        mae_config: MAEConfig,
        config: PretrainConfig,
        workdir: Path,
        preprocessing: Preprocessing | None = None,
    ) -> None:
        self.mae_config, self.config, self.workdir = mae_config, config, workdir
        workdir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(config.seed)
        self.model = MaskedAutoencoder(mae_config)
        trainable = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = torch.optim.AdamW(
            trainable, lr=config.lr, betas=(0.9, 0.95), weight_decay=config.weight_decay
        )
        #: The shipped encoder's own preprocessing unless told otherwise (tests use tiny images).
        self.preprocessing = preprocessing or get_encoder_spec(ENCODER).preprocessing
        self.step = 0

    @property
    def checkpoint_path(self) -> Path:
        return self.workdir / "state.pt"

    def resume(self) -> bool:
        """Continue from the work folder's checkpoint, if it holds this configuration's run."""
        if not self.checkpoint_path.exists():
            return False
        # A local training cache, read back as plain tensors and numbers (no code).
        state = torch.load(self.checkpoint_path, weights_only=True)
        if state["config"] != json.dumps(asdict(self.config), sort_keys=True):
            raise PretrainingError(
                f"{self.workdir} holds a run with another configuration; pass a new --workdir"
            )
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(state["step"])
        return True

    def save(self) -> None:
        """Weights, optimiser and step in one file, replaced atomically: never out of step."""
        state = {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "step": self.step,
            "config": json.dumps(asdict(self.config), sort_keys=True),
        }
        write_atomically(self.checkpoint_path, lambda tmp: torch.save(state, tmp))

    def batch(self, pool: np.ndarray, step: int):
        generator = torch.Generator().manual_seed(self.config.seed * 1_000_003 + step)
        index = torch.randint(0, len(pool), (self.config.batch_size,), generator=generator)
        frames = torch.from_numpy(pool[np.sort(index.numpy())])
        images = shift_images(self.preprocessing(frames), self.config.shift, generator)
        return images, self.model.random_masks(len(images), generator)

    def train_step(self, pool: np.ndarray) -> float:
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate(self.config, self.step)
        images, masks = self.batch(pool, self.step)
        self.model.train()
        loss, _ = self.model(images, masks)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.step += 1
        return loss.item()


def train(
    trainer: MAETrainer, pool: np.ndarray, checkpoint_every: int, progress: bool = True
) -> None:
    from tqdm import tqdm

    log_path = trainer.workdir / "log.csv"
    config = trainer.config
    bar = tqdm(
        total=config.steps, initial=trainer.step, desc="pretrain", unit="step", disable=not progress
    )
    start, recent = time.perf_counter(), []
    while trainer.step < config.steps:
        recent.append(trainer.train_step(pool))
        bar.update(1)
        if trainer.step % checkpoint_every == 0 or trainer.step == config.steps:
            loss_log(log_path).add(
                {
                    "step": trainer.step,
                    "loss": f"{np.mean(recent):.6f}",
                    "lr": f"{learning_rate(config, trainer.step - 1):.3e}",
                    "session_seconds": f"{time.perf_counter() - start:.1f}",
                }
            )
            bar.set_postfix(loss=f"{np.mean(recent):.4f}")
            trainer.save()
            recent = []
    bar.close()


def loss_log(path: Path) -> CsvLog:
    """The pretraining log: a row per checkpoint (``session_seconds`` restarts at a resume;
    a stretch redone after an interruption replaces its rows)."""
    return CsvLog(path, ("step", "loss", "lr", "session_seconds"), "step")


def read_losses(path: Path) -> list[dict[str, float]]:
    """The log's rows as numbers, in step order."""
    return [{k: float(v) for k, v in row.items()} for row in loss_log(path).rows()]


def plot_loss(log_path: Path, image_path: Path, encoder: str = ENCODER) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_losses(log_path)
    figure, axis = plt.subplots(figsize=(6, 3.5), dpi=110)
    axis.plot([r["step"] for r in rows], [r["loss"] for r in rows])
    axis.set(
        xlabel="step",
        ylabel="masked-patch MSE (normalised pixels)",
        yscale="log",
        title=f"{encoder} MAE pretraining",
    )
    axis.grid(alpha=0.3)
    figure.tight_layout()
    write_atomically(image_path, lambda tmp: figure.savefig(tmp))
    plt.close(figure)


# --- export ---------------------------------------------------------------------------


def export(
    trainer: MAETrainer, pool_size: int, out_dir: Path, command: str, spec: EncoderSpec
) -> Path:
    """The files ``spec`` ships (encoder, decoder, model card), written under ``out_dir``."""
    from safetensors.torch import save_file

    model, rows = trainer.model, read_losses(trainer.workdir / "log.csv")
    encoder_path = out_dir / spec.shipped_weights
    metadata = {"encoder": spec.name, "steps": str(trainer.step), "commit": git_commit()}
    write_atomically(encoder_path, lambda tmp: save_file(model.encoder_state(), tmp, metadata))
    decoder_path = out_dir / spec.companion("-decoder.safetensors")
    write_atomically(decoder_path, lambda tmp: save_file(model.decoder_state(), tmp, metadata))
    card = model_card(
        "encoder",
        spec.shipped_weights,
        command,
        encoder=spec.name,
        architecture=asdict(trainer.mae_config),
        pretraining=asdict(trainer.config),
        data={
            "tasks": known_task_names(),
            "frames": pool_size,
            "demos": f"every dataset demo but the last {HELD_OUT_DEMOS} per task, every "
            f"{FRAME_STRIDE}nd frame",
            "noisy_rollouts": f"{NOISY_ROLLOUTS} per task, seeds {NOISY_FIRST_SEED}+, expert "
            f"action + N(0, {ACTION_NOISE}), every {FRAME_STRIDE}nd frame",
        },
        steps=trainer.step,
        final_loss=rows[-1]["loss"],
        wall_seconds=round(sum(r["session_seconds"] for r in _session_ends(rows)), 1),
    )
    write_model_card(out_dir / spec.companion(".json"), card)
    return encoder_path


def _session_ends(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    """The last row of each session (its clock restarts at a resume)."""
    ends = [
        row
        for row, following in zip(rows, rows[1:], strict=False)
        if following["session_seconds"] < row["session_seconds"]
    ]
    return ends + rows[-1:]
