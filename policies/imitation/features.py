"""Frozen-encoder outputs computed once, in training and in an episode.

Training: while nothing task-dependent changes the tokens (no middle adapter, or all at the
identity), the encoder's output for a frame is fixed, so a whole dataset is encoded once
(:func:`encode_frames_once`) and steps read the cache.

Evaluation: within an episode a frame's representation depends on the frame alone (the task
embedding is fixed), so each step encodes only the newest frame and reuses the two before
(:class:`FrameHistory`). The check against the raw frames means a caller that skips steps
gets a full re-encode, never stale features.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from cortexmt.catalogue import FRAME_STACK
from cortexmt.policies.encoders import EncoderOutput, FrozenViT


def encode_frames_once(
    encoder: FrozenViT,
    frames: np.ndarray,
    patches: bool = True,
    batch: int = 256,
    progress: bool = True,
) -> EncoderOutput:
    """The frozen encoder's output for every frame (fp32; ~28 KB per frame at the cpu scale
    with ``patches``, the CLS token alone without)."""
    width = encoder.width
    cache = EncoderOutput(
        cls=torch.empty(len(frames), width),
        patches=torch.empty(len(frames), encoder.config.num_patches, width) if patches else None,
    )
    desc = "caching encoder outputs" if progress else None
    for start, out in encoder.encode_dataset(frames, batch, desc):
        cache.cls[start : start + len(out.cls)] = out.cls
        if patches:
            cache.patches[start : start + len(out.cls)] = out.patches
    return cache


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
