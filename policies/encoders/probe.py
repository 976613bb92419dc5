"""What an encoder learned, on frames it never saw (``cortexmt-evaluate-encoder``).

Two measurements, both on the demonstrations :mod:`~cortexmt.policies.encoders.pretrain`
held out (the last few demos of each known task's dataset):

- **Reconstruction**: masked-patch MSE in pixel units (0-1) of the shipped encoder + decoder,
  against predicting every masked patch with the image's mean colour; one picture per
  benchmark (input / masked input / output).
- **Probe**: an MLP regresses the expert's action from frozen features of one frame (every
  final patch token, flattened, which the adapters' aggregation layer reads; and the CLS
  token, which row (a) reads); R² on held-out demos, for the pretrained encoder and for the
  same architecture randomly initialised. The probe trains on the pretraining demos' frames
  with their actions (actions never entered pretraining), keeps the epoch that scores best
  on a few of those demos set aside, and runs once per probe seed: one probe's R² moves
  with its seed (and even with the features' rounding) by as much as the two encoders
  differ, so the report gives the mean over seeds, its standard error, and the paired
  difference.
"""

from __future__ import annotations

import pickle
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import CATALOGUE, known_task_names
from cortexmt.metrics import mean_and_standard_error
from cortexmt.policies.encoders import (
    WEIGHTS_DIR,
    EncoderSpec,
    Preprocessing,
    get_encoder_spec,
    make_encoder,
)
from cortexmt.policies.encoders.mae import MAEConfig, MaskedAutoencoder
from cortexmt.policies.encoders.pretrain import (
    ENCODER,
    HELD_OUT_DEMOS,
    split_demos,
)
from cortexmt.provenance import git_commit

#: Every how many steps a held-out frame is taken (reconstruction and probe test).
EVAL_STRIDE = 5
#: Every how many steps a pretraining-demo frame becomes a probe training sample.
PROBE_TRAIN_STRIDE = 4
#: Pretraining demos per task that pick the probe's epoch instead of training it.
PROBE_SELECTION_DEMOS = 3
PROBE_EPOCHS = 30
#: Probe seeds 0, 1, ...: enough for a standard error over seeds.
PROBE_SEEDS = 3
#: The parts of :func:`gather`'s data: probe training, epoch selection, held-out test.
PROBE_PARTS = ("fit", "select", "test")
#: The two encoders the probe compares: the weights measured, and their architecture untrained.
PROBE_RUNS = ("pretrained", "random_init")


def load_mae(encoder: str = ENCODER, weights_dir: Path = WEIGHTS_DIR) -> MaskedAutoencoder:
    from safetensors.torch import load_file

    spec = get_encoder_spec(encoder)
    model = MaskedAutoencoder(MAEConfig(encoder=spec.config))
    model.encoder.load_state_dict(load_file(weights_dir / spec.shipped_weights))
    decoder = load_file(weights_dir / spec.companion("-decoder.safetensors"))
    missing, unexpected = model.load_state_dict(decoder, strict=False)
    if unexpected or any(not key.startswith("encoder.") for key in missing):
        raise ValueError(f"decoder file does not match: missing {missing}, unexpected {unexpected}")
    return model.eval()


def unpack_pretraining_state(state_path: Path, spec: EncoderSpec, out_dir: Path) -> int:
    """Write a ``cortexmt-pretrain`` checkpoint's encoder and decoder as the files ``spec``
    ships, so a run part-way is measured exactly as a shipped encoder is; returns its step."""
    from safetensors.torch import save_file

    try:  # a local pretraining checkpoint (weights, optimiser, step): tensors and numbers only
        state = torch.load(state_path, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError) as error:
        raise ValueError(f"{state_path} is not a readable torch file: {error}") from None
    if not isinstance(state, dict) or not {"model", "step"} <= state.keys():
        raise ValueError(f"{state_path}: expected a cortexmt-pretrain state.pt (model and step)")
    model = MaskedAutoencoder(MAEConfig(encoder=spec.config))
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as error:
        message = f"{state_path} does not hold {spec.name}'s architecture: {error}"
        raise ValueError(message) from None
    save_file(model.encoder_state(), out_dir / spec.shipped_weights)
    save_file(model.decoder_state(), out_dir / spec.companion("-decoder.safetensors"))
    return int(state["step"])


