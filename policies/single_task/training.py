"""Training row (a): each known task's MLP on cached CLS features of its demonstrations."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from cortexmt.policies.adapters.modeling_adapters import imitation_step
from cortexmt.policies.single_task.modeling_single_task import (
    SingleTaskConfig,
    SingleTaskPolicies,
    encode_all,
)


@dataclass(frozen=True)
class SingleTaskTrainConfig:
    epochs: int = 30
    batch_size: int = 64
    lr: float = 1e-3
    seed: int = 0


def train_single_task(
    policies: SingleTaskPolicies, data, config: SingleTaskTrainConfig, progress: bool = True
) -> dict[str, float]:
    """Fits every head on its task's samples; returns each task's final training loss.

    ``data`` is a :class:`~cortexmt.datasets.DemoWindows` over ``policies.config.tasks``
    (task ids are positions in that tuple).
    """
    features = encode_all(policies.encoder, data.frames, progress=progress)
    losses = {}
    for task_id, task in enumerate(policies.config.tasks):
        rows = np.flatnonzero(data.task_ids == task_id)
        torch.manual_seed(config.seed + task_id)
        head = policies.heads[task.replace("-", "_")]
        optimiser = torch.optim.Adam(head.parameters(), lr=config.lr)
        generator = np.random.default_rng([config.seed, task_id])
        policies.train()
        for _ in range(config.epochs):
            for batch in np.array_split(
                generator.permutation(rows), max(1, len(rows) // config.batch_size)
            ):
                predicted = policies.act(
                    task,
                    features[data.windows[batch]],
                    torch.from_numpy(data.proprio[batch]).float(),
                )
                loss = imitation_step(optimiser, predicted, data, batch)
        losses[task] = loss
        if progress:
            print(f"{task}: final batch loss {losses[task]:.4f}", flush=True)
    return losses


def build_single_task(tasks, encoder) -> SingleTaskPolicies:
    torch.manual_seed(0)
    return SingleTaskPolicies(SingleTaskConfig(encoder=encoder.name, tasks=tuple(tasks)), encoder)
