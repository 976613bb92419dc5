"""The ``adapters`` agent: the trained policy behind the harness's :class:`Agent` interface.

Each step encodes only the newest frame (:class:`~cortexmt.policies.frame_history.FrameHistory`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cortexmt.agents import Agent, TaskInfo
from cortexmt.catalogue import FRAME_STACK
from cortexmt.policies.adapters.checkpoint import load_policy
from cortexmt.policies.frame_history import FrameHistory

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
DEFAULT_CHECKPOINT = WEIGHTS_DIR / "adapters-cpu.safetensors"


class AdaptersAgent(Agent):
    needs_pixels = True

    def __init__(self, checkpoint: str | None = None) -> None:
        path = Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT
        if not path.exists():
            raise FileNotFoundError(
                f"no adapters checkpoint at {path}; train one with `cortexmt-train` "
                "or pass --checkpoint"
            )
        self.path = path
        self.policy, self.metadata = load_policy(path, kind="adapters")
        #: Embeddings found by few-shot adaptation, by task name.
        self.adapted: dict[str, torch.Tensor] = {}
        self._embedding: torch.Tensor | None = None
        self._history = FrameHistory()

    def config(self) -> dict[str, Any]:
        return {"checkpoint": str(self.path), **self.policy.config.to_dict()}

    def task_embedding(self, task: TaskInfo) -> torch.Tensor:
        if task.name in self.adapted:
            return self.adapted[task.name]
        if task.known_index is None:
            raise ValueError(
                f"{task.name} is an unseen task: the agent needs an embedding adapted from "
                "its demonstrations first"
            )
        return self.policy.task_embedding.weight[task.known_index].detach()

    def reset(
        self, task: TaskInfo, seeds: Sequence[int], simulators: Sequence[Any] | None = None
    ) -> None:
        self._embedding = self.task_embedding(task).expand(len(seeds), -1)
        self._history.reset()

    @torch.no_grad()
    def act(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        pixels = observations["pixels"]
        batch = len(pixels)
        reps = torch.cat(self._history.update(pixels, self._represent))  # row i*batch + b
        windows = torch.arange(FRAME_STACK)[None, :] * batch + torch.arange(batch)[:, None]
        proprio = torch.from_numpy(np.asarray(observations["proprio"], dtype=np.float32))
        actions = self.policy.act_from_representations(reps, windows, proprio, self._embedding)
        return actions.clamp(-1.0, 1.0).numpy()

    def _represent(self, frames: np.ndarray) -> torch.Tensor:
        images = self.policy.encoder.preprocessing(torch.from_numpy(np.ascontiguousarray(frames)))
        return self.policy.represent(images, self._embedding)