def sample_frames(episodes, stride: int):
    """Frames at steps 0, stride, ... with the action taken there (the last frame has none)."""
    frames, actions = [], []
    for episode in episodes:
        steps = np.arange(0, len(episode["actions"]), stride)
        frames.append(episode["frames"][steps])
        actions.append(episode["actions"][steps])
    return np.concatenate(frames), np.concatenate(actions)


def gather(image_size: int):
    """Per known task, ``{part: (frames, actions)}`` for the :data:`PROBE_PARTS`: the
    pretraining demos split into probe training and epoch selection, then the held-out demos
    (the reconstruction's frames too)."""
    data = {}
    for task in known_task_names():
        train, held_out = split_demos(task, image_size)
        data[task] = {
            "fit": sample_frames(train[:-PROBE_SELECTION_DEMOS], PROBE_TRAIN_STRIDE),
            "select": sample_frames(train[-PROBE_SELECTION_DEMOS:], PROBE_TRAIN_STRIDE),
            "test": sample_frames(held_out, EVAL_STRIDE),
        }
    return data


# --- reconstruction -------------------------------------------------------------------


@torch.no_grad()
def reconstruct(
    model: MaskedAutoencoder, frames: np.ndarray, preprocessing: Preprocessing, seed: int = 0
):
    """(masks, output images in 0-1, model MSE per image, mean-colour MSE per image)."""
    generator = torch.Generator().manual_seed(seed)
    images = preprocessing(torch.from_numpy(frames))
    masks = model.random_masks(len(images), generator)
    _, predicted = model(images, masks)
    mean = torch.tensor(preprocessing.mean).view(1, 3, 1, 1)
    std = torch.tensor(preprocessing.std).view(1, 3, 1, 1)
    output = (model.unpatchify(predicted) * std + mean).clamp(0, 1)
    target = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0
    colour = target.mean(dim=(2, 3), keepdim=True).expand_as(target)
    hidden = masks.float()

    def masked_mse(estimate):
        error = (model.patchify(estimate) - model.patchify(target)).pow(2).mean(-1)
        return (error * hidden).sum(1) / hidden.sum(1)

    return masks, output, masked_mse(output), masked_mse(colour)


