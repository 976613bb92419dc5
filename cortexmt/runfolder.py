"""What every long job leaves in its folder: the command, a CSV log, a model card.

Collection, pretraining, expert training, both agents' training and evaluation record the
command line that reproduces them (:func:`recorded_command`); the jobs that train keep a
CSV log keyed by their progress counter (:class:`CsvLog`, rewritten atomically, so a row
redone after a resume replaces the old one), and what they ship comes with a model card
(:func:`write_model_card`): one JSON schema, whose ``kind`` says what the file is.
"""

from __future__ import annotations

import csv
import json
import os
import resource
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cortexmt.atomic import write_atomically
from cortexmt.provenance import git_commit

#: What a model card can describe.
CARD_KINDS = ("agent", "encoder", "expert")


def recorded_command(program: str, argv: Sequence[str] | None = None) -> str:
    """The command line that reproduces this run: ``program`` and its arguments (``argv``,
    or the process's own when a CLI's ``main`` was called without them)."""
    return shlex.join([program, *(sys.argv[1:] if argv is None else argv)])


def peak_rss_gb() -> float:
    """This process's peak resident memory so far, in GiB."""
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)


class CsvLog:
    """A CSV file of rows keyed by ``key`` (an epoch, a step): adding a row whose key is
    already there replaces it, and rows stay in key order."""

    def __init__(self, path: Path, fields: Sequence[str], key: str) -> None:
        if key not in fields:
            raise ValueError(f"the key {key!r} must be one of the fields {list(fields)}")
        self.path, self.fields, self.key = Path(path), list(fields), key

    def rows(self) -> list[dict[str, str]]:
        """The rows as written (strings; empty cells ``""``), none if there is no file."""
        if not self.path.exists():
            return []
        with open(self.path) as stream:
            rows = {int(float(row[self.key])): row for row in csv.DictReader(stream)}
        return [rows[key] for key in sorted(rows)]

    def row(self, key: int) -> dict[str, str] | None:
        return next((r for r in self.rows() if int(float(r[self.key])) == key), None)

    def add(self, row: dict[str, Any]) -> None:
        unknown = sorted(set(row) - set(self.fields))
        if unknown:
            raise ValueError(f"{self.path}: no column for {unknown} (columns {self.fields})")
        key = int(row[self.key])
        rows = [r for r in self.rows() if int(float(r[self.key])) != key] + [row]
        rows.sort(key=lambda r: int(float(r[self.key])))

        def write(tmp: str) -> None:
            with open(tmp, "w", newline="") as stream:
                writer = csv.DictWriter(stream, fieldnames=self.fields)
                writer.writeheader()
                writer.writerows(rows)

        write_atomically(self.path, write)


def model_card(kind: str, name: str, command: str, **fields: Any) -> dict[str, Any]:
    """A model card: ``kind`` (one of :data:`CARD_KINDS`), the shipped file's ``name``, the
    command (its paths under this user's home written ``~/``: a card is read on other
    machines) and commit that made it, the machine, then what is particular to the kind."""
    if kind not in CARD_KINDS:
        raise ValueError(f"card kind must be one of {CARD_KINDS}, got {kind!r}")
    return {
        "kind": kind,
        "name": name,
        "command": command.replace(f"{Path.home()}/", "~/"),
        "commit": git_commit(),
        "machine": f"{os.cpu_count()} CPU cores",
        **fields,
    }


def write_model_card(path: Path, card: dict[str, Any]) -> Path:
    write_atomically(path, lambda tmp: Path(tmp).write_text(json.dumps(card, indent=1) + "\n"))
    return path
