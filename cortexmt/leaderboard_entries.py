"""Leaderboard entries: a method with its recipe and the results files of its training seeds.

An entry is a small manifest, ``leaderboard/entries/<name>.json``, written by
``cortexmt-leaderboard submit`` (never by hand): a name, a one-line description, a link
(paper or code), its setting (known or unseen tasks), its role on the board (``headline``:
ranked; ``ablation``: a study of a headline method, on its own page; ``reference``: the
expert and random bounds, listed under the ranked rows) and its runs, each a results file
under ``submissions/`` pinned by the SHA-256 of its bytes (results files are never edited)
with the weights it played and its training seed. Every results file not named by an entry
stays where it is and is listed on the archive page.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Iterable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from cortexmt.leaderboard import (
    KNOWN,
    UNKNOWN,
    Submission,
    SubmissionError,
    check_submission,
    read_json,
    submission_folder,
)
from cortexmt.verification.records import sha256_bytes

ENTRY_SCHEMA = "cortexmt-entry/1"
#: An entry's name: its manifest's file name and its row's label.
ENTRY_NAME = re.compile(r"[a-z0-9][a-z0-9-]{0,63}")
ROLES = ("headline", "ablation", "reference")
#: Each setting's tasks and the aggregate its rows are ranked by.
SETTINGS = {"known": (KNOWN, "tasks_avg"), "unknown": (UNKNOWN, "few_shot_mean")}
#: Test episodes per task a ranked run needs (the paper's tables' statistics at cpu scale).
MIN_EPISODES = {"known": 30, "unknown": 20}
#: Colours of the charts' palette; an entry keeps the one it was given when it was made.
PALETTE_SIZE = 9


class EntryError(SubmissionError):
    """An entry's manifest breaks a rule, or a submission cannot join an entry."""


@dataclass(frozen=True)
class EntryRun:
    """One training seed's results file, as the entry pins it."""

    file: str  # relative to the leaderboard folder: submissions/<folder>/<run>.json
    sha256: str
    weights: str | None  # the SHA-256 of the weights the run played (None: none recorded)
    training_seed: int | None


@dataclass(frozen=True)
class Entry:
    name: str
    title: str
    description: str
    link: str
    setting: str
    role: str
    color: int
    runs: tuple[EntryRun, ...]

    @property
    def key(self) -> str:
        """The aggregate the entry is ranked by."""
        return SETTINGS[self.setting][1]

    def to_json(self) -> str:
        return json.dumps({"schema": ENTRY_SCHEMA, **asdict(self)}, indent=1) + "\n"


def entries_dir(root: Path) -> Path:
    return root / "entries"


def setting_of(s: Submission) -> str | None:
    """The setting whose every task a results file covers (known first)."""
    tasks = set(s.data["tasks"])
    return next((name for name, (names, _) in SETTINGS.items() if tasks >= names), None)


def training_seed(s: Submission) -> int | None:
    training = (s.data.get("config") or {}).get("training") or {}
    seed = (training.get("train") or {}).get("seed")
    return seed if isinstance(seed, int) else None


def _text(path: Path, data: dict, name: str, limit: int = 300) -> str:
    value = data.get(name)
    if not isinstance(value, str) or len(value) > limit or "\n" in value:
        raise EntryError(f"{path}: field {name}: expected one line of text, got {value!r}")
    return value


def read_entry(path: Path) -> Entry:
    """One manifest, every field checked (a manifest is untrusted input like a submission)."""
    return entry_from_dict(path, read_json(path))


def entry_from_dict(path: Path, data: dict[str, Any]) -> Entry:
    if data.get("schema") != ENTRY_SCHEMA:
        raise EntryError(f"{path}: field schema: expected {ENTRY_SCHEMA!r}")
    name = _text(path, data, "name")
    if not ENTRY_NAME.fullmatch(name) or path.name != f"{name}.json":
        raise EntryError(
            f"{path}: an entry <name> (lower-case letters, digits, '-') in <name>.json"
        )
    if data.get("setting") not in SETTINGS or data.get("role") not in ROLES:
        raise EntryError(f"{path}: setting must be one of {list(SETTINGS)}, role one of {ROLES}")
    color = data.get("color")
    if not isinstance(color, int) or isinstance(color, bool) or not 0 <= color < PALETTE_SIZE:
        raise EntryError(f"{path}: field color: an integer in 0..{PALETTE_SIZE - 1}")
    runs = data.get("runs")
    if not isinstance(runs, list) or not runs:
        raise EntryError(f"{path}: field runs: a non-empty list")
    return Entry(
        name,
        _text(path, data, "title", 80),
        _text(path, data, "description"),
        _text(path, data, "link"),
        data["setting"],
        data["role"],
        color,
        tuple(_read_run(path, run) for run in runs),
    )


def _read_run(path: Path, run: Any) -> EntryRun:
    keys = {"file", "sha256", "weights", "training_seed"}
    if not isinstance(run, dict) or set(run) != keys:
        raise EntryError(f"{path}: each of runs has exactly the fields {sorted(keys)}")
    file, sha, weights, seed = (run[k] for k in ("file", "sha256", "weights", "training_seed"))
    hexes = re.compile(r"[0-9a-f]{64}")
    if not isinstance(file, str) or not re.fullmatch(r"submissions/[^/]+/[^/]+\.json", file):
        raise EntryError(f"{path}: runs/file: submissions/<folder>/<run>.json, got {file!r}")
    if not isinstance(sha, str) or not hexes.fullmatch(sha):
        raise EntryError(f"{path}: runs/sha256 of {file}: 64 hex digits")
    if weights is not None and (not isinstance(weights, str) or not hexes.fullmatch(weights)):
        raise EntryError(f"{path}: runs/weights of {file}: 64 hex digits or null")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
        raise EntryError(f"{path}: runs/training_seed of {file}: an integer or null")
    return EntryRun(file, sha, weights, seed)


