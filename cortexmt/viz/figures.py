"""The drawing behind ``cortexmt-viz``: matplotlib loaded and saved as the leaderboard's
charts are (:func:`cortexmt.leaderboard_charts._pyplot`, ``_save``: Agg, atomic PNGs)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cortexmt.leaderboard_charts import _pyplot, _save
from cortexmt.viz.frames import HeldOutFrame
from cortexmt.viz.measures import normalise, upsample


@dataclass
class AttentionRow:
    label: str
    #: ``(F, grid, grid)`` patch mass of the frames shown.
    maps: np.ndarray


def _bare(axis) -> None:
    axis.set_xticks([])
    axis.set_yticks([])


def attention_figure(
    title: str, frames: Sequence[HeldOutFrame], rows: Sequence[AttentionRow], path: Path
) -> None:
    """A row of frames with their object masks, then a row per model: each frame with its
    attention overlaid (normalised to [0, 1], bilinear over the pixels) and the patch map
    itself as a heat map."""
    plt = _pyplot()
    columns = 2 * len(frames)
    figure, axes = plt.subplots(
        1 + len(rows), columns, figsize=(1.45 * columns, 1.6 * (1 + len(rows))), squeeze=False
    )
    for j, held in enumerate(frames):
        size = held.frame.shape[0]
        left, right = axes[0, 2 * j], axes[0, 2 * j + 1]
        left.imshow(held.frame)
        left.set_title(f"seed {held.seed}, step {held.step}", fontsize=6)
        right.imshow(held.frame)
        right.imshow(np.ma.masked_where(~held.mask, held.mask), cmap="cool", alpha=0.7, vmin=0)
        right.set_title("task objects", fontsize=6)
        for i, row in enumerate(rows, start=1):
            attention = normalise(row.maps[j])
            axes[i, 2 * j].imshow(held.frame)
            axes[i, 2 * j].imshow(upsample(attention, size), cmap="jet", alpha=0.5, vmin=0, vmax=1)
            axes[i, 2 * j + 1].imshow(attention, cmap="jet", vmin=0, vmax=1)
    for i, row in enumerate(rows, start=1):
        axes[i, 0].set_ylabel(row.label, fontsize=6)
    axes[0, 0].set_ylabel("frame", fontsize=6)
    for axis in axes.flat:
        _bare(axis)
    figure.suptitle(title, fontsize=8)
    figure.tight_layout(pad=0.4, h_pad=0.3, w_pad=0.2)
    _save(figure, path)


def embedding_scatter(
    coords: np.ndarray,
    labels: Sequence[str],
    groups: Sequence[str],
    explained: np.ndarray,
    title: str,
    path: Path,
) -> None:
    """Task embeddings on their first two principal axes, one marker per group (the learned
    table, then each results file's searched embeddings), every point named."""
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(7.5, 6))
    markers = "os^Dv<>P*X"
    for k, group in enumerate(dict.fromkeys(groups)):
        rows = [i for i, g in enumerate(groups) if g == group]
        axis.scatter(
            coords[rows, 0], coords[rows, 1], marker=markers[k % len(markers)], label=group
        )
        for i in rows:
            axis.annotate(
                labels[i], coords[i], fontsize=6, xytext=(3, 2), textcoords="offset points"
            )
    axis.set_xlabel(f"PC 1 ({100 * explained[0]:.0f} % of variance)")
    axis.set_ylabel(f"PC 2 ({100 * explained[1]:.0f} % of variance)")
    axis.set_title(title, fontsize=9)
    axis.legend(fontsize=7)
    axis.grid(alpha=0.3)
    figure.tight_layout()
    _save(figure, path)


def similarity_heatmap(similarity: np.ndarray, labels: Sequence[str], title: str, path: Path):
    plt = _pyplot()
    size = max(5.0, 0.19 * len(labels) + 2.0)
    figure, axis = plt.subplots(figsize=(size + 1.0, size))
    image = axis.imshow(similarity, cmap="RdBu_r", vmin=-1, vmax=1)
    ticks = np.arange(len(labels))
    axis.set_xticks(ticks, labels, rotation=90, fontsize=5)
    axis.set_yticks(ticks, labels, fontsize=5)
    figure.colorbar(image, ax=axis, fraction=0.046, pad=0.02, label="cosine similarity")
    axis.set_title(title, fontsize=9)
    figure.tight_layout()
    _save(figure, path)


@dataclass
class SheetRow:
    label: str
    frames: Sequence[np.ndarray]
    steps: Sequence[int]


def contact_sheet(rows: Sequence[SheetRow], title: str, path: Path) -> None:
    """One episode per row, frames at fixed steps left to right."""
    plt = _pyplot()
    columns = max(len(r.frames) for r in rows)
    figure, axes = plt.subplots(
        len(rows),
        columns,
        figsize=(1.3 * columns + 0.7, 1.5 * len(rows) + 0.3),
        squeeze=False,
        layout="constrained",
    )
    for i, row in enumerate(rows):
        for j in range(columns):
            axis = axes[i, j]
            _bare(axis)
            if j >= len(row.frames):
                axis.axis("off")
                continue
            axis.imshow(row.frames[j])
            axis.set_title(f"step {row.steps[j]}", fontsize=6)
        axes[i, 0].set_ylabel(row.label, fontsize=6)
    figure.suptitle(title, fontsize=8)
    _save(figure, path)
