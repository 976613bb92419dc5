"""The agent interface, and how an agent is found: by registered name or by import path.

A registered agent is found through the ``cortexmt.agents`` entry-point group, so a third-party
package registers one exactly as CortexMT registers its own::

    [project.entry-points."cortexmt.agents"]
    my-agent = "my_package.agent:MyAgent"

The entry point names a callable (usually the class) taking ``checkpoint=None`` (and, for
an agent that runs torch models, ``device="cpu"``: ``cortexmt-eval --device`` gives it) and
returning an :class:`Agent`. Nothing is imported until an agent is asked for.

An agent that is not installed is named by its import path instead, ``package.module:Class``
(``cortexmt-eval --agent my_agent:MyAgent --agent-path DIR``): an :class:`Agent` subclass,
constructed as a registered one is, whose module is looked up first in the agent search path
(:func:`add_search_path`), then on ``sys.path``. Every process that plays batches imports the
agent itself, so the search path travels to the processes this one starts (in the
environment: :data:`SEARCH_PATH_VARIABLE`).
"""

from __future__ import annotations

import importlib
import os
import re
import sys
from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cortexmt.catalogue import CATALOGUE, TaskSpec

ENTRY_POINT_GROUP = "cortexmt.agents"
#: The environment variable holding the agent search path (folders, ``os.pathsep`` between
#: them): how the processes this one starts (local workers, a Ray instance started for the
#: run) learn it, since each imports the agent again.
SEARCH_PATH_VARIABLE = "CORTEXMT_AGENT_PATH"
_DOTTED = r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*"
#: ``package.module:Class``: a module's dotted name, one colon, the class's qualified name.
IMPORT_PATH = re.compile(rf"({_DOTTED}):({_DOTTED})")


class AgentError(RuntimeError):
    """An agent that cannot be made: its module or constructor raised, its factory returned
    something that is not an :class:`Agent`, or its import path names no Agent class. Its
    message names the agent and its entry point, so that a user's code is found without a
    traceback."""