def reconstruction_picture(
    model, preprocessing: Preprocessing, frames_by_task: dict[str, np.ndarray], path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(frames_by_task)
    figure, axes = plt.subplots(len(tasks), 3, figsize=(6, 2 * len(tasks)), dpi=100, squeeze=False)
    for row, task in enumerate(tasks):
        frame = frames_by_task[task][None]
        masks, output, _, _ = reconstruct(model, frame, preprocessing, seed=row)
        target = torch.from_numpy(frame).permute(0, 3, 1, 2).float() / 255.0
        hidden = model.unpatchify(
            masks[..., None].float().expand(-1, -1, model.patchify(target).shape[-1])
        )
        shown = target * (1 - hidden) + 0.5 * hidden
        pasted = target * (1 - hidden) + output * hidden  # only masked patches are predicted
        for col, (image, title) in enumerate(
            ((target, "input"), (shown, "masked 75%"), (pasted, "masked patches predicted"))
        ):
            axes[row, col].imshow(image[0].permute(1, 2, 0).numpy())
            axes[row, col].set_axis_off()
            axes[row, col].set_title(f"{task}\n{title}" if col == 0 else title, fontsize=7)
    figure.tight_layout()
    write_atomically(path, lambda tmp: figure.savefig(tmp))
    plt.close(figure)


# --- probe ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ProbeSet:
    """Frozen features with the expert's actions: ``masks`` marks each task's real action
    dims in the padded 30, ``tasks`` numbers the rows' tasks."""

    features: torch.Tensor
    actions: torch.Tensor
    masks: torch.Tensor
    tasks: torch.Tensor


#: What the probe reads: every final patch token, flattened (the adapters' aggregation
#: layer reads them), or the CLS token (row (a)'s per-task heads read it).
PROBE_FEATURES = {
    "patches": lambda out: out.patches.flatten(1),
    "cls": lambda out: out.cls,
}


def features(encoder, frames: np.ndarray, batch: int = 256) -> dict[str, torch.Tensor]:
    """Each of the :data:`PROBE_FEATURES` of ``frames``, from one encoding pass."""
    outputs = [out for _, out in encoder.encode_dataset(frames, batch)]
    return {
        kind: torch.cat([read(out) for out in outputs]) for kind, read in PROBE_FEATURES.items()
    }


def probe_sets(data, encoder) -> dict[str, dict[str, ProbeSet]]:
    """``{feature kind: {part: set}}``: the encoder's features of every part of ``data``
    (see :func:`gather`)."""
    rows: dict[str, dict[str, list]] = {
        part: {"x": [], "y": [], "m": [], "t": []} for part in PROBE_PARTS
    }
    for task_id, task in enumerate(data):
        mask = np.asarray(CATALOGUE.get(task).action_mask, dtype=np.float32)
        for part, (frames, actions) in data[task].items():
            lists = rows[part]
            lists["x"].append(features(encoder, frames))
            lists["y"].append(torch.from_numpy(actions).float())
            lists["m"].append(torch.from_numpy(np.tile(mask, (len(frames), 1))))
            lists["t"].append(torch.full((len(frames),), task_id))
    return {
        kind: {
            part: ProbeSet(
                torch.cat([x[kind] for x in lists["x"]]),
                *(torch.cat(lists[key]) for key in ("y", "m", "t")),
            )
            for part, lists in rows.items()
        }
        for kind in PROBE_FEATURES
    }


def task_r2(predicted: torch.Tensor, truth: ProbeSet) -> dict[int, float]:
    """Per task id: R² over the task's real action dims (1 - residual / total sum of squares)."""
    scores = {}
    for task in truth.tasks.unique().tolist():
        rows = truth.tasks == task
        dims = truth.masks[rows][0].bool()
        actual, guess = truth.actions[rows][:, dims], predicted[rows][:, dims]
        residual = (actual - guess).pow(2).sum()
        total = (actual - actual.mean(0)).pow(2).sum()
        scores[task] = float(1 - residual / total)
    return scores


def probe_r2(
    fit: ProbeSet, select: ProbeSet, test: ProbeSet, seed: int = 0, epochs: int = PROBE_EPOCHS
) -> tuple[dict[int, float], int]:
    """(per task id: test R² of an MLP probe, the epoch it was taken at).

    The probe trains on ``fit`` and is kept at the epoch with the best mean R² on ``select``
    (demos of neither other set): a probe run for a fixed number of epochs overfits some
    tasks' few demos, and then its test R² says more about the epoch than the features."""
    torch.manual_seed(seed)
    mean, std = fit.features.mean(0), fit.features.std(0) + 1e-6
    net = torch.nn.Sequential(
        torch.nn.Linear(fit.features.shape[1], 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, fit.actions.shape[1]),
    )
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-4)
    x, generator = (fit.features - mean) / std, torch.Generator().manual_seed(seed)

    def predict(probe_set: ProbeSet) -> torch.Tensor:
        with torch.no_grad():
            return net((probe_set.features - mean) / std)

    best_score, best_epoch, best_state = -np.inf, 0, None
    for epoch in range(1, epochs + 1):
        for index in torch.randperm(len(x), generator=generator).split(256):
            error = (net(x[index]) - fit.actions[index]).pow(2) * fit.masks[index]
            loss = error.sum() / fit.masks[index].sum()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        score = float(np.mean(list(task_r2(predict(select), select).values())))
        if score > best_score:
            best_score, best_epoch = score, epoch
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
    net.load_state_dict(best_state)
    return task_r2(predict(test), test), best_epoch


def run_probe(data, encoder, seeds: Sequence[int]) -> dict[str, dict]:
    """Per feature kind, the probe on the encoder's features once per seed (the seed draws
    the probe's initialisation and batch order)."""
    names, runs = list(data), {}
    for kind, sets in probe_sets(data, encoder).items():
        per_seed, epochs = [], []
        for seed in seeds:
            scores, epoch = probe_r2(sets["fit"], sets["select"], sets["test"], seed)
            per_seed.append({names[task_id]: score for task_id, score in scores.items()})
            epochs.append(epoch)
        runs[kind] = {"seeds": list(seeds), "per_seed": per_seed, "selected_epochs": epochs}
    return runs


