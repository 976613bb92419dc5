"""Per-episode reuse of frame representations across steps, for frozen-encoder agents.

Within an episode a frame's representation depends on the frame alone (the task embedding
is fixed), so each step encodes only the newest frame and reuses the two before. The check
against the raw frames means a caller that skips steps gets a full re-encode, never stale
features.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from cortexmt.catalogue import FRAME_STACK


class FrameHistory:
    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._reps: list[torch.Tensor] = []
        self._newest: np.ndarray | None = None

    def update(
        self, pixels: np.ndarray, represent: Callable[[np.ndarray], torch.Tensor]
    ) -> list[torch.Tensor]:
        """Representations of ``pixels[:, 0..2]`` (oldest first), encoding as few as it can."""
        newest = pixels[:, -1]
        continues = (
            self._newest is not None
            and len(self._reps) == FRAME_STACK
            and np.array_equal(pixels[:, -2], self._newest)
        )
        if continues:
            self._reps = self._reps[1:] + [represent(newest)]
        else:
            self._reps = [represent(pixels[:, i]) for i in range(FRAME_STACK)]
        self._newest = newest.copy()
        return self._reps
