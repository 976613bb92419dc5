"""The ``random`` agent: uniform actions in [-1, 1], a floor for every score."""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from cortexmt.agents import Agent, TaskInfo
from cortexmt.catalogue import ACTION_SIZE


class RandomAgent(Agent):
    needs_pixels = False

    def __init__(self, checkpoint: str | None = None, seed: int = 0) -> None:
        if checkpoint is not None:
            raise ValueError("the random agent takes no checkpoint")
        self.seed = seed
        self._generators: list[np.random.Generator] = []

    def reset(
        self, task: TaskInfo, seeds: Sequence[int], simulators: Sequence[Any] | None = None
    ) -> None:
        # One generator per episode, keyed by task and reset seed: an episode's actions do
        # not depend on how the harness batches episodes.
        task_key = zlib.crc32(task.name.encode())
        self._generators = [np.random.default_rng([self.seed, task_key, s]) for s in seeds]

    def act(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        return np.stack([g.uniform(-1.0, 1.0, ACTION_SIZE) for g in self._generators]).astype(
            np.float32
        )

    def config(self) -> dict[str, Any]:
        return {"seed": self.seed}


class PixelRandomAgent(RandomAgent):
    """``random-pixels``: the same actions, but the harness renders pixels for it, as for
    any visual agent; it measures what pixels cost an evaluation."""

    needs_pixels = True
