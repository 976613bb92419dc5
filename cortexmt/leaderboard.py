"""Leaderboard tooling: find the leaderboard, check submissions, compare two runs on the same
seeds. The generated README is :mod:`cortexmt.leaderboard_readme`'s, the pictures
:mod:`cortexmt.leaderboard_charts`'.

Without a folder named, the leaderboard is the one next to the package
(``cortexmt/../leaderboard``), whatever the current folder.

A submission is a results file from ``cortexmt-eval`` placed at
``leaderboard/submissions/<agent>/<run>.json``. Validation only reads JSON: nothing in a
submission is ever imported or executed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt.catalogue import CATALOGUE
from cortexmt.metrics import (
    aggregates,
    mean_and_standard_error,
    task_groups,
)

TOLERANCE = 1e-6
KNOWN = frozenset(s.name for s in CATALOGUE.select("known"))
UNKNOWN = frozenset(s.name for s in CATALOGUE.select("unknown"))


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


def read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(
            path.read_text(), object_pairs_hook=_reject_duplicates, parse_constant=_reject_constant
        )
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise SubmissionError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(data, dict):
        raise SubmissionError(f"{path}: expected a JSON object at the top level")
    return data


def check_submission(path: Path, schema: dict[str, Any], in_board: bool = True) -> Submission:
    """Checks one submission; raises :class:`SubmissionError` on the first broken rule.
    ``in_board=False`` checks a results file that is not (yet) in a leaderboard folder."""
    import jsonschema

    data = read_json(path)
    errors = sorted(
        jsonschema.Draft202012Validator(schema).iter_errors(data), key=lambda e: list(e.path)
    )
    if errors:
        where = "/".join(str(p) for p in errors[0].path) or "(top level)"
        raise SubmissionError(f"{path}: field {where}: {errors[0].message}")
    if in_board and path.parent.name != data["agent"]:
        raise SubmissionError(
            f"{path}: field agent: {data['agent']!r} must match its folder {path.parent.name!r}"
        )
    _check_tasks(path, data)
    _check_numbers(path, data)
    return Submission(path, path.stem, data)


def _check_tasks(path: Path, data: dict[str, Any]) -> None:
    tasks = set(data["tasks"])
    unknown_names = sorted(tasks - KNOWN - UNKNOWN)
    if unknown_names:
        raise SubmissionError(f"{path}: field tasks: not CortexMT tasks: {unknown_names}")
    if tasks not in (KNOWN, UNKNOWN, KNOWN | UNKNOWN):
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


def submissions(root: Path) -> list[Path]:
    return sorted((root / "submissions").glob("*/*.json"))


def check_all_submissions(root: Path) -> list[Submission]:
    schema = read_json(root / "schema.json")
    return [check_submission(path, schema) for path in submissions(root)]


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
    """The aggregates both runs have every task of: per known benchmark, then overall."""
    return [
        (_COMPARISON_TITLES[key], group)
        for key, group in task_groups().items()
        if set(group) <= names
    ]


def _plus_minus(mean: float, error: float | None) -> str:
    return _cell(mean) + _spread(error)


def compare(a: Submission, b: Submission) -> str:
    """A markdown table of two runs and their difference A - B with its paired standard
    error, over the aggregates whose tasks both ran on the same seeds."""
    shared = set(a.data["tasks"]) & set(b.data["tasks"])
    for name in sorted(shared):
        seeds = [[e["seed"] for e in s.data["tasks"][name]["episodes"]] for s in (a, b)]
        if seeds[0] != seeds[1]:
            raise SubmissionError(
                f"{name}: {a.path} ran seeds {seeds[0]}, {b.path} ran {seeds[1]}; "
                "a paired comparison needs the same seeds"
            )
    groups = _comparison_groups(shared)
    if not groups:
        raise SubmissionError(f"{a.path} and {b.path} share no complete set of tasks")
    lines = [
        f"A: {_agent_label(a)}, {a.path}",
        f"B: {_agent_label(b)}, {b.path}",
        "",
        "| aggregate | A | B | A - B (paired) |",
        "|---|---|---|---|",
    ]
    for title, names in groups:
        scores_a, scores_b = _episode_scores(a, names), _episode_scores(b, names)
        difference = {n: np.subtract(scores_a[n], scores_b[n]) for n in names}
        cells = [
            _plus_minus(*mean_and_standard_error(scores))
            for scores in (scores_a, scores_b, difference)
        ]
        lines.append(f"| {title} | {' | '.join(cells)} |")
    return "\n".join(lines)
