"""Sweep files: several ``cortexmt-eval`` runs in one call, their batches played together.

A sweep file lists runs, each an agent with its checkpoint and options and its own results
file; everything else (tasks, split, episodes, backend, device, ...) comes from the command
line and is shared. Each run is exactly the run ``cortexmt-eval`` with its options would
make: its own results file and journal, and a recorded command that reproduces it alone.
TOML::

    [[runs]]
    agent = "adapters"
    out = "results/f-test.json"

    [[runs]]
    agent = "adapters"
    agent_options = { task_embedding = "random" }
    out = "results/g-test.json"

JSON: ``{"runs": [{"agent": "adapters", "out": "results/f-test.json"}, ...]}``. Paths are
read as on the command line (from the current folder).
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cortexmt.agents import is_import_path, list_agents

#: What an entry may hold: ``agent`` and ``out`` are required.
FIELDS = ("agent", "out", "checkpoint", "agent_options")


class SweepError(ValueError):
    """A sweep file that cannot be run; the message names the file and the entry."""


@dataclass(frozen=True)
class SweepRun:
    """One entry: an agent, its weights and options, and where its results go."""

    agent: str
    out: str
    checkpoint: str | None = None
    agent_options: tuple[tuple[str, str], ...] = ()

    def arguments(self) -> list[str]:
        """The ``cortexmt-eval`` options that make this run, beside the shared ones."""
        arguments = ["--agent", self.agent]
        if self.checkpoint is not None:
            arguments += ["--checkpoint", self.checkpoint]
        for key, value in self.agent_options:
            arguments += ["--agent-option", f"{key}={value}"]
        return arguments + ["--out", self.out]


def read_sweep(path: str | Path) -> list[SweepRun]:
    """The runs of the sweep file at ``path``, each checked (a :class:`SweepError` names the
    file and the entry): known fields of the right types, a registered agent, an existing
    checkpoint, and no two entries writing one results file or making the same run."""
    path = Path(path)
    data = _parsed(path)
    runs = data.get("runs") if isinstance(data, dict) else None
    if not isinstance(runs, list) or not runs or set(data) != {"runs"}:
        raise SweepError(
            f"{path}: expected a non-empty list of runs and nothing else: [[runs]] tables "
            'in TOML, {"runs": [...]} in JSON'
        )
    entries = [_entry(f"{path}: entry {i}", entry) for i, entry in enumerate(runs, 1)]
    _check_distinct(path, entries)
    return entries


def _parsed(path: Path) -> Any:
    readers = {".toml": (tomllib.loads, "TOML"), ".json": (json.loads, "JSON")}
    if path.suffix not in readers:
        raise SweepError(f"{path}: a sweep file is .toml or .json")
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SweepError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise SweepError(f"{path}: cannot be read ({error})") from None
    read, language = readers[path.suffix]
    try:
        return read(text)
    except ValueError as error:  # both decoders' errors are ValueErrors, with line and column
        raise SweepError(f"{path}: not valid {language} ({error})") from None


def _entry(where: str, entry: Any) -> SweepRun:
    if not isinstance(entry, dict):
        raise SweepError(f"{where}: expected a table of {', '.join(FIELDS)}, got {entry!r}")
    unknown = sorted(set(entry) - set(FIELDS))
    if unknown:
        raise SweepError(f"{where}: unknown field {unknown[0]!r} (fields: {', '.join(FIELDS)})")
    for field in ("agent", "out"):
        if field not in entry:
            raise SweepError(f"{where}: no {field!r}")
    for field in ("agent", "out", "checkpoint"):
        if field in entry and (not isinstance(entry[field], str) or not entry[field]):
            raise SweepError(f"{where}: {field} must be a non-empty string, got {entry[field]!r}")
    if entry["agent"] not in list_agents() and not is_import_path(entry["agent"]):
        raise SweepError(
            f"{where}: no agent named {entry['agent']!r}; registered agents: "
            f"{', '.join(list_agents())} (or an import path, package.module:Class)"
        )
    checkpoint = entry.get("checkpoint")
    if checkpoint is not None and not Path(checkpoint).is_file():
        raise SweepError(f"{where}: checkpoint {checkpoint}: no such file")
    options = _options(where, entry.get("agent_options", {}))
    return SweepRun(entry["agent"], entry["out"], checkpoint, options)


def _options(where: str, options: Any) -> tuple[tuple[str, str], ...]:
    """Agent options as ``--agent-option`` gives them: strings (an integer is written as
    one); anything else would be read back differently by the recorded command."""
    if not isinstance(options, dict):
        raise SweepError(f"{where}: agent_options must be a table of KEY = VALUE, got {options!r}")
    pairs = []
    for key, value in options.items():
        if not key or "=" in key:
            raise SweepError(f"{where}: agent option name {key!r} is empty or holds '='")
        if type(value) is int:
            value = str(value)
        if not isinstance(value, str):
            raise SweepError(
                f"{where}: agent option {key!r} must be a string (as --agent-option gives it), "
                f"got {value!r}"
            )
        pairs.append((key, value))
    return tuple(pairs)


def _check_distinct(path: Path, entries: list[SweepRun]) -> None:
    outs: dict[Path, int] = {}
    runs: dict[tuple, int] = {}
    for i, entry in enumerate(entries, 1):
        out = Path(entry.out).resolve()
        if out in outs:
            raise SweepError(f"{path}: entries {outs[out]} and {i} both write {entry.out}")
        outs[out] = i
        weights = Path(entry.checkpoint).resolve() if entry.checkpoint else None
        run = (entry.agent, weights, tuple(sorted(entry.agent_options)))
        if run in runs:
            raise SweepError(
                f"{path}: entries {runs[run]} and {i} are the same run (agent, checkpoint and "
                "options): keep one"
            )
        runs[run] = i
