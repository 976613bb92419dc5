"""A tanh-squashed MLP policy stored as safetensors and run with numpy (no torch, no pickle)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load_file, save_file

from cortexmt.atomic import write_atomically


class SquashedMLP:
    """``tanh(W_n relu(... relu(W_1 x + b_1)) + b_n)``: a deterministic SAC actor."""

    def __init__(self, weights: list[tuple[np.ndarray, np.ndarray]], card: Mapping[str, Any]):
        if not weights:
            raise ValueError("an MLP needs at least one layer")
        for (w, _), (w_next, _) in zip(weights, weights[1:], strict=False):
            if w.shape[0] != w_next.shape[1]:
                raise ValueError(f"layer shapes do not chain: {w.shape} then {w_next.shape}")
        self.weights = weights
        self.card = dict(card)

    @property
    def input_size(self) -> int:
        return self.weights[0][0].shape[1]

    @property
    def output_size(self) -> int:
        return self.weights[-1][0].shape[0]

    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        hidden = np.asarray(inputs, dtype=np.float32)
        if hidden.shape[-1] != self.input_size:
            raise ValueError(f"expected inputs of size {self.input_size}, got {hidden.shape}")
        for w, b in self.weights[:-1]:
            hidden = np.maximum(hidden @ w.T + b, 0.0)
        w, b = self.weights[-1]
        return np.tanh(hidden @ w.T + b)

    def save(self, path: str | Path) -> None:
        """Writes atomically; the card (training record) goes in the file's metadata."""
        tensors = {}
        for i, (w, b) in enumerate(self.weights):
            tensors[f"layers.{i}.weight"] = np.ascontiguousarray(w, dtype=np.float32)
            tensors[f"layers.{i}.bias"] = np.ascontiguousarray(b, dtype=np.float32)
        metadata = {"card": json.dumps(self.card, sort_keys=True)}
        write_atomically(path, lambda temporary: save_file(tensors, temporary, metadata=metadata))

    @classmethod
    def load(cls, path: str | Path) -> SquashedMLP:
        try:
            tensors = load_file(str(path))
            with safe_open(str(path), framework="numpy") as handle:
                metadata = handle.metadata() or {}
        except (SafetensorError, OSError) as error:
            raise ValueError(f"cannot read expert weights {path}: {error}") from error
        count = len(tensors) // 2
        try:
            weights = [
                (tensors[f"layers.{i}.weight"], tensors[f"layers.{i}.bias"]) for i in range(count)
            ]
        except KeyError as error:
            raise ValueError(f"{path} is not a CortexMT MLP file: missing {error}") from None
        return cls(weights, json.loads(metadata.get("card", "{}")))
