"""Few-shot adaptation to an unseen task from a few demonstrations.

``search_embedding`` (te-search, the paper's method) optimises a zero-initialised embedding —
the only tensor that changes — so that the frozen policy imitates the demonstrations (masked
MSE on the task's real action dims). Gradients reach ``e`` through the adapters, so features
are recomputed every step; batches are runs of consecutive samples of one demo, which share
frames and are encoded once.

``finetune`` (the paper's appendix baseline) trains a copy of everything but the frozen
encoder — adapters, aggregation, policy — together with a zero-initialised embedding, on the
same demos and batches: one set of weights per task, the agent's own weights untouched.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.imitation.batches import ChunkSampler
from cortexmt.policies.imitation.objective import imitation_step


@dataclass(frozen=True)
class SearchConfig:
    steps: int = 300
    lr: float = 0.1
    batch_size: int = 16
    #: Consecutive samples per run in a batch (shared frames).
    chunk: int = 4
    seed: int = 0


@dataclass(frozen=True)
class FinetuneConfig(SearchConfig):
    #: Network weights need a far smaller step than the embedding alone (training's rate).
    lr: float = 3e-4


def _fit(
    policy, data, parameters, embedding, config, desc: str, progress: bool, after_step=None
) -> list[float]:
    """AdamW on ``parameters`` to imitate ``data`` (``config``: a Search- or FinetuneConfig);
    returns the loss per step. ``after_step(n)`` is called after step n (1-based)."""
    from tqdm import tqdm

    optimiser = torch.optim.AdamW(parameters, lr=config.lr)
    sampler = ChunkSampler(data.windows, config.chunk)
    generator = np.random.default_rng(config.seed)
    losses = []
    for step in tqdm(range(1, config.steps + 1), desc=desc, disable=not progress):
        index = sampler.batch(config.batch_size, generator)
        predicted = policy.act_on_samples(data, index, embedding.expand(len(index), -1))
        losses.append(imitation_step(optimiser, predicted, data, index))
        if after_step is not None:
            after_step(step)
    return losses


def finetune(
    policy: AdaptersPolicy, data, config: FinetuneConfig = FinetuneConfig(), progress=False
) -> tuple[torch.Tensor, dict[str, torch.Tensor], list[float]]:
    """(embedding, trained weights without the encoder and the embedding table, losses).

    BatchNorm stays in eval mode: its statistics from the 12 known tasks are kept, as a few
    demos of one task would give poor ones; its affine parameters train with the rest.
    """
    tuned = copy.deepcopy(policy).eval()
    tuned.task_embedding.requires_grad_(False)
    embedding = torch.zeros(policy.config.embedding_dim, requires_grad=True)
    parameters = [p for p in tuned.parameters() if p.requires_grad] + [embedding]
    losses = _fit(tuned, data, parameters, embedding, config, "fine-tuning", progress)
    weights = {
        k: v.detach().clone()
        for k, v in tuned.trainable_state_dict().items()
        if not k.startswith("task_embedding.")
    }
    return embedding.detach().clone(), weights, losses


def search_embedding(
    policy: AdaptersPolicy,
    data,
    config: SearchConfig = SearchConfig(),
    progress: bool = False,
    after_step: Callable[[int, torch.Tensor], None] | None = None,
) -> tuple[torch.Tensor, list[float]]:
    """The embedding found for the demonstrations in ``data`` (a DemoWindows of one task),
    and the loss per step. Every weight of ``policy`` is left exactly as it was.
    ``after_step(n, embedding)`` sees the embedding after step n (to score it on other data)."""
    policy.eval()  # BatchNorm keeps its training statistics; nothing in it moves
    was_trainable = {name: p.requires_grad for name, p in policy.named_parameters()}
    policy.requires_grad_(False)
    embedding = torch.zeros(policy.config.embedding_dim, requires_grad=True)

    watch = None
    if after_step is not None:  # it gets a copy: the search goes on updating ``embedding``

        def watch(step: int) -> None:
            after_step(step, embedding.detach().clone())

    try:
        losses = _fit(
            policy, data, [embedding], embedding, config, "task-embedding search", progress, watch
        )
    finally:
        for name, parameter in policy.named_parameters():
            parameter.requires_grad_(was_trainable[name])
    return embedding.detach().clone(), losses