class AgentNotFound(KeyError):
    """No agent by that name: no registration, or an import path whose module or class is
    not there. Its message is the text itself (a ``KeyError`` would print it quoted)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class AgentModuleNotFound(AgentNotFound):
    """An import path whose module is in no folder of the search path nor on ``sys.path``."""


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


def is_import_path(name: str) -> bool:
    """Whether ``name`` names an agent by import path (``package.module:Class``) rather than
    by registration: a registered name has no colon (the leaderboard's schema allows none).
    A malformed import path is one too, refused with what an import path is."""
    return ":" in name


def path_safe_name(name: str) -> str:
    """``name`` as a file or folder name (a default results file, a leaderboard folder): an
    import path's colon, which some file systems refuse, made a dot."""
    return name.replace(":", ".")


def search_path() -> list[Path]:
    """The folders an import-path agent's module is looked up in before ``sys.path``: those
    :func:`add_search_path` gave this process, or the process that started it."""
    value = os.environ.get(SEARCH_PATH_VARIABLE, "")
    return [Path(folder) for folder in value.split(os.pathsep) if folder]


def add_search_path(folders: Iterable[str | Path]) -> None:
    """Puts ``folders`` first in the agent search path of this process and of every process
    it starts from now on (they inherit the environment), and first on this process's
    ``sys.path``; a folder that does not exist is a ``ValueError``. Process-wide, like
    ``sys.path``: worker processes and Ray actors import the agent by name again."""
    added = []
    for folder in map(Path, folders):
        if not folder.is_dir():
            what = "not a folder" if folder.exists() else "no such folder"
            raise ValueError(f"agent search path {folder}: {what}")
        added.append(folder.resolve())
    if not added:
        return
    kept = [folder for folder in search_path() if folder not in added]
    os.environ[SEARCH_PATH_VARIABLE] = os.pathsep.join(map(str, added + kept))
    _put_first_on_sys_path(added)


def _put_first_on_sys_path(folders: Sequence[Path]) -> None:
    for entry in reversed([str(folder) for folder in folders]):
        while entry in sys.path:
            sys.path.remove(entry)
        sys.path.insert(0, entry)
    importlib.invalidate_caches()  # a folder's files may be newer than the import system's view


def import_agent_class(path: str, search: Sequence[str | Path] = ()) -> type[Agent]:
    """The :class:`Agent` subclass the import path ``path`` (``package.module:Class``) names,
    its module imported (so its top-level code runs) but the class never constructed.
    ``search``: folders added to the agent search path first (:func:`add_search_path`).

    Raises :class:`AgentModuleNotFound` (saying where it looked) when the module is nowhere,
    :class:`AgentNotFound` when the module has no such class, :class:`AgentError` when the
    module raises on import or the name is no Agent class."""
    match = IMPORT_PATH.fullmatch(path)
    if match is None:
        raise AgentNotFound(
            f"agent {path!r}: an import path is package.module:ClassName (dotted names of "
            "letters, digits and '_', one ':')"
        )
    module_name, qualname = match.groups()
    top = module_name.partition(".")[0]
    if top in sys.stdlib_module_names:  # no agent there, and some run code on import (this)
        raise AgentNotFound(
            f"agent {path!r}: {top!r} is a module of Python's standard library, not an "
            "agent's (a module of that name of your own would shadow it: rename it)"
        )
    add_search_path(search)
    folders = search_path()
    _put_first_on_sys_path(folders)
    try:
        module = importlib.import_module(module_name)
    except Exception as error:  # the module's own code raised, or a module it imports is missing
        missing = getattr(error, "name", None) if isinstance(error, ModuleNotFoundError) else None
        if missing is not None and (module_name + ".").startswith(missing + "."):
            raise AgentModuleNotFound(
                f"agent {path!r}: no module named {missing!r} {_where_looked(folders)}"
            ) from None
        why = f"module {module_name!r} raised on import: {describe_error(error)}"
        raise AgentError(f"agent {path!r}: {why}") from error
    found: Any = module
    for part in qualname.split("."):
        if not hasattr(found, part):
            raise AgentNotFound(
                f"agent {path!r}: module {module_name!r} ({getattr(module, '__file__', '?')}) "
                f"has no {qualname!r}"
            )
        found = getattr(found, part)
    if not (isinstance(found, type) and issubclass(found, Agent)):
        what = f"class {found.__name__}" if isinstance(found, type) else type(found).__name__
        raise AgentError(
            f"agent {path!r} is a {what}, not an Agent class (a subclass of cortexmt.agents.Agent)"
        )
    return found


def _where_looked(folders: Sequence[Path]) -> str:
    """Where an import-path agent's module was looked for, for its not-found message."""
    given = {str(folder) for folder in folders}
    elsewhere = [entry or "." for entry in sys.path if entry not in given]
    if folders:
        start = f"in the agent path ({', '.join(map(str, folders))}) nor"
    else:
        start = "(no --agent-path given) nor"
    return f"{start} on sys.path ({', '.join(elsewhere)}): give its folder with --agent-path DIR"


def import_path_of(cls: type) -> str | None:
    """``cls``'s import path (``module:qualname``) where importing by it gives ``cls`` back,
    so another process can load it by name; ``None`` for a class of ``__main__`` (a script
    or notebook, which no other process imports by that name) or one defined in a function."""
    module, qualname = cls.__module__, cls.__qualname__
    path = f"{module}:{qualname}"
    if module == "__main__" or IMPORT_PATH.fullmatch(path) is None:
        return None
    found: Any = sys.modules.get(module)
    for part in qualname.split("."):
        found = getattr(found, part, None)
    return path if found is cls else None


def load_agent(
    name: str,
    checkpoint: str | None = None,
    *,
    search_path: Sequence[str | Path] = (),
    device: str | None = None,
    **options: str,
) -> Agent:
    """Instantiates the agent ``name``: a registered name, or an import path
    (``package.module:Class``, its module looked up in ``search_path`` first, which is added
    to the agent search path of this process and the processes it starts:
    :func:`add_search_path`).

    ``options`` (strings, from ``cortexmt-eval --agent-option KEY=VALUE``) go to the agent's
    constructor as keyword arguments; an agent that does not take one says so (``ValueError``).
    ``device`` (``cpu``, ``cuda``, ``cuda:N``) goes to agents whose constructor takes one (those
    that run torch models); any other agent runs on the CPU and refuses another device.
    Whatever the agent's own code raises becomes an :class:`AgentError` naming it.
    """
    factory, where = _factory(name, search_path)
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


def check_device(name: str, device: str, *, search_path: Sequence[str | Path] = ()) -> None:
    """Refuses (``ValueError``) a device other than the CPU for an agent that takes none,
    before anything is loaded."""
    _check_device(name, _factory(name, search_path)[0], device)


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


def _factory(name: str, search: Sequence[str | Path] = ()) -> tuple[Any, str]:
    """The callable ``name`` stands for (its registered factory, or the class its import
    path names) and how messages name it."""
    if is_import_path(name):
        return import_agent_class(name, search), f"agent {name!r}"
    points = _entry_points()
    if name not in points:
        raise AgentNotFound(
            f"no agent named {name!r}; registered agents: {', '.join(sorted(points)) or 'none'} "
            "(or name an Agent class by import path, package.module:ClassName)"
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
