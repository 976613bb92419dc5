"""``cortexmt-evaluate-encoder``: what the shipped encoder learned, on frames it never saw.

Two measurements, both on the demonstrations :mod:`~cortexmt.policies.encoders.pretrain`
held out (the last few demos of each known task's dataset):

- **Reconstruction**: masked-patch MSE in pixel units (0-1) of the shipped encoder + decoder,
  against predicting every masked patch with the image's mean colour; one picture per
  benchmark (input / masked input / output).
- **Probe**: an MLP regresses the expert's action from frozen features of one frame — every
  final patch token, flattened, which is what the agents' aggregation layer reads; R² on
  held-out demos, for the pretrained encoder and for the same architecture randomly
  initialised. The probe trains on the pretraining demos' frames with their actions
  (actions never entered pretraining).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import CATALOGUE
from cortexmt.policies.encoders import WEIGHTS_DIR, get_encoder_spec, make_encoder
from cortexmt.policies.encoders.mae import MAEConfig, MaskedAutoencoder
from cortexmt.policies.encoders.pretrain import ENCODER, known_task_names, split_demos
from cortexmt.provenance import git_commit

#: Every how many steps a held-out frame is taken (reconstruction and probe test).
EVAL_STRIDE = 5
#: Every how many steps a pretraining-demo frame becomes a probe training sample.
PROBE_TRAIN_STRIDE = 4


def load_mae(weights_dir: Path = WEIGHTS_DIR) -> MaskedAutoencoder:
    from safetensors.torch import load_file

    spec = get_encoder_spec(ENCODER)
    model = MaskedAutoencoder(MAEConfig(encoder=spec.config))
    model.encoder.load_state_dict(load_file(weights_dir / f"{ENCODER}.safetensors"))
    decoder = load_file(weights_dir / f"{ENCODER}-decoder.safetensors")
    missing, unexpected = model.load_state_dict(decoder, strict=False)
    if unexpected or any(not key.startswith("encoder.") for key in missing):
        raise ValueError(f"decoder file does not match: missing {missing}, unexpected {unexpected}")
    return model.eval()


def sample_frames(episodes, stride: int):
    """Frames at steps 0, stride, ... with the action taken there (the last frame has none)."""
    frames, actions = [], []
    for episode in episodes:
        steps = np.arange(0, len(episode["actions"]), stride)
        frames.append(episode["frames"][steps])
        actions.append(episode["actions"][steps])
    return np.concatenate(frames), np.concatenate(actions)


def gather(image_size: int):
    """Per known task: probe training frames/actions and held-out frames/actions."""
    data = {}
    for task in known_task_names():
        train, held_out = split_demos(task, image_size)
        data[task] = (
            sample_frames(train, PROBE_TRAIN_STRIDE),
            sample_frames(held_out, EVAL_STRIDE),
        )
    return data


# --- reconstruction -------------------------------------------------------------------


@torch.no_grad()
def reconstruct(model: MaskedAutoencoder, frames: np.ndarray, seed: int = 0):
    """(masks, output images in 0-1, model MSE per image, mean-colour MSE per image)."""
    preprocessing = get_encoder_spec(ENCODER).preprocessing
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


def reconstruction_picture(model, frames_by_task: dict[str, np.ndarray], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(frames_by_task)
    figure, axes = plt.subplots(len(tasks), 3, figsize=(6, 2 * len(tasks)), dpi=100, squeeze=False)
    for row, task in enumerate(tasks):
        frame = frames_by_task[task][None]
        masks, output, _, _ = reconstruct(model, frame, seed=row)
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


def features(encoder, frames: np.ndarray, batch: int = 256) -> torch.Tensor:
    return torch.cat([out.patches.flatten(1) for _, out in encoder.encode_dataset(frames, batch)])


def probe_r2(
    train_x, train_y, train_mask, test_x, test_y, test_mask, test_task, seed=0, epochs: int = 30
) -> dict[int, float]:
    """Per task id: R² of an MLP probe over the task's real action dims."""
    torch.manual_seed(seed)
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6
    net = torch.nn.Sequential(
        torch.nn.Linear(train_x.shape[1], 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, train_y.shape[1]),
    )
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-4)
    x, generator = (train_x - mean) / std, torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for index in torch.randperm(len(x), generator=generator).split(256):
            error = (net(x[index]) - train_y[index]).pow(2) * train_mask[index]
            loss = error.sum() / train_mask[index].sum()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
    with torch.no_grad():
        predicted = net((test_x - mean) / std)
    scores = {}
    for task in test_task.unique().tolist():
        rows = test_task == task
        dims = test_mask[rows][0].bool()
        truth, guess = test_y[rows][:, dims], predicted[rows][:, dims]
        residual = (truth - guess).pow(2).sum()
        total = (truth - truth.mean(0)).pow(2).sum()
        scores[task] = float(1 - residual / total)
    return scores


