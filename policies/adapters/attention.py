"""Where the adapters agent's encoder looks: the last ViT block's attention.

The paper's maps (its Figures 4 and 7) are the last block's attention weights, summed over
heads and over query tokens: how much each patch is attended to. timm's blocks do not
return their weights (the fused kernel never forms them), so they are recomputed here from
the block's own layers on the tokens that enter it: a forward pre-hook on the last block
catches those tokens while :meth:`AdaptersPolicy.encode` runs, middle adapters included,
and :func:`block_attention` repeats the block's norm, ``qkv`` projection and softmax.
Nothing in timm is changed; the tests check that the weights give back the block's output.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cortexmt.catalogue import CATALOGUE, ObservationConfig, TaskSpec
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy


def block_attention(block, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Softmax attention weights ``(F, heads, N, N)`` (rows: queries, summing to 1) of a timm
    ``Block`` on the ``tokens`` ``(F, N, width)`` entering it, and its values
    ``(F, heads, N, head_dim)``."""
    attention = block.attn
    if getattr(attention, "gate", None) is not None:
        raise ValueError("gated attention is not supported: its weights are not the block's mix")
    x = block.norm1(tokens)
    frames, count, _ = x.shape
    qkv = attention.qkv(x).reshape(frames, count, 3, attention.num_heads, attention.head_dim)
    q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)
    q, k = attention.q_norm(q), attention.k_norm(k)
    weights = ((q * attention.scale) @ k.transpose(-2, -1)).softmax(dim=-1)
    return weights, v


@torch.no_grad()
def tokens_entering_last_block(
    policy: AdaptersPolicy, images: torch.Tensor, embedding: torch.Tensor, adapted: bool = True
) -> torch.Tensor:
    """The tokens ``(F, N, width)`` entering the last block for preprocessed ``images``
    ``(F, 3, S, S)``, each frame with its task embedding ``(F, d_e)``: once every middle
    adapter before it has acted, or (``adapted=False``) through the frozen encoder alone."""
    entering: list[torch.Tensor] = []
    hook = policy.encoder.blocks[-1].register_forward_pre_hook(
        lambda module, args: entering.append(args[0])
    )
    try:
        if adapted:
            policy.encode(images, embedding)
        else:
            policy.encoder(images)
    finally:
        hook.remove()
    return entering[0]


def last_block_attention(
    policy: AdaptersPolicy, images: torch.Tensor, embedding: torch.Tensor
) -> torch.Tensor:
    """The last block's attention weights ``(F, heads, N, N)`` with the middle adapters."""
    tokens = tokens_entering_last_block(policy, images, embedding)
    with torch.no_grad():
        return block_attention(policy.encoder.blocks[-1], tokens)[0]


def patch_mass(policy: AdaptersPolicy, weights: torch.Tensor) -> np.ndarray:
    """``(F, grid, grid)``: the attention each patch receives, summed over heads and query
    tokens (the CLS token's own share, which no pixel carries, left out)."""
    prefix = policy.encoder.vit.num_prefix_tokens
    grid = policy.encoder.config.grid
    received = weights.sum(dim=(1, 2))[:, prefix:]  # (F, keys)
    return received.reshape(-1, grid, grid).double().numpy()


