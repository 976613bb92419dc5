"""Training row (a) (``cortexmt-train --agent single-task-cls``): each known task's MLP on
cached CLS features of its own demonstrations, then one validation of the result.

Nothing is selected: the heads after the last epoch are the checkpoint, and the model card
says so. It runs in one process (on ``--device``, with ``--amp`` if asked): fitting small
heads on cached features takes minutes, so data-parallel training is the adapters' alone.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from cortexmt.policies.encoders import make_encoder
from cortexmt.policies.imitation.distributed import SINGLE_PROCESS, Runtime
from cortexmt.policies.imitation.features import encode_frames_once
from cortexmt.policies.imitation.objective import imitation_step
from cortexmt.policies.imitation.policy_files import save_policy
from cortexmt.policies.imitation.training import run_log, score_on_validation_seeds, tasks_mean
from cortexmt.policies.single_task.configuration_single_task import (
    SingleTaskConfig,
    SingleTaskTrainConfig,
)
from cortexmt.policies.single_task.modeling_single_task import SingleTaskPolicies, task_key
from cortexmt.provenance import git_commit
from cortexmt.runfolder import peak_rss_gb


def train_single_task(
    policies: SingleTaskPolicies,
    data,
    config: SingleTaskTrainConfig,
    progress: bool = True,
    feature_store: Path | None = None,
    runtime: Runtime = SINGLE_PROCESS,
) -> dict[str, float]:
    """Fits every head on its task's samples; returns each task's final training loss.

    ``data`` is a :class:`~cortexmt.datasets.DemoWindows` over ``policies.config.tasks``
    (task positions are positions in that tuple); ``runtime``: device and precision (one
    process).
    """
    if runtime.world_size > 1:
        raise ValueError("single-task heads train in one process")
    policies.to(runtime.device)
    features = encode_frames_once(
        policies.encoder, data.frames, patches=False, progress=progress, store=feature_store
    ).cls.to(runtime.device)
    scaler = runtime.grad_scaler()
    losses = {}
    for position, task in enumerate(policies.config.tasks):
        rows = np.flatnonzero(data.task_positions == position)
        head = policies.heads[task_key(task)]
        optimiser = torch.optim.Adam(head.parameters(), lr=config.lr)
        generator = np.random.default_rng([config.seed, position])
        policies.train()
        for _ in range(config.epochs):
            for batch in np.array_split(
                generator.permutation(rows), max(1, len(rows) // config.batch_size)
            ):
                proprio = torch.from_numpy(data.proprio[batch]).float().to(runtime.device)
                with runtime.autocast():
                    predicted = policies.act(task, features[data.windows[batch]], proprio)
                loss = imitation_step(optimiser, predicted, data, batch, scaler=scaler)
        losses[task] = loss
        if progress:
            print(f"{task}: final batch loss {losses[task]:.4f}", flush=True)
    return losses


def build_single_task(tasks, encoder, seed: int = 0) -> SingleTaskPolicies:
    """The heads' initial weights are the training seed's draw, as the adapters' are: runs
    of one recipe on other seeds start from other weights, not only other batch orders."""
    torch.manual_seed(seed)
    return SingleTaskPolicies(SingleTaskConfig(encoder=encoder.name, tasks=tuple(tasks)), encoder)


def run_single_task(
    config: SingleTaskTrainConfig,
    data,
    workdir: Path,
    progress: bool = True,
    encoder=None,
    feature_store: Path | None = None,
    runtime: Runtime = SINGLE_PROCESS,
) -> Path:
    """Trains the heads, saves them as ``best.safetensors`` (the only candidate), scores
    them on validation seeds and logs the run; returns the checkpoint."""
    workdir.mkdir(parents=True, exist_ok=True)
    policies = build_single_task(config.tasks, encoder or make_encoder(config.encoder), config.seed)
    start = time.perf_counter()
    losses = train_single_task(policies, data, config, progress, feature_store, runtime)
    path = save_policy(
        workdir / "best.safetensors",
        policies.eval(),
        {
            "epoch": config.epochs,
            "demos": data.demo_counts,
            "train": asdict(config),
            "commit": git_commit(),
            "final_losses": losses,
            "runtime": runtime.record(),
        },
        data.observation,
    )
    results = score_on_validation_seeds(
        "single-task-cls",
        path,
        config.tasks,
        config.val_episodes,
        workdir / "val.json",
        data.observation,
        runtime.threads,
    )
    row = {
        "epoch": config.epochs,
        "loss": round(float(np.mean(list(losses.values()))), 6),
        "seconds": round(time.perf_counter() - start, 1),
        "peak_rss_gb": peak_rss_gb(),
        "val_tasks_avg": round(tasks_mean(results), 3),
    }
    run_log(workdir).add(row)
    print(json.dumps(row), flush=True)
    return path