def read_entries(root: Path) -> list[Entry]:
    folder = entries_dir(root)
    if not folder.is_dir():
        return []
    paths = sorted(folder.iterdir())
    strays = [p.name for p in paths if p.suffix != ".json" or not p.is_file()]
    if strays:
        raise EntryError(f"{folder}: only <entry>.json manifests belong here, found {strays}")
    return [read_entry(p) for p in paths]


def check_entries(root: Path, checked: Iterable[Submission]) -> list[Entry]:
    """The manifests, each run checked against the validated submissions: the file is there
    with the pinned bytes, covers the entry's setting on the test split (with the episodes
    a ranked row needs), all runs of one agent, and no file in two entries."""
    by_file = {s.path.relative_to(root).as_posix(): s for s in checked}
    entries, owner = read_entries(root), {}
    for entry in entries:
        agents = set()
        for run in entry.runs:
            where = f"entry {entry.name}: {run.file}"
            s = by_file.get(run.file)
            if s is None:
                raise EntryError(f"{where}: no such submission")
            if sha256_bytes(s.path) != run.sha256:
                raise EntryError(f"{where}: its bytes are not those the entry pinned (edited?)")
            _check_joins(entry, s, where)
            if run.file in owner:
                raise EntryError(f"{where}: already a run of entry {owner[run.file]}")
            owner[run.file] = entry.name
            agents.add(s.data["agent"])
        if len(agents) > 1:
            raise EntryError(f"entry {entry.name}: runs of several agents {sorted(agents)}")
    return entries


def _check_joins(entry: Entry, s: Submission, where: str) -> None:
    if not set(s.data["tasks"]) >= SETTINGS[entry.setting][0]:
        raise EntryError(f"{where}: does not cover every {entry.setting} task")
    if s.data["split"] != "test":
        raise EntryError(f"{where}: a {s.data['split']} run; entries hold test runs only")
    minimum = MIN_EPISODES[entry.setting]
    if entry.role != "reference" and s.data["episodes_per_task"] < minimum:
        raise EntryError(
            f"{where}: {s.data['episodes_per_task']} episodes per task, an entry's runs need "
            f">= {minimum}"
        )


def submit(
    root: Path,
    schema: dict[str, Any],
    results: Path,
    name: str,
    title: str | None = None,
    description: str | None = None,
    link: str | None = None,
    role: str | None = None,
    setting: str | None = None,
) -> tuple[Entry, Path]:
    """Validates ``results``, puts it at ``submissions/<folder>/<run>.json`` (a file already
    there must be the same bytes) and adds it to entry ``name``, making the entry if it is
    new (``description`` then required); returns the entry and the file's place."""
    if not ENTRY_NAME.fullmatch(name):
        raise EntryError(f"entry name: lower-case letters, digits and '-', got {name!r}")
    s = check_submission(results, schema, in_board=False)
    target = root / "submissions" / submission_folder(s.data["agent"]) / results.name
    if target.exists() and sha256_bytes(target) != sha256_bytes(results):
        raise EntryError(f"{target} exists with other bytes: a new run needs a new file name")
    manifest = entries_dir(root) / f"{name}.json"
    entry = read_entry(manifest) if manifest.exists() else None
    run_setting = setting or (entry.setting if entry else setting_of(s))
    if run_setting is None:
        raise EntryError(f"{results}: covers neither all known nor all unseen tasks")
    entry = entry or _new_entry(root, name, title, description, link, role, run_setting)
    entry = _updated(entry, title, description, link, role)
    relative = target.relative_to(root).as_posix()
    if any(run.file == relative for run in entry.runs):
        raise EntryError(f"entry {name} already holds {relative}")
    _check_joins(entry, s, f"entry {name}: {relative}")
    checkpoint = s.data.get("checkpoint") or {}
    run = EntryRun(relative, sha256_bytes(results), checkpoint.get("sha256"), training_seed(s))
    entry = replace(entry, runs=(*entry.runs, run))
    entry_from_dict(manifest, json.loads(entry.to_json()))  # the manifest's own rules
    if not target.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(results, target)
    check_submission(target, schema)  # in the board now: name, folder and agent rules too
    _write(manifest, entry.to_json())
    return entry, target


def _new_entry(root, name, title, description, link, role, setting) -> Entry:
    if not description:
        raise EntryError(f"entry {name} is new: give it --description (one line)")
    # distinct among the entries drawn together (one setting's headline rows and references)
    drawn = ("headline", "reference")
    together = [e for e in read_entries(root) if e.setting == setting and e.role in drawn]
    taken = {e.color for e in together}
    color = next((c for c in range(PALETTE_SIZE) if c not in taken), len(taken) % PALETTE_SIZE)
    return Entry(
        name, title or name, description, link or "", setting, role or "headline", color, ()
    )


def _updated(entry: Entry, title, description, link, role) -> Entry:
    given = {"title": title, "description": description, "link": link, "role": role}
    if role is not None and role not in ROLES:
        raise EntryError(f"--role must be one of {ROLES}, got {role!r}")
    return replace(entry, **{k: v for k, v in given.items() if v is not None})


def _write(path: Path, text: str) -> None:
    from cortexmt.atomic import write_atomically

    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, lambda temporary: Path(temporary).write_text(text))
