"""Verdict records: what ``cortexmt-leaderboard verify --record`` concluded, kept beside the
leaderboard, and the latest verdict of each results file for the leaderboard's tables.

A record is written once and never overwritten (a later verification is a new file):
``<leaderboard>/verification/records/<agent-folder>/<run>--<UTC time>.json``. It names its
results file relative to the leaderboard folder and the SHA-256 of that file's bytes, so a
verdict stays attached to the bytes it checked: once a results file changes, its older
records no longer count.

Import-light (the standard library only): the leaderboard renderer reads records without
torch or simulators.
"""

from __future__ import annotations

import hashlib
import json
import re
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

SCHEMA = "cortexmt-verification/1"
RECORDS = Path("verification") / "records"
VERDICTS = ("exact", "reproduced", "not-reproduced", "mismatch", "not-verifiable")
#: The verdicts that confirm a results file.
CONFIRMED = frozenset({"exact", "reproduced"})
#: ``submissions/<agent-folder>/<run>.json``, the only results files a record may name.
RESULTS_FILE = re.compile(
    r"submissions/([A-Za-z0-9][A-Za-z0-9_.-]*)/([A-Za-z0-9][A-Za-z0-9_.-]*)\.json"
)
STAMP = "%Y%m%dT%H%M%SZ"
#: The fields every record has, and their types.
FIELDS: dict[str, type | tuple[type, ...]] = {
    "schema": str,
    "results_file": str,
    "results_sha256": str,
    "verdict": str,
    "reason": str,
    "episodes_per_task": int,
    "episodes_replayed": int,
    "bit_equal": int,
    "created": str,
}


def sha256_bytes(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def results_name(root: Path, path: Path) -> str:
    """``path`` as a record names it, ``submissions/<agent-folder>/<run>.json`` relative to
    the leaderboard folder ``root``; ``ValueError`` for a file outside its submissions."""
    try:
        name = path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        name = None
    if name is None or not RESULTS_FILE.fullmatch(name):
        raise ValueError(
            f"{path} is not a results file of the leaderboard at {root} "
            "(submissions/<agent>/<run>.json): only those get verification records"
        )
    return name


def write_record(root: Path, record: dict[str, Any], now: datetime | None = None) -> Path:
    """Writes ``record`` as a new file (never over another) and returns its path."""
    check_record(record, "the record to write")
    agent, run = RESULTS_FILE.fullmatch(record["results_file"]).groups()
    folder = root / RECORDS / agent
    folder.mkdir(parents=True, exist_ok=True)
    stamp = (now or datetime.now(UTC)).strftime(STAMP)
    text = json.dumps(record, indent=1) + "\n"
    for attempt in range(100):
        suffix = f"-{attempt}" if attempt else ""
        path = folder / f"{run}--{stamp}{suffix}.json"
        try:
            with path.open("x") as handle:  # exclusive: never replaces a record
                handle.write(text)
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"{folder}: 100 records of {run} at {stamp} already")


def check_record(record: Any, where: str) -> None:
    """``ValueError`` naming ``where`` and the field, for a record not of this schema."""
    if not isinstance(record, dict):
        raise ValueError(f"{where}: a record is a JSON object, got {type(record).__name__}")
    for key, kind in FIELDS.items():
        if not isinstance(record.get(key), kind) or isinstance(record.get(key), bool):
            raise ValueError(
                f"{where}: field {key}: expected {kind.__name__}, got {record.get(key)!r}"
            )
    if record["schema"] != SCHEMA:
        raise ValueError(f"{where}: field schema: expected {SCHEMA!r}, got {record['schema']!r}")
    if record["verdict"] not in VERDICTS:
        raise ValueError(
            f"{where}: field verdict: expected one of {VERDICTS}, got {record['verdict']!r}"
        )
    if not RESULTS_FILE.fullmatch(record["results_file"]):
        raise ValueError(
            f"{where}: field results_file: expected submissions/<agent>/<run>.json, got "
            f"{record['results_file']!r}"
        )


def latest_verdicts(root: Path) -> dict[str, dict]:
    """The newest record of each results file under ``root`` (the leaderboard folder) that
    verified its current bytes, keyed by the record's ``results_file``
    (``submissions/<agent>/<run>.json``). Records of a file since changed (another SHA-256)
    or since removed are left out; a record that is not one (bad JSON, another schema)
    raises ``ValueError`` naming it."""
    latest: dict[str, dict] = {}
    current: dict[str, str | None] = {}
    for path in sorted((Path(root) / RECORDS).glob("*/*.json")):
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as error:
            raise ValueError(f"{path}: not a verification record ({error})") from None
        check_record(record, str(path))
        name = record["results_file"]
        if name not in current:
            results = Path(root) / name
            current[name] = sha256_bytes(results) if results.is_file() else None
        if record["results_sha256"] != current[name]:
            continue
        newest = latest.get(name)
        if newest is None or _when(record) >= _when(newest):
            latest[name] = record
    return latest


def _when(record: dict) -> datetime:
    try:
        when = datetime.fromisoformat(record["created"])
    except ValueError:
        raise ValueError(
            f"record of {record['results_file']}: field created: expected an ISO time, got "
            f"{record['created']!r}"
        ) from None
    return when if when.tzinfo else when.replace(tzinfo=UTC)


def timestamp(now: datetime | None = None) -> str:
    """An ISO time in UTC, as records' ``created`` read (to the microsecond: the newest of
    two records of one file is the later)."""
    return (now or datetime.now(UTC)).isoformat()
