"""The agent interface, and the registry that finds agents by name.

Agents are found through the ``cortexmt.agents`` entry-point group, so a third-party
package registers one exactly as CortexMT registers its own::

    [project.entry-points."cortexmt.agents"]
    my-agent = "my_package.agent:MyAgent"

The entry point names a callable (usually the class) taking ``checkpoint=None`` (and, for
an agent that runs torch models, ``device="cpu"``: ``cortexmt-eval --device`` gives it) and
returning an :class:`Agent`. Nothing is imported until an agent is asked for.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any, ClassVar

import numpy as np

from cortexmt.catalogue import CATALOGUE, TaskSpec

ENTRY_POINT_GROUP = "cortexmt.agents"


class AgentError(RuntimeError):
    """A registered agent that cannot be made: its module or constructor raised, or its
    factory returned something that is not an :class:`Agent`. Its message names the agent
    and its entry point, so that a user's package is found without a traceback."""


def describe_error(error: BaseException) -> str:
    """``error`` in one line (type and the first line of its message), for messages that
    quote an exception raised by someone else's code."""
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[0]}" if lines else type(error).__name__


@dataclass(frozen=True)
class TaskInfo:
    """What an agent is told about the task it is about to act in."""

    spec: TaskSpec
    #: Position among the 12 known tasks (a task-embedding row), ``None`` for unseen tasks.
    known_index: int | None

    @classmethod
    def of(cls, task: str) -> TaskInfo:
        spec = CATALOGUE.get(task)
        index = CATALOGUE.index(spec.name) if spec.setting == "known" else None
        return cls(spec, index)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def action_mask(self) -> np.ndarray:
        return np.asarray(self.spec.action_mask)


class Agent(ABC):
    """A policy the harness can score.

    The harness runs episodes of one task in lockstep batches (every CortexMT episode of a
    task has the same length): ``reset`` starts a batch, ``act`` is called once per step
    with the batch's observations stacked on a leading axis.
    """

    #: Whether ``act`` reads ``pixels``; the harness skips rendering for agents that do not.
    needs_pixels: ClassVar[bool] = True
    #: Whether the agent reads simulator state (its results are upper bounds, not entries).
    privileged: ClassVar[bool] = False

    @abstractmethod
    def reset(
        self, task: TaskInfo, seeds: Sequence[int], simulators: Sequence[Any] | None = None
    ) -> None:
        """Starts a batch of episodes of ``task``, one per reset seed in ``seeds``.

        Everything an agent's actions depend on must be set here, so that an episode's
        score does not depend on which batches ran before it. ``simulators`` (the
        unwrapped backends, one per episode) is given to privileged agents only.
        """

    @abstractmethod
    def act(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        """Actions of shape ``(batch, 30)`` in [-1, 1] for observations stacked per batch."""

    def adapt(self, task: TaskInfo, demonstrations: Any, method: str) -> dict[str, np.ndarray]:
        """Few-shot setting: adapt to the unseen ``task`` from its demonstrations.

        ``demonstrations`` is a :class:`~cortexmt.datasets.DemoWindows` of that task alone.
        Returns the adaptation as named arrays and changes nothing in the agent: the harness
        saves them with the results (once) and hands them to :meth:`set_adaptation` (once
        per task in every process that plays the task).
        """
        raise NotImplementedError(f"{type(self).__name__} cannot adapt to new tasks")

    def set_adaptation(self, task: TaskInfo, state: dict[str, np.ndarray]) -> None:
        """Takes on what :meth:`adapt` returned for ``task``."""
        raise NotImplementedError(f"{type(self).__name__} cannot adapt to new tasks")

    def config(self) -> dict[str, Any]:
        """What identifies this agent's configuration in a results file."""
        return {}


def _entry_points() -> dict[str, EntryPoint]:
    found: dict[str, EntryPoint] = {}
    for point in entry_points(group=ENTRY_POINT_GROUP):
        if point.name in found and found[point.name].value != point.value:
            raise RuntimeError(
                f"two packages register agent {point.name!r}: "
                f"{found[point.name].value} and {point.value}"
            )
        found[point.name] = point
    return found


def list_agents() -> list[str]:
    return sorted(_entry_points())


def load_agent(
    name: str, checkpoint: str | None = None, *, device: str | None = None, **options: str
) -> Agent:
    """Instantiates the agent registered as ``name``.

    ``options`` (strings, from ``cortexmt-eval --agent-option KEY=VALUE``) go to the agent's
    constructor as keyword arguments; an agent that does not take one says so (``ValueError``).
    ``device`` (``cpu``, ``cuda``, ``cuda:N``) goes to agents whose constructor takes one (those
    that run torch models); any other agent runs on the CPU and refuses another device.
    Whatever the agent's own code raises becomes an :class:`AgentError` naming it.
    """
    factory, where = _factory(name)
    if options:
        accepted = _parameters(factory)
        unknown = sorted(set(options) - set(accepted) - {"checkpoint"})
        if unknown and not any(p.kind is p.VAR_KEYWORD for p in accepted.values()):
            takes = sorted(set(accepted) - {"checkpoint", "device"})
            raise ValueError(
                f"agent {name!r} takes no option {unknown[0]!r} "
                f"(its options: {', '.join(takes) or 'none'})"
            )
    if device is not None and _check_device(name, factory, device):
        options = {**options, "device": device}
    try:
        agent = factory(checkpoint=checkpoint, **options)
    except Exception as error:
        raise AgentError(f"{where} could not be made: {describe_error(error)}") from error
    if not isinstance(agent, Agent):
        got = type(agent).__name__
        raise AgentError(f"{where} did not return a cortexmt Agent (got {got})")
    return agent


def check_device(name: str, device: str) -> None:
    """Refuses (``ValueError``) a device other than the CPU for an agent that takes none,
    before anything is loaded."""
    _check_device(name, _factory(name)[0], device)


def _check_device(name: str, factory: Any, device: str) -> bool:
    """Whether ``factory`` takes a ``device``; ``ValueError`` if not and ``device`` is no CPU."""
    accepted = _parameters(factory)
    takes = "device" in accepted or any(p.kind is p.VAR_KEYWORD for p in accepted.values())
    if not takes and device != "cpu":
        raise ValueError(
            f"agent {name!r} takes no device (its constructor has no device parameter), so it "
            f"runs on the CPU: leave out --device {device}"
        )
    return takes


def _factory(name: str) -> tuple[Any, str]:
    """The callable registered as ``name`` and how messages name it."""
    points = _entry_points()
    if name not in points:
        raise KeyError(
            f"no agent named {name!r}; registered agents: {', '.join(sorted(points)) or 'none'}"
        )
    where = f"agent {name!r} ({points[name].value})"
    try:
        return points[name].load(), where
    except Exception as error:
        raise AgentError(f"{where} could not be imported: {describe_error(error)}") from error


def _parameters(factory: Any) -> Any:
    import inspect

    try:
        return inspect.signature(factory).parameters
    except (TypeError, ValueError):  # a callable without a signature takes what it is given
        return {"kwargs": inspect.Parameter("kwargs", inspect.Parameter.VAR_KEYWORD)}
