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


#: Storage types of a cached frozen prefix (its tokens are computed in fp32 either way).
PREFIX_DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}


@torch.no_grad()
def encode_prefix_once(
    encoder: FrozenViT,
    frames: np.ndarray,
    block: int,
    dtype: str = "float32",
    batch: int = 256,
    progress: bool = True,
) -> torch.Tensor:
    """Every frame's tokens entering block ``block`` ``(N, tokens, width)``, stored as
    ``dtype``: the frozen blocks before the first adapted one never see the task, so a
    training step starts from these and runs only the adapted blocks."""
    from tqdm import tqdm

    tokens = encoder.config.num_patches + 1  # CLS first
    cache = torch.empty(len(frames), tokens, encoder.width, dtype=PREFIX_DTYPES[dtype])
    desc = f"caching the tokens entering block {block}" if progress else None
    for start in tqdm(range(0, len(frames), batch), desc=desc, disable=desc is None):
        images = encoder.preprocessing(torch.from_numpy(frames[start : start + batch]))
        cache[start : start + len(images)] = encoder.tokens_entering(images, block)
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
