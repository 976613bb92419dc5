"""Which samples a training step sees, and which distinct frames they need.

Samples are 3-frame windows of :class:`~cortexmt.datasets.DemoWindows`. Neighbours share
two of their three frames, so a batch of ``chunk`` consecutive samples needs far fewer
frame passes than ``3 x batch`` where frames are encoded; on cached features sharing buys
nothing and ``chunk = 1`` gives i.i.d. samples.
"""

from __future__ import annotations

import numpy as np
import torch

from cortexmt.policies.imitation.checks import TASK_WEIGHTINGS


class ChunkSampler:
    """Batches of ``chunk`` consecutive samples of one episode, from random starts; with
    ``task_positions`` and a ``weighting`` other than ``length``, a start's task is drawn
    with that weight and the start uniformly within its task."""

    def __init__(
        self,
        windows: np.ndarray,
        chunk: int,
        task_positions: np.ndarray | None = None,
        weighting: str = "length",
    ) -> None:
        if weighting not in TASK_WEIGHTINGS:
            raise ValueError(f"weighting must be one of {TASK_WEIGHTINGS}, got {weighting!r}")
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
            if task_positions is None:
                raise ValueError(f"weighting {weighting!r} needs the samples' task positions")
            self.probabilities = start_probabilities(task_positions[self.starts], weighting)

    def batch(self, batch_size: int, generator: np.random.Generator) -> np.ndarray:
        starts = generator.choice(self.starts, size=batch_size // self.chunk, p=self.probabilities)
        return (starts[:, None] + np.arange(self.chunk)[None, :]).reshape(-1)


def start_probabilities(task_of_start: np.ndarray, weighting: str) -> np.ndarray:
    """Each start's probability when tasks are weighted ``sqrt`` or ``uniform``."""
    counts = np.bincount(task_of_start).astype(float)
    task_weight = np.sqrt(counts) if weighting == "sqrt" else (counts > 0).astype(float)
    probabilities = task_weight[task_of_start] / counts[task_of_start]
    return probabilities / probabilities.sum()


def distinct_frames(windows: np.ndarray) -> tuple[np.ndarray, torch.Tensor, torch.Tensor]:
    """For the windows ``(B, 3)`` of a batch: the distinct frame rows, each window's positions
    among them ``(B, 3)``, and for each distinct frame a sample it belongs to (all of a
    frame's samples share its episode, hence its task)."""
    distinct, inverse = np.unique(windows, return_inverse=True)
    inverse = torch.from_numpy(inverse.reshape(windows.shape))
    owner = torch.empty(len(distinct), dtype=torch.long)
    owner[inverse.reshape(-1)] = torch.arange(len(windows)).repeat_interleave(windows.shape[1])
    return distinct, inverse, owner
