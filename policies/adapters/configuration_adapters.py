"""Configuration of the ``adapters`` agent, with the paper's Table 1 rows as presets.

Row letters follow the paper: (b) no adapters, (c) non-conditioned middle adapters,
(d) conditioned middle, (e) conditioned middle + non-conditioned top, (f) conditioned
middle + conditioned top (the reference agent). The appendix ablations are presets too.
Row (a) is its own agent (``single-task-cls``); rows (g) and (h) are test-time options of
the harness, not trained configurations.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

from cortexmt.catalogue import known_task_names
from cortexmt.policies.imitation.checks import (
    PREFIX_DTYPE_NAMES,
    TASK_WEIGHTINGS,
    check_counts,
    check_rates,
)

#: How an adapter stage is used: absent, present but blind to the task, task-conditioned.
CONDITIONING = ("none", "nc", "c")
#: What represents a frame: the aggregation layer over patch tokens, or the CLS token.
REPRESENTATIONS = ("tokens", "cls")


@dataclass(frozen=True)
class AdaptersConfig:
    encoder: str = "mae-tiny-cortexmt"
    middle: str = "c"
    top: str = "c"
    representation: str = "tokens"
    #: Whether the policy MLP also reads the task embedding.
    condition_policy: bool = True
    #: Size of the learned task embedding (the paper: 1024).
    embedding_dim: int = 128
    num_tasks: int = 12
    policy_hidden: tuple[int, ...] = (256, 256, 256)
    #: Middle adapters start as the identity (output layer at zero), so training starts
    #: from the frozen encoder's own features. A deviation from the official code, which
    #: initialises them at random; see the README's reference-agent section.
    zero_init_middle: bool = True
    #: Middle adapters after the last ``adapted_blocks`` blocks only (``None``: after every
    #: block, the paper). The blocks before them never see the task, so training caches
    #: their output tokens once and runs only the adapted part of the network.
    adapted_blocks: int | None = None

    def __post_init__(self) -> None:
        if self.adapted_blocks is not None:
            if self.middle == "none":
                raise ValueError("adapted_blocks places middle adapters; this config has none")
            if self.adapted_blocks < 1:
                raise ValueError(f"adapted_blocks must be >= 1, got {self.adapted_blocks}")
        for stage in ("middle", "top"):
            value = getattr(self, stage)
            if value not in CONDITIONING:
                raise ValueError(f"{stage} must be one of {CONDITIONING}, got {value!r}")
        if self.representation not in REPRESENTATIONS:
            raise ValueError(
                f"representation must be one of {REPRESENTATIONS}, got {self.representation!r}"
            )
        if self.embedding_dim < 1 or self.num_tasks < 1:
            raise ValueError(
                f"embedding_dim and num_tasks must be >= 1, got {self.embedding_dim}, "
                f"{self.num_tasks}"
            )

    @property
    def uses_embedding(self) -> bool:
        return "c" in (self.middle, self.top) or self.condition_policy

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> AdaptersConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown adapters config fields: {unknown}")
        values = dict(values)
        if "policy_hidden" in values:
            values["policy_hidden"] = tuple(values["policy_hidden"])
        return cls(**values)


_PAPER_PRESETS: dict[str, dict[str, Any]] = {
    "no-adapters": {"middle": "none", "top": "none"},  # row (b)
    "nc-middle": {"middle": "nc", "top": "none"},  # row (c)
    "c-middle": {"middle": "c", "top": "none"},  # row (d)
    "c-middle-nc-top": {"middle": "c", "top": "nc"},  # row (e)
    "c-middle-c-top": {"middle": "c", "top": "c"},  # row (f), the reference agent
    "policy-without-e": {"condition_policy": False},  # appendix: policy blind to e
    "cls": {"representation": "cls"},  # appendix: CLS token instead of aggregation
    "c-top-only": {"middle": "none", "top": "c"},  # appendix: top adapter alone
}
#: Middle adapters in the last k blocks only: the first 12 - k blocks are cached, which is
#: what makes the rows with middle adapters trainable on two cores (``-last4``: cpu scale).
ADAPTED_BLOCK_COUNTS = (2, 4, 8)
PRESETS: dict[str, dict[str, Any]] = {
    **_PAPER_PRESETS,
    **{
        f"{name}-last{k}": {**values, "adapted_blocks": k}
        for name, values in _PAPER_PRESETS.items()
        if values.get("middle", AdaptersConfig.middle) != "none"
        for k in ADAPTED_BLOCK_COUNTS
    },
}
#: The paper's scale: VC-1 ViT-B/16 at 224 px and 1024-d task embeddings.
PAPER_SCALE = {"encoder": "vc1-vitb", "embedding_dim": 1024}


def preset(name: str, **overrides: Any) -> AdaptersConfig:
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return AdaptersConfig(**{**PRESETS[name], **overrides})


#: Chunk of the steps that encode frames when none is asked for: at batch 64 it keeps 95-98 %
#: of chunk 16's samples/s (benchmarks/results/train.md) with twice the runs per batch.
ENCODED_CHUNK = 8


@dataclass(frozen=True)
class AdaptersTrainConfig:
    """One behaviour-cloning run of the adapter policy (``cortexmt-train --agent adapters``)."""

    preset: str = "c-middle-c-top"
    tasks: tuple[str, ...] = field(default_factory=known_task_names)
    epochs: int = 6
    batch_size: int = 64
    #: Consecutive samples per run inside a batch (they share frames). ``None``: i.i.d.
    #: samples (1) in epochs that read cached encoder outputs, where sharing buys nothing,
    #: and :data:`ENCODED_CHUNK` where frames go through blocks. A number: every epoch.
    chunk: int | None = None
    lr: float = 3e-4
    seed: int = 0
    val_every: int = 2
    val_episodes: int = 5
    #: Optimiser steps per epoch; ``None``: one pass over the samples.
    steps_per_epoch: int | None = None
    #: First epochs in which the middle adapters stay the identity (zero-initialised and
    #: not updated): the encoder's outputs are then fixed, so they are computed once and
    #: those epochs train aggregation, top adapter, policy and embedding on the cache at a
    #: fraction of a full step's cost. Presets without middle adapters always use the cache.
    warmup_epochs: int = 0
    #: A checkpoint to start from (a fresh optimiser): of the same preset, e.g. to train the
    #: middle adapters of a warmed-up run at another rate without its warm-up, or of the
    #: preset without middle adapters (they start as the identity), e.g. (d) from a (b).
    init_from: str | None = None
    #: The frozen encoder, when not the preset's own (e.g. ``mae-tiny-cortexmt-10k``).
    encoder: str | None = None
    #: How often each task is drawn (:data:`TASK_WEIGHTINGS`): ``length`` (in proportion to
    #: its samples), ``sqrt`` (to the square root of that count) or ``uniform``.
    task_weighting: str = "length"
    #: Learning rate of the middle adapters (``None``: ``lr``), a parameter group of its own.
    middle_lr: float | None = None
    #: Storage of the cached tokens of the frozen blocks before the first adapted one (with
    #: ``adapted_blocks`` below the depth): ``float32``, ``float16`` or ``bfloat16``.
    prefix_dtype: str = "float32"
    #: In epochs that encode frames, BatchNorm normalises with its running statistics (those
    #: of the cached epochs' i.i.d. batches, or of ``init_from``) and leaves them as they are,
    #: instead of normalising over the batch: such batches are runs of ``chunk`` consecutive
    #: samples, whose statistics are not those the policy meets at evaluation.
    freeze_norm: bool = False
    #: Demonstrations per task read (the first N of each dataset); ``None``: each task's
    #: protocol count (``TaskSpec.demos``: 100 for Adroit and DMC, 25 for MetaWorld). Runs
    #: recorded before this field read 25 of every task
    #: (:data:`cortexmt.datasets.LEGACY_DEMOS`).
    demos: int | None = None
    #: Validation chooses the epoch kept: ``best.safetensors`` is written once it has scored.
    keeps_last_epoch: ClassVar[bool] = False
    #: How a run's kept weights (``best.safetensors``) were chosen, in the model card's words.
    selection: ClassVar[str] = "highest validation mean score (val seeds 400+i), latest on ties"

    def __post_init__(self) -> None:
        if self.prefix_dtype not in PREFIX_DTYPE_NAMES:
            raise ValueError(
                f"prefix_dtype must be one of {PREFIX_DTYPE_NAMES}, got {self.prefix_dtype!r}"
            )
        check_rates(self, ("lr", "middle_lr"))
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; known: {', '.join(PRESETS)}")
        if self.task_weighting not in TASK_WEIGHTINGS:
            raise ValueError(
                f"task_weighting must be one of {TASK_WEIGHTINGS}, got {self.task_weighting!r}"
            )
        check_counts(
            self,
            (
                "epochs",
                "batch_size",
                "val_every",
                "val_episodes",
                "chunk",
                "steps_per_epoch",
                "demos",
            ),
        )
        if self.batch_size % self.encoded_chunk():
            raise ValueError(
                f"batch_size must be a multiple of chunk, got {self.batch_size} and "
                f"{self.encoded_chunk()}"
            )
        check_counts(self, ("warmup_epochs",), minimum=0)

    def cached_chunk(self) -> int:
        return self.chunk or 1

    def encoded_chunk(self) -> int:
        return self.chunk or ENCODED_CHUNK

    def model_config(self) -> AdaptersConfig:
        return preset(self.preset, **({"encoder": self.encoder} if self.encoder else {}))