def run_probe(data, encoder) -> dict[str, float]:
    parts = {"train": ([], [], [], []), "test": ([], [], [], [])}
    for task_id, task in enumerate(data):
        mask = np.asarray(CATALOGUE.get(task).action_mask, dtype=np.float32)
        for split, (frames, actions) in zip(parts, data[task], strict=True):
            xs, ys, masks, ids = parts[split]
            xs.append(features(encoder, frames))
            ys.append(torch.from_numpy(actions).float())
            masks.append(torch.from_numpy(np.tile(mask, (len(frames), 1))))
            ids.append(torch.full((len(frames),), task_id))
    train = [torch.cat(p) for p in parts["train"]]
    test = [torch.cat(p) for p in parts["test"]]
    scores = probe_r2(train[0], train[1], train[2], test[0], test[1], test[2], test[3])
    names = list(data)
    return {names[task_id]: round(score, 4) for task_id, score in scores.items()}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="cortexmt-evaluate-encoder",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--weights-dir", type=Path, default=WEIGHTS_DIR)
    parser.add_argument("--pictures", type=Path, default=Path("docs/encoder"))
    parser.add_argument("--out", type=Path, default=WEIGHTS_DIR / f"{ENCODER}-eval.json")
    args = parser.parse_args(argv)
    spec = get_encoder_spec(ENCODER)
    data = gather(spec.config.image_size)
    model = load_mae(args.weights_dir)
    report: dict = {
        "encoder": ENCODER,
        "commit": git_commit(),
        "command": shlex.join(
            ["cortexmt-evaluate-encoder", *(sys.argv[1:] if argv is None else argv)]
        ),
        "reconstruction": {},
        "probe_r2": {},
    }
    totals = {"model": [], "mean_colour": []}
    for benchmark in ("adroit", "dmc", "metaworld"):
        tasks = [t for t in data if CATALOGUE.get(t).benchmark == benchmark]
        model_mse, colour_mse = [], []
        for task in tasks:
            _, _, ours, colour = reconstruct(model, data[task][1][0])
            model_mse.append(ours)
            colour_mse.append(colour)
        ours, colour = torch.cat(model_mse).mean().item(), torch.cat(colour_mse).mean().item()
        totals["model"] += model_mse
        totals["mean_colour"] += colour_mse
        report["reconstruction"][benchmark] = {
            "frames": sum(len(m) for m in model_mse),
            "model_mse": round(ours, 6),
            "mean_colour_mse": round(colour, 6),
            "ratio": round(ours / colour, 4),
        }
        middle = {t: data[t][1][0][len(data[t][1][0]) // 2] for t in tasks}
        reconstruction_picture(model, middle, args.pictures / f"reconstruction-{benchmark}.png")
    ours = torch.cat(totals["model"]).mean().item()
    colour = torch.cat(totals["mean_colour"]).mean().item()
    report["reconstruction"]["all"] = {
        "model_mse": round(ours, 6),
        "mean_colour_mse": round(colour, 6),
        "ratio": round(ours / colour, 4),
    }
    for label, pretrained in (("pretrained", True), ("random_init", False)):
        encoder = make_encoder(
            ENCODER, args.weights_dir / f"{ENCODER}.safetensors", pretrained=pretrained
        )
        per_task = run_probe(data, encoder)
        report["probe_r2"][label] = {
            "mean": round(float(np.mean(list(per_task.values()))), 4),
            "per_task": per_task,
        }
    write_atomically(
        args.out, lambda tmp: Path(tmp).write_text(json.dumps(report, indent=2) + "\n")
    )
    print(json.dumps({k: report[k] for k in ("reconstruction",)}, indent=2))
    print({label: v["mean"] for label, v in report["probe_r2"].items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
