"""The ``adapters`` agent: the trained policy behind the harness's :class:`Agent` interface.

Each step encodes only the newest frame
(:class:`~cortexmt.policies.imitation.features.FrameHistory`).

The paper's test-time ablations are an option (``cortexmt-eval --agent-option
task_embedding=...``): ``learned`` (the task's own row), ``random`` (row (g): a Gaussian
vector with the spread of the learned table), ``random-learned`` (row (h): one of the
learned rows picked at random). Random choices are drawn per episode from its reset seed,
so they are reproducible.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cortexmt.agents import Agent, TaskInfo
from cortexmt.catalogue import FRAME_STACK
from cortexmt.policies.adapters.adaptation import (
    FinetuneConfig,
    SearchConfig,
    finetune,
    search_embedding,
)
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.imitation.features import FrameHistory
from cortexmt.policies.imitation.policy_files import load_agent_checkpoint, training_record

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
DEFAULT_CHECKPOINT = WEIGHTS_DIR / "adapters-cpu.safetensors"
TASK_EMBEDDINGS = ("learned", "random", "random-learned")
ADAPT_METHODS = ("te-search", "finetune")
#: Prefix of the fine-tuned weights in an adaptation's arrays (beside ``embedding``).
WEIGHTS_PREFIX = "weights."
#: Mixed into an episode's seed for the ablations' draws (independent of the env's own).
ABLATION_SALT = 7


class AdaptersAgent(Agent):
    needs_pixels = True

    def __init__(
        self,
        checkpoint: str | None = None,
        task_embedding: str = "learned",
        search_steps: int | str = SearchConfig.steps,
        finetune_steps: int | str = FinetuneConfig.steps,
        device: str = "cpu",
    ) -> None:
        if task_embedding not in TASK_EMBEDDINGS:
            raise ValueError(
                f"task_embedding must be one of {TASK_EMBEDDINGS}, got {task_embedding!r}"
            )
        self.task_embedding_mode = task_embedding
        self.search = SearchConfig(steps=int(search_steps))
        self.finetuning = FinetuneConfig(steps=int(finetune_steps))
        self.path, self.policy, self.metadata = load_agent_checkpoint(
            checkpoint, DEFAULT_CHECKPOINT, AdaptersPolicy
        )
        self.device = torch.device(device)
        self.policy.to(self.device)
        #: Embeddings found by few-shot adaptation, by task name.
        self.adapted: dict[str, torch.Tensor] = {}
        #: Fine-tuned weights by task name (``finetune``); other tasks use the trained ones.
        self.finetuned: dict[str, dict[str, torch.Tensor]] = {}
        self._trained = {k: v.clone() for k, v in self.policy.trainable_state_dict().items()}
        self._loaded: str | None = None  # whose fine-tuned weights the policy holds
        self._embedding: torch.Tensor | None = None
        self._history = FrameHistory()

    def config(self) -> dict[str, Any]:
        return {
            "checkpoint": str(self.path),
            "task_embedding": self.task_embedding_mode,
            "search": asdict(self.search),
            "finetune": asdict(self.finetuning),
            **self.policy.config.to_dict(),
            "training": training_record(self.metadata),
        }

    def task_embedding(self, task: TaskInfo) -> torch.Tensor:
        if task.name in self.adapted:
            return self.adapted[task.name]
        if task.known_index is None:
            raise ValueError(
                f"{task.name} is an unseen task: the agent needs an embedding adapted from "
                "its demonstrations first"
            )
        return self.policy.task_embedding.weight[task.known_index].detach()

    def reset(
        self, task: TaskInfo, seeds: Sequence[int], simulators: Sequence[Any] | None = None
    ) -> None:
        self._load_weights_for(task.name)
        if self.task_embedding_mode == "learned":
            self._embedding = self.task_embedding(task).expand(len(seeds), -1)
        else:
            self._embedding = torch.stack([self._ablated_embedding(seed) for seed in seeds])
        self._history.reset()

    def adapt(self, task: TaskInfo, demonstrations, method: str) -> dict[str, np.ndarray]:
        """``te-search``: the task embedding alone is optimised, no weight changes;
        ``finetune``: adapters and policy too, in a copy. Returns the adaptation; the agent
        takes it on only through :meth:`set_adaptation`."""
        if method not in ADAPT_METHODS:
            raise ValueError(f"the adapters agent adapts by {ADAPT_METHODS}, got {method!r}")
        self._load_weights_for(None)
        # On the CPU whatever the device: the adaptation code builds its batches there, and
        # an adaptation is then the same arrays whichever device plays the episodes.
        self.policy.to("cpu")
        try:
            if method == "te-search":
                embedding, _ = search_embedding(
                    self.policy, demonstrations, self.search, progress=True
                )
                state = {"embedding": embedding.numpy()}
            else:
                embedding, weights, _ = finetune(
                    self.policy, demonstrations, self.finetuning, progress=True
                )
                state = {"embedding": embedding.numpy()}
                state.update({WEIGHTS_PREFIX + k: v.cpu().numpy() for k, v in weights.items()})
        finally:
            self.policy.to(self.device)
        return state

    def set_adaptation(self, task: TaskInfo, state: dict[str, np.ndarray]) -> None:
        embedding = torch.from_numpy(np.asarray(state["embedding"], np.float32))
        self.adapted[task.name] = embedding.to(self.device)
        weights = {
            k[len(WEIGHTS_PREFIX) :]: torch.from_numpy(np.asarray(v)).to(self.device)
            for k, v in state.items()
            if k.startswith(WEIGHTS_PREFIX)
        }
        if weights:
            self.finetuned[task.name] = weights
            if self._loaded == task.name:  # replaced while in use
                self.policy.load_state_dict(weights, strict=False)

    def _load_weights_for(self, task: str | None) -> None:
        """Puts the task's fine-tuned weights (or the trained ones) into the policy."""
        wanted = task if task in self.finetuned else None
        if wanted == self._loaded:
            return
        weights = self.finetuned[wanted] if wanted else self._trained
        self.policy.load_state_dict(weights, strict=False)
        self._loaded = wanted

    def _ablated_embedding(self, seed: int) -> torch.Tensor:
        table = self.policy.task_embedding.weight.detach()
        rng = np.random.default_rng([seed, ABLATION_SALT])
        if self.task_embedding_mode == "random-learned":
            return table[int(rng.integers(len(table)))]
        noise = rng.standard_normal(table.shape[1]).astype(np.float32)
        return torch.from_numpy(noise).to(table.device) * table.std() + table.mean()

    @torch.no_grad()
    def act(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        pixels = observations["pixels"]
        batch = len(pixels)
        reps = torch.cat(self._history.update(pixels, self._represent))  # row i*batch + b
        steps = torch.arange(FRAME_STACK, device=self.device)[None, :] * batch
        windows = steps + torch.arange(batch, device=self.device)[:, None]
        proprio = np.asarray(observations["proprio"], dtype=np.float32)
        proprio = torch.from_numpy(proprio).to(self.device)
        actions = self.policy.act_from_representations(reps, windows, proprio, self._embedding)
        return actions.clamp(-1.0, 1.0).cpu().numpy()

    def _represent(self, frames: np.ndarray) -> torch.Tensor:
        frames = torch.from_numpy(np.ascontiguousarray(frames)).to(self.device)
        images = self.policy.encoder.preprocessing(frames)
        return self.policy.represent(images, self._embedding)