def frame_attention(
    policy: AdaptersPolicy, frames: np.ndarray, task_index: int, batch: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """For uint8 ``frames`` ``(F, H, W, 3)`` of the known task ``task_index`` (its learned
    embedding): the ``(F, grid, grid)`` patch mass, and ``(F,)`` how far the middle
    adapters moved the last block's input (``|t - t_frozen| / |t_frozen|``; 0 without
    them), which says how different a checkpoint's map can be from the frozen encoder's."""
    embedding = policy.task_embedding.weight[task_index].detach()
    maps, shifts = [], []
    for start in range(0, len(frames), batch):
        chunk = torch.from_numpy(np.ascontiguousarray(frames[start : start + batch]))
        images = policy.encoder.preprocessing(chunk)
        e = embedding.expand(len(chunk), -1)
        tokens = tokens_entering_last_block(policy, images, e)
        frozen = tokens_entering_last_block(policy, images, e, adapted=False)
        shifts.append((tokens - frozen).flatten(1).norm(dim=1) / frozen.flatten(1).norm(dim=1))
        with torch.no_grad():
            maps.append(patch_mass(policy, block_attention(policy.encoder.blocks[-1], tokens)[0]))
    return np.concatenate(maps), torch.cat(shifts).double().numpy()


def observation_of(policy: AdaptersPolicy) -> ObservationConfig:
    """The scale at which frames reach the encoder unchanged: rendered at its resize, cropped
    to its input (so a mask pixel is an input pixel)."""
    crop = policy.encoder.preprocessing.crop
    resize = policy.encoder.preprocessing.resize
    return ObservationConfig(crop, resize if resize is not None and resize > crop else None)


def attention_report(
    models: Sequence[tuple[str, AdaptersPolicy, Path, str]],
    specs: Sequence[TaskSpec],
    episodes: int,
    steps: Sequence[int] | None,
    out: Path,
) -> tuple[dict[str, Any], str]:
    """For each task, the checkpoints' attention on held-out frames drawn to
    ``out/<task>.png`` (a row per checkpoint, the first episode's frames), and the share of
    their attention mass on the task's objects over every frame: returned as a record and
    a markdown table. ``models``: (label, policy, path, file SHA-256) each."""
    from cortexmt.envs.experts import make_expert
    from cortexmt.viz import VizError
    from cortexmt.viz.figures import AttentionRow, attention_figure
    from cortexmt.viz.frames import held_out_frames, task_objects
    from cortexmt.viz.measures import area_share, mass_share, mean_and_error

    scales = {observation_of(policy) for _, policy, _, _ in models}
    if len(scales) > 1:
        raise VizError(
            f"the checkpoints read frames at different scales ({sorted(map(str, scales))})"
        )
    (observation,) = scales
    report: dict[str, Any] = {"split": "val", "episodes": episodes, "tasks": {}}
    lines = [
        "| task | checkpoint | attention mass on the task's objects | objects' share of the "
        "pixels | ratio | minus the first row (paired) | last block's input moved by the "
        "middle adapters |",
        "|---|---|---|---|---|---|---|",
    ]
    for spec in specs:  # every refusal before any episode is played
        if spec.setting != "known":
            raise VizError(f"{spec.name} is an unseen task: attention needs a learned embedding")
        task_objects(spec.name)
    for spec in specs:
        objects = task_objects(spec.name)
        held = held_out_frames(spec.name, episodes, steps, observation, make_expert, progress=True)
        shown = [h for h in held if h.seed == held[0].seed]  # the first episode's frames
        frames = np.stack([h.frame for h in held])
        seeds = sorted({h.seed for h in held})
        area = mean_and_error([[area_share(h.mask) for h in held if h.seed == s] for s in seeds])
        entry: dict[str, Any] = {
            "objects": asdict(objects),
            "frames": [[h.seed, h.step] for h in held],
            "seeds": seeds,
            "area_share": area[0],
            "models": {},
        }
        rows, first = [], None
        for label, policy, path, sha256 in models:
            maps, shifts = frame_attention(policy, frames, CATALOGUE.index(spec.name))
            shares = [mass_share(m, h.mask) for m, h in zip(maps, held, strict=True)]
            by_seed = [[v for v, h in zip(shares, held, strict=True) if h.seed == s] for s in seeds]
            share, error = mean_and_error(by_seed)
            if first is None:
                first, difference = by_seed, None
            else:
                difference = mean_and_error(
                    [list(np.subtract(a, b)) for a, b in zip(by_seed, first, strict=True)]
                )
            entry["models"][label] = {
                "checkpoint": {"path": str(path), "sha256": sha256},
                "mass_share": share,
                "standard_error": error,
                "per_frame": shares,
                "minus_first": difference,
                "adapter_shift": float(shifts.mean()),
            }
            rows.append(AttentionRow(f"{label}\nmass on objects {share:.2f}", maps[: len(shown)]))
            paired = "" if difference is None else _plus_minus(*difference, "+.1e", ".1e")
            lines.append(
                f"| {spec.name} | {label} | {_plus_minus(share, error)} | {area[0]:.3f} | "
                f"{share / area[0]:.2f}x | {paired} | {100 * shifts.mean():.2f} % |"
            )
        report["tasks"][spec.name] = entry
        title = (
            f"{spec.name}: last-block attention on held-out frames (expert, validation "
            f"seed {seeds[0]}); objects: {objects.why}"
        )
        attention_figure(title, shown, rows, out / f"{spec.name}.png")
    notes = (
        f"\nShare of the last ViT block's attention (summed over heads and query tokens, the CLS "
        f"key left out) on the pixels of the task's objects, mean over {episodes} held-out "
        "episodes' frames ± the standard error over episodes; uniform attention would give "
        "the objects' share of the pixels. The last column is |t - t_frozen| / |t_frozen| for "
        "the tokens entering the last block, with the checkpoint's middle adapters and through "
        "the frozen encoder alone.\n"
    )
    return report, "\n".join(lines) + "\n" + notes


def _plus_minus(value: float, error: float | None, form: str = ".3f", error_form=".3f") -> str:
    """``value ± error`` (a single episode has no error: the value alone)."""
    return f"{value:{form}}" + ("" if error is None else f" ± {error:{error_form}}")
