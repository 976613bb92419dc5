"""Leaderboard tooling: find the leaderboard, check submissions, compare two runs on their
common tasks and seeds. Entries (a method's runs) are :mod:`cortexmt.leaderboard_entries`',
the generated pages :mod:`cortexmt.leaderboard_readme`'s, the pictures
:mod:`cortexmt.leaderboard_charts`'.

Without a folder named, the leaderboard is the one next to the package
(``cortexmt/../leaderboard``), whatever the current folder.

A submission is a results file from ``cortexmt-eval`` placed at
``leaderboard/submissions/<agent>/<run>.json`` (an import-path agent's folder has ``.`` for
``:``, :func:`submission_folder`). Validation only reads JSON: nothing in a submission is
ever executed. The agent a submission names is looked up in the registry, or by its import
path, to check its privileged flag (the class is imported where it can be, never
constructed; a module not importable here is taken as the file declares it, and said).

Results files are read in the current schema version (:data:`SCHEMA_VERSION`): an older file
is migrated in memory when read (:func:`migrated`), never rewritten, since a results file is
never edited once written.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt.agents import (
    AgentError,
    AgentModuleNotFound,
    _entry_points,
    import_agent_class,
    is_import_path,
    path_safe_name,
)
from cortexmt.catalogue import CATALOGUE, ObservationConfig
from cortexmt.evaluation import FIRST_SEED, SCHEMA_VERSION
from cortexmt.fewshot import adaptation_dir
from cortexmt.metrics import (
    SUBSET,
    aggregates,
    mean_and_standard_error,
    possible_scores,
    task_groups,
)

TOLERANCE = 1e-6
KNOWN = frozenset(s.name for s in CATALOGUE.select("known"))
UNKNOWN = frozenset(s.name for s in CATALOGUE.select("unknown"))
#: The largest results file read: 27 tasks x 100 episodes with few-shot adaptation records
#: take under 0.5 MB, so a bigger file is not a results file (and is never read whole).
MAX_SUBMISSION_BYTES = 4 * 2**20
MAX_SUBMISSION_SIZE = "4 MiB"
#: A submission's file name, ``<run>.json``: also the text and target of its README link.
RUN_FILE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*\.json")
LAYOUT = (
    "submissions/<agent>/<run>.json (<agent>: a registered name, or an import path with '.' "
    "for ':')"
)


class SubmissionError(ValueError):
    """A submission breaks a rule; the message names the file and the field."""


@dataclass(frozen=True)
class Submission:
    path: Path
    run: str
    data: dict[str, Any]


def _reject_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    duplicates = sorted({k for k in keys if keys.count(k) > 1})
    if duplicates:
        raise ValueError(f"duplicate keys {duplicates}")
    return dict(pairs)


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def _finite_float(text: str) -> float:
    """JSON numbers beyond a float's range (``1e400``) parse as infinities: refused, like NaN."""
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} is not a finite number")
    return value


def _finite_int(text: str) -> int:
    """An integer no float can hold would overflow wherever it is averaged or divided."""
    value = int(text)
    if abs(value) > sys.float_info.max:
        raise ValueError(f"an integer of {len(text)} digits is not a finite number")
    return value


def _too_large(path: Path, size: str) -> SubmissionError:
    return SubmissionError(
        f"{path}: larger than {MAX_SUBMISSION_SIZE} ({size}); a results file is at most "
        f"{MAX_SUBMISSION_BYTES} bytes"
    )


def check_regular_file(path: Path, follow_symlinks: bool = False) -> None:
    """Refuses anything but a regular file within the size cap, from its type alone and before
    it is opened: opening a FIFO waits for a writer for ever, a device such as ``/dev/zero``
    never ends, and a symbolic link in the leaderboard could publish a file from anywhere."""
    try:
        info = path.stat() if follow_symlinks else path.lstat()
    except OSError as error:
        raise SubmissionError(f"{path}: cannot be read ({error.strerror})") from None
    if stat.S_ISLNK(info.st_mode):
        raise SubmissionError(
            f"{path}: a symbolic link (to {os.readlink(path)}), expected a regular file: "
            "copy the results file into the leaderboard"
        )
    if stat.S_ISDIR(info.st_mode):
        raise SubmissionError(f"{path}: a folder, not a results file (expected {LAYOUT})")
    if not stat.S_ISREG(info.st_mode):
        raise SubmissionError(
            f"{path}: not a regular file (a FIFO, socket or device), expected a JSON file"
        )
    if info.st_size > MAX_SUBMISSION_BYTES:
        raise _too_large(path, f"{info.st_size} bytes")


