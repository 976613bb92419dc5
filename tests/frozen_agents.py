"""Tiny frozen-encoder agents and demonstrations for the tests of the imitation layer and of
the agents built on it (nothing here reads a dataset or a shipped weight)."""

from __future__ import annotations

import numpy as np

from cortexmt.policies.encoders import ViTConfig

SMALL = ViTConfig(image_size=32, patch_size=16, width=32, depth=2, heads=2)
TASKS = ("dmc-reacher-easy", "metaworld-hammer")


def fake_episode(seed, steps):
    rng = np.random.default_rng(seed)
    return {
        "frames": rng.integers(0, 256, (steps + 1, 32, 32, 3), dtype=np.uint8),
        "proprio": rng.normal(size=(steps + 1, 30)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (steps, 30)).astype(np.float32),
        "rewards": np.zeros(steps),
        "success": np.zeros(steps + 1, bool),
        "seed": np.asarray(seed),
    }


def encoders_task(task):
    from cortexmt.catalogue import get_task

    return get_task(task).name


def config(**overrides):
    from cortexmt.policies.adapters.configuration_adapters import AdaptersTrainConfig

    values = dict(tasks=TASKS, epochs=2, batch_size=8, chunk=4, steps_per_epoch=3)
    return AdaptersTrainConfig(**{**values, **overrides})