def summarise_probe(pretrained: dict, random_init: dict) -> dict:
    """Means over seeds with their standard error, and the paired difference (each seed
    gives both encoders the same probe initialisation and batch order).

    ``floored`` is the same with each task's R² floored at 0 first: a probe worse than
    predicting the mean tells nothing, and one task's failed extrapolation (R² of -2 on
    new reacher targets) should not carry a 12-task mean."""

    def seed_means(run: dict, floor: float = -np.inf) -> np.ndarray:
        return np.array(
            [np.mean(np.maximum(list(scores.values()), floor)) for scores in run["per_seed"]]
        )

    def mean_and_se(values: np.ndarray) -> dict[str, float | None]:
        mean, se = mean_and_standard_error({"seeds": values})  # seeds as the draws
        return {"mean": round(mean, 4), "se": None if se is None else round(se, 4)}

    def per_task(run: dict) -> dict[str, float]:
        tasks = run["per_seed"][0]
        return {t: round(float(np.mean([s[t] for s in run["per_seed"]])), 4) for t in tasks}

    runs = dict(zip(PROBE_RUNS, (pretrained, random_init), strict=True))
    raw = {label: seed_means(run) for label, run in runs.items()}
    floored = {label: seed_means(run, floor=0.0) for label, run in runs.items()}
    tasks = {label: per_task(run) for label, run in runs.items()}
    summary = {
        label: {
            **mean_and_se(raw[label]),
            "floored": mean_and_se(floored[label]),
            "per_seed_mean": [round(float(v), 4) for v in raw[label]],
            "selected_epochs": run["selected_epochs"],
            "per_task": tasks[label],
        }
        for label, run in runs.items()
    }
    ours, theirs = (tasks[label] for label in PROBE_RUNS)
    summary["difference"] = {
        **mean_and_se(raw["pretrained"] - raw["random_init"]),
        "floored": mean_and_se(floored["pretrained"] - floored["random_init"]),
        "tasks_higher": sum(ours[t] > theirs[t] for t in ours),
        "tasks": len(ours),
    }
    return summary


def encoder_report(
    spec: EncoderSpec, weights_dir: Path, pictures: Path, probe_seeds: int, command: str
) -> dict:
    """The report of the encoder whose files lie in ``weights_dir`` under ``spec``'s names."""
    data = gather(spec.config.image_size)
    report: dict = {
        "encoder": spec.name,
        "commit": git_commit(),
        "command": command,
        "reconstruction": reconstruction_report(
            load_mae(spec.name, weights_dir), spec.preprocessing, data, pictures
        ),
    }
    weights = weights_dir / spec.shipped_weights
    runs = {
        label: run_probe(
            data, make_encoder(spec.name, weights, pretrained=pretrained), range(probe_seeds)
        )
        for label, pretrained in zip(PROBE_RUNS, (True, False), strict=True)
    }
    report["probe_r2"] = {
        "protocol": f"MLP 256-256 on each feature kind; trains on all but the last "
        f"{PROBE_SELECTION_DEMOS} pretraining demos per task (every {PROBE_TRAIN_STRIDE}th "
        f"frame), keeps the best of {PROBE_EPOCHS} epochs by mean R2 on those "
        f"{PROBE_SELECTION_DEMOS}, tests on the {HELD_OUT_DEMOS} held-out demos (every "
        f"{EVAL_STRIDE}th frame); seeds 0-{probe_seeds - 1}, se over seeds",
        **{kind: summarise_probe(*(runs[r][kind] for r in PROBE_RUNS)) for kind in PROBE_FEATURES},
    }
    return report


def reconstruction_report(
    model: MaskedAutoencoder, preprocessing: Preprocessing, data, pictures: Path
) -> dict:
    """Masked-patch MSE against the mean-colour guess, per benchmark and over all, and the
    pictures (one per benchmark, the middle held-out frame of each task)."""
    report, totals = {}, {"model": [], "mean_colour": []}
    for benchmark in dict.fromkeys(CATALOGUE.get(t).benchmark for t in data):
        tasks = [t for t in data if CATALOGUE.get(t).benchmark == benchmark]
        model_mse, colour_mse = [], []
        for task in tasks:
            _, _, ours, colour = reconstruct(model, data[task]["test"][0], preprocessing)
            model_mse.append(ours)
            colour_mse.append(colour)
        totals["model"] += model_mse
        totals["mean_colour"] += colour_mse
        report[benchmark] = {
            "frames": sum(len(m) for m in model_mse),
            **_ratio(model_mse, colour_mse),
        }
        middle = {t: data[t]["test"][0][len(data[t]["test"][0]) // 2] for t in tasks}
        reconstruction_picture(
            model, preprocessing, middle, pictures / f"reconstruction-{benchmark}.png"
        )
    report["all"] = _ratio(totals["model"], totals["mean_colour"])
    return report


def _ratio(model_mse: list[torch.Tensor], colour_mse: list[torch.Tensor]) -> dict[str, float]:
    ours, colour = torch.cat(model_mse).mean().item(), torch.cat(colour_mse).mean().item()
    return {
        "model_mse": round(ours, 6),
        "mean_colour_mse": round(colour, 6),
        "ratio": round(ours / colour, 4),
    }