def _read_capped(path: Path, follow_symlinks: bool) -> bytes:
    """The file's bytes, never more than the cap (a file may grow after it was checked); a
    FIFO swapped in after the check is opened without blocking and reads as empty."""
    check_regular_file(path, follow_symlinks)
    flags = os.O_RDONLY | os.O_NONBLOCK | (0 if follow_symlinks else os.O_NOFOLLOW)
    try:
        with os.fdopen(os.open(path, flags), "rb") as file:
            data = file.read(MAX_SUBMISSION_BYTES + 1)
    except OSError as error:
        raise SubmissionError(f"{path}: cannot be read ({error.strerror})") from None
    if len(data) > MAX_SUBMISSION_BYTES:
        raise _too_large(path, f"more than {MAX_SUBMISSION_BYTES} bytes")
    return data


def read_json(path: Path, follow_symlinks: bool = False) -> dict[str, Any]:
    """A JSON object from a regular file of at most :data:`MAX_SUBMISSION_BYTES`, with no
    duplicate key and no number that is not finite; ``follow_symlinks`` for files outside a
    leaderboard (``compare``)."""
    data = _read_capped(path, follow_symlinks)
    try:
        data = json.loads(
            data.decode("utf-8"),
            object_pairs_hook=_reject_duplicates,
            parse_constant=_reject_constant,
            parse_float=_finite_float,
            parse_int=_finite_int,
        )
    except ValueError as error:  # UnicodeDecodeError and JSONDecodeError included
        raise SubmissionError(f"{path}: not valid JSON ({error})") from None
    except RecursionError:
        raise SubmissionError(f"{path}: not valid JSON (nested too deeply to parse)") from None
    if not isinstance(data, dict):
        raise SubmissionError(f"{path}: expected a JSON object at the top level")
    return data


def migrated(path: Path, data: dict[str, Any]) -> dict[str, Any]:
    """A results file as the current schema reads it. Version 1 files predate ``render_size``:
    their runs rendered at ``image_size`` and cropped nothing, so that is the value they get.
    The validator, render, compare and verify all read files through here."""
    if data.get("schema_version") != 1:
        return data
    if "render_size" in data:
        raise SubmissionError(
            f"{path}: field render_size: schema version 1 has no render_size (version 2 does); "
            f"got schema_version 1 with render_size {data['render_size']!r}"
        )
    return {**data, "schema_version": SCHEMA_VERSION, "render_size": data.get("image_size")}


def observation_of(path: Path, data: dict[str, Any]) -> ObservationConfig:
    """The observation scale a (migrated) results file was measured at."""
    try:
        return ObservationConfig(data["image_size"], data["render_size"])
    except ValueError as error:
        raise SubmissionError(f"{path}: field render_size: {error}") from None


def check_submission(path: Path, schema: dict[str, Any], in_board: bool = True) -> Submission:
    """Checks one submission; raises :class:`SubmissionError` on the first broken rule.
    ``in_board=False`` checks a results file that is not (yet) in a leaderboard folder
    (``compare``): a symbolic link is followed, and neither its name, its folder nor its
    agent's registration is checked, since an unregistered agent object's runs compare too."""
    if in_board:
        check_regular_file(path)
        _check_run_name(path)
    data = migrated(path, read_json(path, follow_symlinks=not in_board))
    _check_schema(path, data, schema)
    observation_of(path, data)
    if in_board:
        _check_agent(path, data)
    _check_split_seeds(path, data)
    _check_tasks(path, data, complete=in_board)
    _check_episode_scores(path, data)
    _check_numbers(path, data)
    _check_adaptation(path, data)
    return Submission(path, path.stem, data)


def _check_schema(path: Path, data: dict[str, Any], schema: dict[str, Any]) -> None:
    import jsonschema

    errors = sorted(
        jsonschema.Draft202012Validator(schema).iter_errors(data), key=lambda e: list(e.path)
    )
    if errors:
        where = "/".join(str(p) for p in errors[0].path) or "(top level)"
        raise SubmissionError(f"{path}: field {where}: {errors[0].message}")


