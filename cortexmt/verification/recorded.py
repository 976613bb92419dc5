"""What a results file records of how its episodes were played, read back as the
:class:`~cortexmt.evaluation.EvalConfig` a replay needs.

An episode repeats exactly only if its agent, options, weights, split, observation scale,
lockstep batch and torch threads all do, and two of them are easy to miss:

* The batch: a torch agent's forward pass over a batch of 10 rows can give a row other bits
  than the same row alone (seen here: ``torch.nn.Linear`` on 1 row vs inside 10, at one
  thread), so an episode is replayed inside the whole batch the run played it in. The batch
  size is the recorded command's ``--batch-size``, else ``cortexmt-eval``'s default at the
  recorded commit.
* The threads: floating-point sums depend on the torch thread count, so the replay runs at
  the run's threads per worker (recorded since the harness records them; inferred from the
  run's cores and workers before that, and said so).

Every value used here has been checked by :func:`cortexmt.verification.inputs.check_recorded`.
"""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path
from typing import Any

from cortexmt.evaluation import EvalConfig
from cortexmt.leaderboard import migrated, observation_of, read_json
from cortexmt.verification.inputs import (
    NotVerifiable,
    VerifyError,
    check_commit,
    command_option,
)
from cortexmt.verification.weights import PROJECT

#: How the harness's own command line appears in a results file.
HARNESS = "cortexmt-eval"


def load_results(path: Path, schema: dict[str, Any]) -> dict[str, Any]:
    """The results file (migrated to the current schema version), checked against the
    leaderboard's schema only: verify replays any results file (one task, a few episodes),
    not just complete submissions."""
    import jsonschema

    data = migrated(path, read_json(path, follow_symlinks=True))
    error = jsonschema.exceptions.best_match(
        jsonschema.Draft202012Validator(schema).iter_errors(data)
    )
    if error is not None:
        where = "/".join(str(p) for p in error.path) or "(top level)"
        raise VerifyError(f"{path}: not a results file: field {where}: {error.message}")
    return data


def harness_arguments(data: dict[str, Any]) -> list[str] | None:
    """The recorded ``cortexmt-eval`` command's arguments; ``None`` if the file records
    another command (a script of its own), whose settings cannot be read."""
    try:
        words = shlex.split(data["command"])
    except ValueError:
        return None
    if not words or Path(words[0]).name != HARNESS:
        return None
    return words[1:]


def git_show(commit: str, path: str) -> str | None:
    """``path`` at ``commit`` of this checkout, or ``None`` where that cannot be read. The
    commit must be a full commit id: anything else could be an option to git."""
    check_commit(commit)
    try:
        shown = subprocess.run(
            ["git", "show", f"{commit}:{path}"], capture_output=True, text=True, cwd=PROJECT
        )
    except OSError:
        return None
    return shown.stdout if shown.returncode == 0 else None


def recorded_batch_size(data: dict[str, Any], arguments: list[str] | None) -> tuple[int, str]:
    """The lockstep batch size of the run, and how it is known: the command's
    ``--batch-size``, else ``cortexmt-eval``'s default at the recorded commit."""
    if arguments is None:
        raise NotVerifiable(
            f"the file records the command {data['command']!r}, not a {HARNESS} command, so the "
            "lockstep batch size its episodes were played in is unknown (and an episode of a "
            "batched agent can depend on its batch)"
        )
    given = command_option(arguments, "--batch-size")
    if given is not None:
        return int(given), "--batch-size in the recorded command"
    source = git_show(data["commit"], "cortexmt/cli/eval.py")
    found = re.search(r'"--batch-size",\s*type=int,\s*default=(\d+)', source or "")
    if found is None:
        raise NotVerifiable(
            f"the recorded command gives no --batch-size and {HARNESS}'s default at commit "
            f"{data['commit']} cannot be read (not in this checkout: fetch it), so the lockstep "
            "batch size is unknown"
        )
    return int(found.group(1)), f"{HARNESS}'s default at commit {data['commit'][:10]}"


def _positive_int(value: Any) -> bool:
    return type(value) is int and value >= 1


def recorded_threads(data: dict[str, Any], arguments: list[str] | None) -> tuple[int, str]:
    """The torch threads each worker played with, and how they are known."""
    hardware = data["hardware"]
    if _positive_int(hardware.get("threads_per_worker")):
        return hardware["threads_per_worker"], "recorded"
    given = command_option(arguments or [], "--threads")
    if given is not None:
        return int(given), "--threads in the recorded command"
    cpus, workers = hardware.get("cpus"), hardware.get("workers", 1)
    if not _positive_int(cpus) or not _positive_int(workers):
        return 1, "not recorded (1 assumed)"
    threads = max(1, cpus // workers)
    return threads, (
        f"inferred: {cpus} cpus / {workers} workers (files of this age do not record them, nor "
        "an OMP_NUM_THREADS that set fewer)"
    )


def recorded_config(path: Path, data: dict[str, Any]) -> tuple[EvalConfig, list[str]]:
    """The run's :class:`EvalConfig` as far as an episode depends on it (its weights are
    found by hash later: ``checkpoint`` is ``None`` here), and notes on how its batch size
    and threads are known."""
    arguments = harness_arguments(data)
    batch_size, batch_source = recorded_batch_size(data, arguments)
    threads, threads_source = recorded_threads(data, arguments)
    adaptation = data.get("adaptation") or {}
    config = EvalConfig(
        agent=data["agent"],
        tasks=tuple(data["tasks"]),
        split=data["split"],
        episodes=data["episodes_per_task"],
        agent_options=tuple((data.get("agent_options") or {}).items()),
        batch_size=batch_size,
        observation=observation_of(path, data),
        threads=threads,
        fewshot_demos=adaptation.get("demos", 0),
        adapt=adaptation.get("method", "te-search"),
    )
    notes = [
        f"batch size {batch_size} ({batch_source})",
        f"threads per worker: {threads} ({threads_source})",
    ]
    return config, notes
