"""Few-shot adaptation: a task embedding for an unseen task, found from a few demonstrations.

``search_embedding`` optimises a zero-initialised embedding — the only tensor that changes —
so that the frozen policy imitates the demonstrations (masked MSE on the task's real action
dims). Gradients reach ``e`` through the adapters, so features are recomputed every step;
batches are runs of consecutive samples of one demo, which share frames and are encoded once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy, masked_mse


@dataclass(frozen=True)
class SearchConfig:
    steps: int = 300
    lr: float = 0.1
    batch_size: int = 16
    #: Consecutive samples per run in a batch (shared frames).
    chunk: int = 4
    seed: int = 0


def search_embedding(
    policy: AdaptersPolicy, data, config: SearchConfig = SearchConfig(), progress: bool = False
) -> tuple[torch.Tensor, list[float]]:
    """The embedding found for the demonstrations in ``data`` (a DemoWindows of one task),
    and the loss per step. Every weight of ``policy`` is left exactly as it was."""
    from tqdm import tqdm

    from cortexmt.policies.adapters.training import ChunkSampler, forward_distinct_frames

    policy.eval()  # BatchNorm keeps its training statistics; nothing in it moves
    was_trainable = {name: p.requires_grad for name, p in policy.named_parameters()}
    policy.requires_grad_(False)
    embedding = torch.zeros(policy.config.embedding_dim, requires_grad=True)
    optimiser = torch.optim.AdamW([embedding], lr=config.lr)
    sampler = ChunkSampler(data.windows, config.chunk)
    generator = np.random.default_rng(config.seed)
    losses = []
    try:
        for _ in tqdm(range(config.steps), desc="task-embedding search", disable=not progress):
            index = sampler.batch(config.batch_size, generator)
            predicted = forward_distinct_frames(
                policy, data, index, embedding.expand(len(index), -1)
            )
            loss = masked_mse(
                predicted,
                torch.from_numpy(data.actions[index]),
                torch.from_numpy(data.action_masks[index]),
            )
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            losses.append(loss.item())
    finally:
        for name, parameter in policy.named_parameters():
            parameter.requires_grad_(was_trainable[name])
    return embedding.detach().clone(), losses
