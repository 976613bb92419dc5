"""What a results file may say before ``verify`` acts on it.

A submission is untrusted input, and ``verify`` hands some of its values to git (the commit),
to the file system (task names become adaptation file names) and to the importer (the agent).
Each such value is checked here against the narrow form the harness writes, and refused
otherwise in one line naming the field, what was expected and what came, before anything runs
(a ``"commit": "--output=x.txt"`` would otherwise be an option to ``git show``, which writes
that file).
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path
from typing import Any

from cortexmt.agents import IMPORT_PATH
from cortexmt.catalogue import CATALOGUE


class VerifyError(RuntimeError):
    """A results file that cannot be replayed as recorded: verification refused, not failed."""


class NotVerifiable(VerifyError):
    """What a replay needs is not here (weights of that hash, the agent's code, the pinned
    simulators, the demonstrations): the claim can be neither confirmed nor refuted."""


#: A full git commit id, as the harness records it.
COMMIT = re.compile(r"[0-9a-f]{40}")
SHA256 = re.compile(r"[0-9a-f]{64}")
#: A registered agent name (``cortexmt.agents`` entry points); an agent that is not
#: installed is named by its import path, ``package.module:ClassName``
#: (:data:`cortexmt.agents.IMPORT_PATH`).
AGENT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
#: An agent option becomes a keyword argument of the agent's constructor.
OPTION = re.compile(r"[A-Za-z_]\w*", re.ASCII)
#: Keywords the harness itself passes to an agent: no option may set them.
RESERVED_OPTIONS = frozenset({"checkpoint", "device", "search_path"})
ADAPTATION_METHOD = re.compile(r"[a-z0-9][a-z0-9_-]*")
#: Harness options whose recorded value ``verify`` reads, each a positive integer.
INTEGER_OPTIONS = ("--batch-size", "--threads")


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def refuse(path: Path, field: str, expected: str, value: Any) -> VerifyError:
    return VerifyError(f"{path}: field {field}: expected {expected}, got {_shown(value)}")


def check_commit(commit: Any, path: Path | str = "the results") -> str:
    """A 40-hex-digit commit id (the only form ``git show`` gets from verify)."""
    if not isinstance(commit, str) or not COMMIT.fullmatch(commit):
        raise refuse(Path(path), "commit", "40 lowercase hex digits (a git commit id)", commit)
    return commit


def check_recorded(path: Path, data: dict[str, Any]) -> None:
    """Refuses (:class:`VerifyError`) a results file whose values that reach git, a path or
    an import are not of the form the harness writes."""
    check_commit(data["commit"], path)
    checkpoint = data.get("checkpoint")
    if checkpoint is not None and not SHA256.fullmatch(str(checkpoint.get("sha256"))):
        raise refuse(path, "checkpoint/sha256", "64 lowercase hex digits", checkpoint.get("sha256"))
    agent = data["agent"]
    if not isinstance(agent, str) or not (
        AGENT_NAME.fullmatch(agent) or IMPORT_PATH.fullmatch(agent)
    ):
        raise refuse(
            path, "agent", "a registered agent name or an import path package.module:Class", agent
        )
    for key, value in (data.get("agent_options") or {}).items():
        if not OPTION.fullmatch(key) or key in RESERVED_OPTIONS:
            expected = f"a Python identifier other than {', '.join(sorted(RESERVED_OPTIONS))}"
            raise refuse(path, "agent_options", expected, key)
        if not isinstance(value, str):
            raise refuse(path, f"agent_options/{key}", "a string", value)
    for task in data["tasks"]:
        if task not in CATALOGUE:
            raise refuse(path, "tasks", "CortexMT task names (cortexmt-tasks)", task)
    _check_adaptation(path, data)
    _check_command(path, data["command"])


def _check_adaptation(path: Path, data: dict[str, Any]) -> None:
    adaptation = data.get("adaptation")
    if adaptation is None:
        return
    if not ADAPTATION_METHOD.fullmatch(str(adaptation["method"])):
        raise refuse(
            path, "adaptation/method", "a method name like te-search", adaptation["method"]
        )
    for task, record in adaptation["tasks"].items():
        if task not in data["tasks"]:
            raise refuse(path, "adaptation/tasks", "tasks the file also scores", task)
        if not SHA256.fullmatch(str(record["sha256"])):
            raise refuse(
                path, f"adaptation/tasks/{task}/sha256", "64 lowercase hex digits", record["sha256"]
            )


def _check_command(path: Path, command: str) -> None:
    """The recorded command's integer options verify reads (its batch size, its threads)."""
    try:
        words = shlex.split(command)
    except ValueError:
        return  # not the harness's command: verify says so where it needs its batch size
    for name in INTEGER_OPTIONS:
        value = command_option(words, name)
        if value is not None and not (value.isdigit() and int(value) >= 1):
            raise refuse(path, f"command {name}", "a positive integer", value)


def command_option(arguments: list[str], name: str) -> str | None:
    """The last value of ``--name VALUE`` or ``--name=VALUE`` (argparse keeps the last)."""
    value = None
    for index, word in enumerate(arguments):
        if word == name and index + 1 < len(arguments):
            value = arguments[index + 1]
        elif word.startswith(name + "="):
            value = word[len(name) + 1 :]
    return value
