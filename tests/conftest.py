"""Shared fixtures: small images keep every simulator test fast."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from frozen_agents import SMALL, TASKS, encoders_task, fake_episode

import cortexmt
from cortexmt.policies import encoders
from cortexmt.policies.encoders import EncoderSpec, Preprocessing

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


@pytest.fixture
def small_encoder(monkeypatch):
    """A 2-block ViT on 32 px images, registered as ``small-test`` for the test."""
    spec = EncoderSpec("small-test", SMALL, Preprocessing(None, 32), "safetensors", None, "test")
    monkeypatch.setitem(encoders.ENCODERS, spec.name, spec)
    return encoders.make_encoder("small-test", pretrained=False)


@pytest.fixture
def data(monkeypatch):
    """DemoWindows over two tasks of two random episodes each (no dataset on disk)."""
    import cortexmt.datasets as datasets

    episodes = {
        task: [fake_episode(10 * i + j, 12 + j) for j in range(2)] for i, task in enumerate(TASKS)
    }
    monkeypatch.setattr(
        datasets, "load_episodes", lambda task, size=96, home=None: episodes[encoders_task(task)]
    )
    return datasets.DemoWindows(TASKS, demos=2)