def _check_run_name(path: Path) -> None:
    """The file name is the README's link to the file: no character that markdown reads."""
    if not RUN_FILE.fullmatch(path.name):
        raise SubmissionError(
            f"{path}: a results file is named <run>.json, <run> of letters, digits, '_', '.' "
            f"and '-' starting with a letter or digit; got {path.name!r}"
        )


#: What a row says of an agent given by import path whose module is not importable here.
NOT_IMPORTABLE = "privileged as declared, agent not importable here"


def submission_folder(agent: str) -> str:
    """The folder of ``submissions/`` that holds the runs of ``agent``: its registered name,
    or its import path with ``:`` made ``.`` (``my_pkg.agent:MyAgent`` ->
    ``my_pkg.agent.MyAgent``), a name every file system takes."""
    return path_safe_name(agent)


def _check_agent(path: Path, data: dict[str, Any]) -> None:
    """The folder is the agent's, and the agent is privileged exactly when its code says so
    (its registration, or the class its import path names): a privileged agent listed as an
    entry would outrank every real one. An import-path agent whose module is not importable
    here is taken as the file declares it, and its row says so (:func:`agent_check_note`)."""
    agent = data["agent"]
    folder = submission_folder(agent)
    if path.parent.name != folder:
        named = f" (an import path's folder has '.' for ':', {folder!r})" if folder != agent else ""
        raise SubmissionError(
            f"{path}: field agent: {agent!r} must match its folder {path.parent.name!r}{named}"
        )
    try:
        declared = declared_privileged(agent)
    except LookupError as error:
        raise SubmissionError(f"{path}: field agent: {error.args[0]}") from None
    if declared is not None and data["privileged"] != declared:
        by_class = is_import_path(agent)
        raise SubmissionError(
            f"{path}: field privileged: {json.dumps(data['privileged'])}, but agent {agent!r} "
            f"is {'declared' if by_class else 'registered as'} {'' if declared else 'not '}"
            f"privileged{' by its class' if by_class else ''}"
        )


def declared_privileged(agent: str) -> bool | None:
    """The ``privileged`` flag the code of ``agent`` declares: its registration's
    (:func:`registered_privileged`), or that of the class its import path names (its module
    imported, the class never constructed); ``None`` where that module is not importable
    here. Raises ``LookupError`` where there is no flag to read."""
    if not is_import_path(agent):
        return registered_privileged(agent)
    try:
        agent_class = import_agent_class(agent)
    except AgentModuleNotFound:
        return None
    except (LookupError, AgentError) as error:
        raise LookupError(str(error)) from None
    flag = agent_class.privileged
    if not isinstance(flag, bool):
        raise LookupError(f"agent {agent!r} declares privileged = {flag!r}, not a bool")
    return flag


def agent_check_note(data: dict[str, Any]) -> str | None:
    """What a validated file's row says of its ``privileged`` flag: :data:`NOT_IMPORTABLE`
    for an agent given by import path whose module is not importable here (the flag taken as
    the file declares it), ``None`` where the agent's code was checked."""
    agent = data.get("agent")
    if not isinstance(agent, str) or not is_import_path(agent):
        return None
    try:
        return NOT_IMPORTABLE if declared_privileged(agent) is None else None
    except LookupError:
        return None  # a file the validator refuses: no row


@cache
def registered_privileged(agent: str) -> bool:
    """The ``privileged`` flag of the agent registered as ``agent``: its registered class's
    (the installed code's, never anything from a submission); the agent is not constructed,
    so no checkpoint is loaded. Raises ``LookupError`` where there is no flag to read."""
    points = _entry_points()
    if agent not in points:
        raise LookupError(
            f"{agent!r} is not a registered agent (registered here: {', '.join(sorted(points))})"
        )
    try:
        factory = points[agent].load()
    except (ImportError, AttributeError) as error:
        raise LookupError(
            f"agent {agent!r} ({points[agent].value}) cannot be loaded: {error}"
        ) from error
    flag = getattr(factory, "privileged", None)
    if not isinstance(flag, bool):
        raise LookupError(
            f"agent {agent!r} is registered as {points[agent].value}, which declares no "
            "privileged flag (register the Agent class, or give the factory a bool `privileged`)"
        )
    return flag


