"""The ``single-task-cls`` agent (row (a)): the task's own policy on frozen CLS features."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cortexmt.agents import Agent, TaskInfo
from cortexmt.policies.imitation.features import FrameHistory
from cortexmt.policies.imitation.policy_files import load_agent_checkpoint, training_record
from cortexmt.policies.single_task.modeling_single_task import SingleTaskPolicies

DEFAULT_CHECKPOINT = (
    Path(__file__).resolve().parent.parent / "weights" / "single-task-cls-cpu.safetensors"
)


class SingleTaskAgent(Agent):
    needs_pixels = True

    def __init__(self, checkpoint: str | None = None, device: str = "cpu") -> None:
        self.path, self.policy, self.metadata = load_agent_checkpoint(
            checkpoint, DEFAULT_CHECKPOINT, SingleTaskPolicies
        )
        self.device = torch.device(device)
        self.policy.to(self.device)
        self._task: str | None = None
        self._history = FrameHistory()

    def config(self) -> dict[str, Any]:
        return {
            "checkpoint": str(self.path),
            **self.policy.config.to_dict(),
            "training": training_record(self.metadata),
        }

    def reset(
        self, task: TaskInfo, seeds: Sequence[int], simulators: Sequence[Any] | None = None
    ) -> None:
        if task.name not in self.policy.config.tasks:
            raise ValueError(f"no single-task policy for {task.name} in {self.path}")
        self._task = task.name
        self._history.reset()

    @torch.no_grad()
    def act(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        reps = self._history.update(observations["pixels"], self._represent)
        proprio = np.asarray(observations["proprio"], dtype=np.float32)
        proprio = torch.from_numpy(proprio).to(self.device)
        actions = self.policy.act(self._task, torch.stack(reps, dim=1), proprio)
        return actions.clamp(-1.0, 1.0).cpu().numpy()

    def _represent(self, frames: np.ndarray) -> torch.Tensor:
        frames = torch.from_numpy(np.ascontiguousarray(frames)).to(self.device)
        return self.policy.features(frames)
