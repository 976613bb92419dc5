"""Configuration of the ``single-task-cls`` agent (row (a)) and of its training run."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import ClassVar

from cortexmt.catalogue import known_task_names
from cortexmt.policies.imitation.checks import check_counts, check_rates


@dataclass(frozen=True)
class SingleTaskConfig:
    """The model: one MLP head per task on the frozen encoder's CLS token."""

    encoder: str = "mae-tiny-cortexmt"
    hidden: tuple[int, ...] = (256, 256, 256)
    tasks: tuple[str, ...] = field(default_factory=known_task_names)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> SingleTaskConfig:
        return cls(**{**values, "hidden": tuple(values["hidden"]), "tasks": tuple(values["tasks"])})


@dataclass(frozen=True)
class SingleTaskTrainConfig:
    """``cortexmt-train --agent single-task-cls``: every head fitted on its task's samples
    (cached CLS features), then one validation of the result. The defaults are the shipped
    row (a)'s recipe."""

    tasks: tuple[str, ...] = field(default_factory=known_task_names)
    encoder: str = "mae-tiny-cortexmt"
    epochs: int = 20
    batch_size: int = 64
    lr: float = 1e-3
    seed: int = 0
    val_episodes: int = 5
    #: Demonstrations per task read (the first N of each dataset); ``None``: each task's
    #: protocol count (``TaskSpec.demos``).
    demos: int | None = None
    #: Nothing is selected: the heads kept are those after ``epochs`` (so a run whose record
    #: predates the kept epoch's field kept that one).
    keeps_last_epoch: ClassVar[bool] = True
    #: How the kept weights were chosen, in the model card's words.
    selection: ClassVar[str] = (
        "none: the heads after the last epoch; one validation run scores them"
    )

    def __post_init__(self) -> None:
        check_counts(self, ("epochs", "batch_size", "val_episodes", "demos"))
        check_rates(self, ("lr",))