def _check_split_seeds(path: Path, data: dict[str, Any]) -> None:
    """A split is a fixed range of reset seeds; a file may not name one and run another (the
    demonstrations' seeds 0, 1, ... are training data, in no split)."""
    first = FIRST_SEED[data["split"]]
    if data["first_seed"] != first:
        raise SubmissionError(
            f"{path}: field first_seed: {data['first_seed']}, but split {data['split']!r} "
            f"starts at seed {first} (its episodes run on seeds {first}+i)"
        )


def _check_tasks(path: Path, data: dict[str, Any], complete: bool = True) -> None:
    """CortexMT tasks on the split's seeds; ``complete``: every task of a setting (a
    leaderboard submission), not any subset (a quick A/B that ``compare`` reads)."""
    tasks = set(data["tasks"])
    unknown_names = sorted(tasks - KNOWN - UNKNOWN)
    if unknown_names:
        raise SubmissionError(f"{path}: field tasks: not CortexMT tasks: {unknown_names}")
    if complete and tasks not in (KNOWN, UNKNOWN, KNOWN | UNKNOWN):
        missing = sorted((KNOWN if tasks & KNOWN else UNKNOWN) - tasks)
        raise SubmissionError(
            f"{path}: field tasks: a submission covers all 12 known tasks and/or all 15 "
            f"unseen tasks; missing {missing}"
        )
    expected = [data["first_seed"] + i for i in range(data["episodes_per_task"])]
    for name, entry in data["tasks"].items():
        seeds = [e["seed"] for e in entry["episodes"]]
        if len(seeds) != data["episodes_per_task"]:
            raise SubmissionError(
                f"{path}: field tasks/{name}/episodes: {len(seeds)} episodes, "
                f"episodes_per_task says {data['episodes_per_task']}"
            )
        if seeds != expected:
            raise SubmissionError(
                f"{path}: field tasks/{name}/episodes: seeds must be {expected[0]}.."
                f"{expected[-1]} in order (split {data['split']})"
            )


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=TOLERANCE, abs_tol=TOLERANCE)


def _check_episode_scores(path: Path, data: dict[str, Any]) -> None:
    """Each episode's score is its task's metric of its own record, not a number to trust."""
    for name, entry in data["tasks"].items():
        metric = CATALOGUE.get(name).metric
        for index, episode in enumerate(entry["episodes"]):
            where = f"{path}: field tasks/{name}/episodes/{index}"
            if episode["success_last"] and not episode["success_any"]:
                raise SubmissionError(
                    f"{where}: success_last is true but success_any false (the last step is a step)"
                )
            possible = possible_scores(metric, episode)
            if not any(_close(episode["score"], score) for score in possible):
                raise SubmissionError(
                    f"{where}: score {episode['score']}, but the metric ({metric.describe()}) "
                    f"gives {' or '.join(map(str, possible))} (return {episode['return']}, "
                    f"success_last {json.dumps(episode['success_last'])}, "
                    f"success_any {json.dumps(episode['success_any'])})"
                )


def _check_adaptation(path: Path, data: dict[str, Any]) -> None:
    """A few-shot run records one adaptation per unseen task it ran, and only those."""
    adaptation = data.get("adaptation")
    if adaptation is None:
        return
    adapted, unseen = set(adaptation["tasks"]), set(data["tasks"]) & UNKNOWN
    if not adapted:
        raise SubmissionError(
            f"{path}: field adaptation/tasks: no adapted task, expected one record per unseen "
            f"task of the file ({len(unseen)})"
        )
    if adapted != unseen:
        raise SubmissionError(
            f"{path}: field adaptation/tasks: expected the file's unseen tasks; missing "
            f"{sorted(unseen - adapted)}, not run {sorted(adapted - unseen)}"
        )


