"""The ``expert`` agent: the privileged per-task experts that make the demonstrations.

It reads simulator state, so its scores are upper bounds, never leaderboard entries.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from cortexmt.agents import Agent, TaskInfo
from cortexmt.catalogue import ACTION_SIZE
from cortexmt.envs.experts import make_expert


class ExpertAgent(Agent):
    needs_pixels = False
    privileged = True

    def __init__(self, checkpoint: str | None = None) -> None:
        if checkpoint is not None:
            raise ValueError("the expert agent ships its own weights; it takes no checkpoint")
        self._experts: list = []
        self._simulators: Sequence[Any] = ()
        self._action_dim = 0

    def reset(
        self, task: TaskInfo, seeds: Sequence[int], simulators: Sequence[Any] | None = None
    ) -> None:
        if simulators is None:
            raise ValueError("the expert agent is privileged: reset needs the simulators")
        self._simulators = simulators
        self._experts = [make_expert(task.name) for _ in simulators]
        for expert in self._experts:
            expert.reset()
        self._action_dim = task.spec.action_dim

    def act(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        actions = np.zeros((len(self._experts), ACTION_SIZE), dtype=np.float32)
        for row, (expert, simulator) in enumerate(
            zip(self._experts, self._simulators, strict=True)
        ):
            actions[row, : self._action_dim] = np.clip(expert.act(simulator), -1.0, 1.0)
        return actions
