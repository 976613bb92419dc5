"""The evaluation journal: finished batches of a run, so that an interruption loses nothing.

One JSON line per finished batch after a header holding the run's fingerprint; a run
resumes only from a journal of the same fingerprint.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


class JournalError(RuntimeError):
    """A journal belongs to another run."""


@dataclass
class Journal:
    """Finished batches, one JSON line each, so that an interrupted run loses nothing."""

    path: Path
    fingerprint: dict[str, Any]
    done: dict[tuple[str, tuple[int, ...]], list[dict]] = field(default_factory=dict)

    def open(self) -> Journal:
        if self.path.exists():
            lines = self.path.read_text().splitlines()
            header = json.loads(lines[0]) if lines else {}
            if header.get("fingerprint") != self.fingerprint:
                raise JournalError(
                    f"{self.path} belongs to a different run ({header.get('fingerprint')}); "
                    "delete it or choose another --out"
                )
            for line in lines[1:]:
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    break  # a line cut by the interruption: that batch runs again
                self.done[(entry["task"], tuple(entry["seeds"]))] = entry["episodes"]
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps({"fingerprint": self.fingerprint}) + "\n")
        return self

    def add(self, task: str, seeds: tuple[int, ...], episodes: list[dict]) -> None:
        self.done[(task, seeds)] = episodes
        with open(self.path, "a") as handle:
            handle.write(
                json.dumps({"task": task, "seeds": list(seeds), "episodes": episodes}) + "\n"
            )
            handle.flush()
            os.fsync(handle.fileno())