def _check_numbers(path: Path, data: dict[str, Any]) -> None:
    for name, entry in data["tasks"].items():
        scores = [e["score"] for e in entry["episodes"]]
        any_rate = 100.0 * float(np.mean([e["success_any"] for e in entry["episodes"]]))
        for field, value in (
            ("mean", np.mean(scores)),
            ("std", np.std(scores)),
            ("success_any", any_rate),
        ):
            if not _close(entry[field], float(value)):
                raise SubmissionError(
                    f"{path}: field tasks/{name}/{field}: {entry[field]} does not recompute "
                    f"from the episodes ({float(value)})"
                )
    expected = aggregates({n: e["mean"] for n, e in data["tasks"].items()})
    if not any(key.endswith(SUBSET) for key in data["aggregates"]):
        # a subset's file written before the ``_subset`` averages existed has none of them
        expected = {k: v for k, v in expected.items() if not k.endswith(SUBSET)}
    if set(expected) != set(data["aggregates"]):
        raise SubmissionError(
            f"{path}: field aggregates: expected keys {sorted(expected)}, "
            f"got {sorted(data['aggregates'])}"
        )
    for key, value in expected.items():
        if not _close(data["aggregates"][key], value):
            raise SubmissionError(
                f"{path}: field aggregates/{key}: {data['aggregates'][key]} does not recompute "
                f"from the task means ({value})"
            )


class LeaderboardNotFound(FileNotFoundError):
    """No leaderboard folder where one was looked for; the message says where."""


#: The checkout's leaderboard folder, next to the package: ``cortexmt/../leaderboard``.
PACKAGE_LEADERBOARD = Path(__file__).resolve().parent.parent / "leaderboard"


def find_root(root: Path | None = None) -> Path:
    """The leaderboard folder: ``root`` when given, else the one next to the installed
    package (a checkout installed in place), whatever the current folder. A leaderboard
    folder holds ``schema.json`` (and ``submissions/<agent>/<run>.json``)."""
    candidate = PACKAGE_LEADERBOARD if root is None else Path(root)
    if (candidate / "schema.json").is_file():
        return candidate
    if root is None:
        raise LeaderboardNotFound(
            f"no leaderboard folder next to the cortexmt package (looked for "
            f"{candidate / 'schema.json'}; a copy installed outside a checkout has none): "
            "pass --root DIR, the leaderboard folder of a CortexMT checkout"
        )
    raise LeaderboardNotFound(
        f"{candidate} is not a leaderboard folder: it has no schema.json "
        "(--root names the folder that holds schema.json and submissions/)"
    )


