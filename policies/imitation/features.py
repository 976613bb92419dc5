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

import hashlib
import json
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import FRAME_STACK
from cortexmt.policies.encoders import EncoderOutput, FrozenViT
from cortexmt.policies.imitation.checks import PREFIX_DTYPE_NAMES

log = logging.getLogger(__name__)


def frames_digest(frames: np.ndarray) -> str:
    """SHA-256 of the frames' shape and bytes: what a stored computation on them is keyed by
    (a second or two for the known tasks' frames, against minutes to encode them)."""
    digest = hashlib.sha256(repr((frames.shape, frames.dtype.str)).encode())
    digest.update(np.ascontiguousarray(frames).data)
    return digest.hexdigest()


def stored(
    store: Path | None, recipe: dict, compute: Callable[[], dict[str, torch.Tensor]]
) -> dict[str, torch.Tensor]:
    """``compute()``'s tensors, kept in ``store`` (safetensors) under a name derived from
    ``recipe``: the encoder's weights, the frames' digest and what was computed from them,
    so another run on the same frames and encoder reads the file instead of encoding every
    frame again. An unreadable file is computed again; ``store=None`` keeps nothing."""
    from safetensors import SafetensorError, safe_open
    from safetensors.torch import load_file, save_file

    if store is None:
        return compute()
    recipe_text = json.dumps(recipe, sort_keys=True)
    path = store / f"{hashlib.sha256(recipe_text.encode()).hexdigest()[:32]}.safetensors"
    if path.exists():
        try:
            with safe_open(str(path), "pt") as handle:
                if (handle.metadata() or {}).get("recipe") == recipe_text:
                    return load_file(path)
        except (SafetensorError, OSError) as error:
            log.warning("%s: unreadable stored features (%s); computing them again", path, error)
    tensors = compute()
    write_atomically(path, lambda tmp: save_file(tensors, tmp, {"recipe": recipe_text}))
    return tensors


def _keyed(store: Path | None, encoder: FrozenViT, frames: np.ndarray, outputs: str):
    """(store, recipe) for :func:`stored`; no store for an encoder without recorded weights
    (a random initialisation is not the same network twice)."""
    if store is None or not encoder.weights_sha256:
        return None, {}
    recipe = {"encoder": encoder.reference, "frames": frames_digest(frames), "outputs": outputs}
    return store, recipe


def encode_frames_once(
    encoder: FrozenViT,
    frames: np.ndarray,
    patches: bool = True,
    batch: int = 256,
    progress: bool = True,
    store: Path | None = None,
) -> EncoderOutput:
    """The frozen encoder's output for every frame (fp32; ~28 KB per frame at the cpu scale
    with ``patches``, the CLS token alone without), read from ``store`` when an earlier run
    computed it (:func:`stored`)."""
    store, recipe = _keyed(store, encoder, frames, "cls+patches" if patches else "cls")

    def compute() -> dict[str, torch.Tensor]:
        out = _encode_every_frame(encoder, frames, patches, batch, progress)
        return {"cls": out.cls} | ({"patches": out.patches} if patches else {})

    tensors = stored(store, recipe, compute)
    return EncoderOutput(cls=tensors["cls"], patches=tensors.get("patches"))


def _encode_every_frame(
    encoder: FrozenViT, frames: np.ndarray, patches: bool, batch: int, progress: bool
) -> EncoderOutput:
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


#: The torch type of each of :data:`~cortexmt.policies.imitation.checks.PREFIX_DTYPE_NAMES`.
PREFIX_DTYPES = {name: getattr(torch, name) for name in PREFIX_DTYPE_NAMES}


def encode_prefix_once(
    encoder: FrozenViT,
    frames: np.ndarray,
    block: int,
    dtype: str = "float32",
    batch: int = 256,
    progress: bool = True,
    store: Path | None = None,
) -> torch.Tensor:
    """Every frame's tokens entering block ``block`` ``(N, tokens, width)``, stored as
    ``dtype``: the frozen blocks before the first adapted one never see the task, so a
    training step starts from these and runs only the adapted blocks. Read from ``store``
    when an earlier run computed them (:func:`stored`)."""
    store, recipe = _keyed(store, encoder, frames, f"tokens entering block {block} as {dtype}")

    def compute() -> dict[str, torch.Tensor]:
        return {"tokens": _prefix_of_every_frame(encoder, frames, block, dtype, batch, progress)}

    return stored(store, recipe, compute)["tokens"]


@torch.no_grad()
def _prefix_of_every_frame(
    encoder: FrozenViT, frames: np.ndarray, block: int, dtype: str, batch: int, progress: bool
) -> torch.Tensor:
    from tqdm import tqdm

    tokens = encoder.config.num_patches + 1  # CLS first
    cache = torch.empty(len(frames), tokens, encoder.width, dtype=PREFIX_DTYPES[dtype])
    desc = f"caching the tokens entering block {block}" if progress else None
    for start in tqdm(range(0, len(frames), batch), desc=desc, disable=desc is None):
        chunk = torch.from_numpy(frames[start : start + batch]).to(encoder.device)
        images = encoder.preprocessing(chunk)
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
