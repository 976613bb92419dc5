"""Writes ``adapters_regression.safetensors``: real inputs and the shipped agent's actions.

Run after shipping a new ``policies/weights/adapters-cpu.safetensors`` (and commit both):

    python tests/data/make_adapters_regression.py

The inputs are the first three observations of one known task per benchmark (rendered by
the CortexMT envs, zero actions), so the test exercises the real preprocessing path.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from safetensors.torch import save_file

import cortexmt  # noqa: F401  (registers the envs)
from cortexmt.catalogue import ACTION_SIZE, CATALOGUE
from cortexmt.policies.adapters.agent import DEFAULT_CHECKPOINT
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.imitation.policy_files import load_policy

TASKS = ("adroit-relocate", "dmc-walker-walk", "metaworld-assembly")
OUT = Path(__file__).with_name("adapters_regression.safetensors")


def observations(task: str, steps: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The stacked pixels and proprio after ``steps - 1`` zero actions (seed 0)."""
    env = gym.make(f"CortexMT/{task}-v0")
    obs, _ = env.reset(seed=0)
    for _ in range(steps - 1):
        obs, *_ = env.step(np.zeros(ACTION_SIZE, np.float32))
    env.close()
    return obs["pixels"], obs["proprio"]


def main() -> None:
    pixels, proprio = zip(*(observations(task) for task in TASKS), strict=True)
    frames = torch.from_numpy(np.stack(pixels))
    proprio = torch.from_numpy(np.stack(proprio)).float()
    rows = torch.tensor([CATALOGUE.index(task) for task in TASKS])
    policy, _ = load_policy(DEFAULT_CHECKPOINT, AdaptersPolicy)
    with torch.no_grad():
        actions = policy(frames, proprio, policy.task_embedding(rows))
    digest = hashlib.sha256(DEFAULT_CHECKPOINT.read_bytes()).hexdigest()
    tensors = {"frames": frames, "proprio": proprio, "rows": rows, "actions": actions}
    save_file(tensors, OUT, {"checkpoint_sha256": digest, "tasks": ",".join(TASKS)})
    print(f"wrote {OUT} for checkpoint {digest[:12]}")


if __name__ == "__main__":
    main()