def _is_folder(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink()


def submissions(root: Path) -> list[Path]:
    """Everything in ``submissions/`` and in its agents' folders, results files or not: each
    is then validated or refused by name, none skipped unseen."""
    folder = root / "submissions"
    if not folder.exists() and not folder.is_symlink():
        return []
    if not _is_folder(folder):
        check_regular_file(folder)  # a link is refused as one
        raise SubmissionError(f"{folder}: not a folder (expected {LAYOUT})")
    found: list[Path] = []
    for entry in sorted(folder.iterdir()):
        found += sorted(entry.iterdir()) if _is_folder(entry) else [entry]
    return [path for path in found if not _is_own_adaptation_folder(path)]


def _is_own_adaptation_folder(path: Path) -> bool:
    """The harness's few-shot adaptations (``<run>.json.adapted/``, git-ignored) beside the
    results file they belong to: part of that run, not a submission of their own. Without
    the results file next to it, such a folder is refused like any other."""
    results = path.with_name(path.name.removesuffix(".adapted"))
    return (
        _is_folder(path)
        and adaptation_dir(results) == path  # the name is <results>.adapted
        and results.is_file()
        and not results.is_symlink()
    )


def _check_board_entry(root: Path, path: Path, schema: dict[str, Any]) -> Submission:
    """One entry of the leaderboard's submissions: a results file in its agent's folder."""
    if path.parent == root / "submissions":
        check_regular_file(path)  # a link or a FIFO is refused as what it is
        raise SubmissionError(f"{path}: not in an agent's folder (expected {LAYOUT})")
    return check_submission(path, schema)


def check_all_submissions(root: Path) -> list[Submission]:
    schema = read_json(root / "schema.json")
    return [_check_board_entry(root, path, schema) for path in submissions(root)]


# --- rendering ------------------------------------------------------------------------

_BENCHMARK_TITLES = {"adroit": "Adroit", "dmc": "DMC", "metaworld": "MetaWorld"}


def _cell(value: float | None) -> str:
    return "—" if value is None else f"{value:.1f}"


def _spread(error: float | None) -> str:
    return "" if error is None else f" ± {error:.1f}"


def _episode_scores(s: Submission, names: Iterable[str]) -> dict[str, list[float]]:
    return {name: [e["score"] for e in s.data["tasks"][name]["episodes"]] for name in names}


def _agent_label(s: Submission) -> str:
    """The agent, then what tells its rows apart: the checkpoint's file name (one agent
    ships several trained configurations) with the start of its hash (a file may be
    retrained, its older runs stay) and the options it ran with."""
    mark = " †" if s.data["privileged"] else ""
    checkpoint = s.data.get("checkpoint")
    details = (
        [f"{_checkpoint_name(checkpoint['path'])}@{checkpoint['sha256'][:8]}"] if checkpoint else []
    )
    options = s.data.get("agent_options") or {}
    details += [f"{k}={v}" for k, v in sorted(options.items())]
    detail = f" ({', '.join(details)})" if details else ""
    return f"{s.data['agent']}{detail}{mark}"


def _checkpoint_name(path: str) -> str:
    """The file's stem; a training run's ``epochNNN`` file also names its run folder."""
    path = Path(path)
    return f"{path.parent.name}/{path.stem}" if path.stem.startswith("epoch") else path.stem


# --- comparison -----------------------------------------------------------------------


#: The rows of a comparison: the aggregates that average tasks, by their titles.
_COMPARISON_TITLES = {
    **_BENCHMARK_TITLES,
    "tasks_avg": "Tasks avg",
    "few_shot_mean": "few-shot mean",
}


def _comparison_groups(names: set[str]) -> list[tuple[str, list[str]]]:
    """The aggregates over the tasks both runs have, per known benchmark, then overall: whole
    ones by their titles, those of which both ran only some (two or more: one task is its
    own row) as the mean over those, titled with how many (``Tasks avg (2 of 12)``)."""
    groups = []
    for key, group in task_groups().items():
        ran = [name for name in group if name in names]
        if len(ran) == len(group):
            groups.append((_COMPARISON_TITLES[key], group))
        elif len(ran) >= 2:
            groups.append((f"{_COMPARISON_TITLES[key]} ({len(ran)} of {len(group)})", ran))
    return groups


def _compared_tasks(a: Submission, b: Submission, shared: list[str]) -> str:
    """The line that says which tasks a comparison is over, and which it leaves out."""
    named = {frozenset(KNOWN): "the 12 known tasks", frozenset(UNKNOWN): "the 15 unseen tasks"}
    named[frozenset(KNOWN | UNKNOWN)] = "all 27 tasks"
    what = named.get(frozenset(shared), ", ".join(shared))
    alone = [len(set(s.data["tasks"]) - set(shared)) for s in (a, b)]
    left_out = f" (left out, run by one only: A {alone[0]}, B {alone[1]})" if any(alone) else ""
    return f"Compared on the tasks both ran: {what}{left_out}."


def _plus_minus(mean: float, error: float | None) -> str:
    return _cell(mean) + _spread(error)


def paired_difference(
    a: Submission,
    b: Submission,
    names: Iterable[str],
    weight: float = 1.0,
    shared_seeds: bool = False,
) -> tuple[float, float | None]:
    """The mean over ``names`` of A - ``weight`` x B and its paired standard error: episode
    by episode on the same seeds, whose shared difficulty cancels. Refuses runs whose
    episodes of a task were played on other seeds, or with ``shared_seeds`` pairs the
    episodes of the seeds both played (runs of 30 and 100 test episodes share 30)."""
    names = list(names)
    if not shared_seeds:
        _check_same_seeds(a, b, names)
    differences = {}
    for name in names:
        by_seed = [
            {e["seed"]: e["score"] for e in s.data["tasks"][name]["episodes"]} for s in (a, b)
        ]
        seeds = [seed for seed in by_seed[0] if seed in by_seed[1]]
        if not seeds:
            raise SubmissionError(f"{name}: {a.path} and {b.path} played no seed in common")
        differences[name] = [by_seed[0][k] - weight * by_seed[1][k] for k in seeds]
    return mean_and_standard_error(differences)


def _episode_seeds(s: Submission, name: str) -> list[int]:
    return [e["seed"] for e in s.data["tasks"][name]["episodes"]]


def _check_same_seeds(a: Submission, b: Submission, names: Iterable[str]) -> None:
    for name in names:
        seeds = [_episode_seeds(s, name) for s in (a, b)]
        if seeds[0] != seeds[1]:
            raise _other_seeds(name, a, b, seeds)


def _other_seeds(
    name: str, a: Submission, b: Submission, seeds: list[list[int]]
) -> SubmissionError:
    return SubmissionError(
        f"{name}: {a.path} ran seeds {seeds[0]}, {b.path} ran {seeds[1]}; "
        "a paired comparison needs the same seeds"
    )


def _on_shared_seeds(
    a: Submission, b: Submission, names: list[str]
) -> tuple[Submission, Submission, str | None]:
    """Both runs cut to the episodes of the seeds both played on each task (a 30-episode
    run shares its first 10 seeds with a 10-episode one), and a note saying so when that
    leaves some out; refuses a task on which they share no seed."""
    kept: dict[str, set[int]] = {}
    for name in names:
        seeds = [_episode_seeds(s, name) for s in (a, b)]
        kept[name] = set(seeds[0]) & set(seeds[1])
        if not kept[name]:
            raise _other_seeds(name, a, b, seeds)
    counts = [sum(len(s.data["tasks"][n]["episodes"]) for n in names) for s in (a, b)]
    common = sum(len(seeds) for seeds in kept.values())
    if counts == [common, common]:
        return a, b, None

    def cut(s: Submission) -> Submission:
        tasks = {
            name: {**task, "episodes": [e for e in task["episodes"] if e["seed"] in kept[name]]}
            for name, task in s.data["tasks"].items()
            if name in kept
        }
        return Submission(s.path, s.run, {**s.data, "tasks": tasks})

    note = (
        f"On the {common} episodes (task, seed) both played: A played {counts[0]}, "
        f"B {counts[1]} on these tasks; every column is over the shared ones."
    )
    return cut(a), cut(b), note


def compare(a: Submission, b: Submission) -> str:
    """A markdown table of two runs and their difference A - B with its paired standard
    error, over the tasks both ran (any: one task each is a quick A/B), on the seeds both
    played, at the same observation scale (other frames are another benchmark): first the
    aggregates of those tasks (whole, or marked with how many of theirs ran), then task by
    task (where the gap of an aggregate comes from). A line says which tasks were compared."""
    scales = [observation_of(s.path, s.data) for s in (a, b)]
    if scales[0] != scales[1]:
        raise SubmissionError(
            f"{a.path} was measured at {scales[0]}, {b.path} at {scales[1]}; runs at different "
            "observation scales (image size, render size) are not compared"
        )
    shared = [s.name for s in CATALOGUE if s.name in a.data["tasks"] and s.name in b.data["tasks"]]
    if not shared:
        raise SubmissionError(
            f"{a.path} and {b.path} share no task: A ran {sorted(a.data['tasks'])}, "
            f"B ran {sorted(b.data['tasks'])}"
        )
    groups = _comparison_groups(set(shared))
    labels = [f"A: {_agent_label(a)}, {a.path}", f"B: {_agent_label(b)}, {b.path}"]
    compared = _compared_tasks(a, b, shared)
    a, b, note = _on_shared_seeds(a, b, sorted(shared))
    lines = [*labels, *([note] if note else []), compared]
    if groups:
        lines += ["", "| aggregate | A | B | A - B (paired) |", "|---|---|---|---|"]
        lines += [_comparison_row(title, a, b, names) for title, names in groups]
    lines += ["", "| task | A | B | A - B (paired) |", "|---|---|---|---|"]
    lines += [_comparison_row(name, a, b, [name]) for name in shared]
    return "\n".join(lines)


def _comparison_row(title: str, a: Submission, b: Submission, names: list[str]) -> str:
    cells = [_plus_minus(*mean_and_standard_error(_episode_scores(s, names))) for s in (a, b)]
    cells.append(_plus_minus(*paired_difference(a, b, names)))
    return f"| {title} | {' | '.join(cells)} |"
