"""Shared fixtures: small images keep every simulator test fast."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import cortexmt

#: Tests render tiny frames; the benchmark's own default is 96.
TEST_IMAGE_SIZE = 32

ALL_TASKS = [spec.name for spec in cortexmt.CATALOGUE]
#: One task per benchmark, for the checks that are too slow to run on all 27.
ONE_PER_BENCHMARK = ["adroit-pen", "dmc-reacher-easy", "metaworld-drawer-open"]


def make(task: str, **kwargs) -> gym.Env:
    kwargs.setdefault("image_size", TEST_IMAGE_SIZE)
    return gym.make(cortexmt.get_task(task).env_id, **kwargs)


def rollout(env: gym.Env, seed: int, actions: np.ndarray) -> dict[str, list]:
    """Resets with ``seed``, applies ``actions``; returns everything the env gave back."""
    observation, _ = env.reset(seed=seed)
    trace = {
        "pixels": [observation.get("pixels")],
        "proprio": [observation["proprio"]],
        "reward": [],
        "success": [],
    }
    for action in actions:
        observation, reward, _, _, info = env.step(action)
        trace["pixels"].append(observation.get("pixels"))
        trace["proprio"].append(observation["proprio"])
        trace["reward"].append(reward)
        trace["success"].append(info["success"])
    return trace


@pytest.fixture
def random_actions():
    def draw(steps: int, seed: int = 0) -> np.ndarray:
        return np.random.default_rng(seed).uniform(-1, 1, (steps, cortexmt.ACTION_SIZE))

    return draw
