"""The few-shot setting in the harness: adapt once per unseen task, then play its episodes.

The harness owns an adaptation. Before any episode of an unseen task, the agent adapts
from the first ``demos`` demonstrations of the task's dataset (seeds below the validation
and test seeds) and returns arrays (made once, :func:`prepare`). They are written next to
the results (``<out>.adapted/<task>.safetensors``, atomically), so a resumed run reuses
them, with the run they belong to (``made-by.json``: weights, commit, CPU, threads, method
and demos), so that no other run reuses them; and they are recorded in the results: the
arrays themselves when small (a task embedding), their digest always, and the time taken
(recorded once). Whichever process plays the task hands the file to its agent once
(:func:`apply`).
"""

from __future__ import annotations

import hashlib
import json
import time
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt.agents import Agent, TaskInfo
from cortexmt.atomic import write_atomically
from cortexmt.catalogue import DEFAULT_OBSERVATION, ObservationConfig
from cortexmt.journal import differences

#: Adaptations up to this many numbers are written into the results file itself.
INLINE_LIMIT = 4096

#: Beside the adaptation files: the fingerprint of the run that made them.
MADE_BY = "made-by.json"


class AdaptationError(ValueError):
    """Saved adaptations this run may not reuse: another run's, or of no known run."""


def adaptation_dir(out: Path) -> Path:
    return out.with_name(out.name + ".adapted")


def demonstrations(task: str, count: int, observation: ObservationConfig = DEFAULT_OBSERVATION):
    """The first ``count`` demos of ``task`` at the ``observation`` scale (the one its
    episodes are played at) as training windows."""
    from cortexmt.datasets import DemoWindows, first_demonstrations

    chosen = first_demonstrations(task, count, observation)
    windows = DemoWindows.from_episodes({task: chosen}, observation)
    return windows, [int(e["seed"]) for e in chosen]


def prepare(
    agent: Agent,
    tasks,
    count: int,
    method: str,
    out: Path,
    made_by: dict[str, Any],
    observation: ObservationConfig = DEFAULT_OBSERVATION,
) -> dict[str, dict[str, Any]]:
    """Adapts to every task from its demos at ``observation`` (or reuses the adaptation this
    run saved, ``made_by`` being the run's fingerprint); returns the records by task."""
    from safetensors.numpy import load_file

    claim_folder(adaptation_dir(out), made_by)
    records = {}
    for task in tasks:
        info = TaskInfo.of(task)
        if info.known_index is not None:
            raise ValueError(f"{task} is a known task: the few-shot setting is for unseen tasks")
        path = adaptation_dir(out) / f"{task}.safetensors"
        if not path.exists():
            data, seeds = demonstrations(task, count, observation)
            start = time.perf_counter()
            state = agent.adapt(info, data, method)
            write_adaptation(path, state, time.perf_counter() - start, seeds, method)
        records[task] = record(path, load_file(path))
    return records


def claim_folder(folder: Path, made_by: dict[str, Any]) -> None:
    """Refuses a folder of another run's adaptations (a results file deleted and its run
    started again on other weights, say): their arrays would be played as this run's, with
    nothing in the results to tell. An empty or new folder is given this run's record."""
    record = folder / MADE_BY
    current = json.loads(json.dumps(made_by))  # tuples read back as lists
    if record.exists():
        try:
            stored = json.loads(record.read_text())
        except ValueError:
            raise AdaptationError(f"{record}: not JSON; delete {folder} to adapt again") from None
        if stored != current:
            raise AdaptationError(
                f"{folder} holds another run's adaptations ("
                f"{differences(stored, current, MADE_BY)}); delete it or choose another --out"
            )
        return
    saved = [p for p in folder.glob("*.safetensors") if not p.name.startswith(".")]
    if saved:  # written before the folder recorded its run
        raise AdaptationError(
            f"{folder}: {len(saved)} saved adaptations and no {MADE_BY} saying which run made "
            "them; delete the folder to adapt again"
        )
    text = json.dumps(current, indent=1, sort_keys=True) + "\n"
    write_atomically(record, lambda temporary: Path(temporary).write_text(text))


#: The one metadata entry of an adaptation file (JSON): safetensors writes several entries
#: in an order that changes from process to process, and the file's hash is recorded.
ADAPTATION_METADATA = "cortexmt.adaptation"


def write_adaptation(
    path: Path, state: dict[str, np.ndarray], seconds: float, seeds: list[int], method: str
) -> Path:
    """The adaptation file, byte for byte the same for the same arrays and record."""
    from safetensors.numpy import save_file

    described = {"seconds": f"{seconds:.2f}", "demo_seeds": seeds, "method": method}
    metadata = {ADAPTATION_METADATA: json.dumps(described, sort_keys=True)}
    arrays = {k: np.ascontiguousarray(v) for k, v in state.items()}
    return write_atomically(path, lambda tmp: save_file(arrays, tmp, metadata))


def _adaptation_metadata(path: Path) -> dict[str, Any]:
    """What the file records (files written before :data:`ADAPTATION_METADATA` had three
    entries of text)."""
    from safetensors import safe_open

    with safe_open(str(path), "np") as handle:
        metadata = handle.metadata() or {}
    if ADAPTATION_METADATA in metadata:
        return json.loads(metadata[ADAPTATION_METADATA])
    return {
        "seconds": metadata["seconds"],
        "demo_seeds": [int(s) for s in metadata["demo_seeds"].split(",")],
        "method": metadata.get("method"),
    }


def record(path: Path, state: dict[str, np.ndarray]) -> dict[str, Any]:
    metadata = _adaptation_metadata(path)
    entry: dict[str, Any] = {
        "seconds": float(metadata["seconds"]),
        "demo_seeds": [int(s) for s in metadata["demo_seeds"]],
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
    }
    if sum(v.size for v in state.values()) <= INLINE_LIMIT:
        entry["state"] = {
            k: np.asarray(v, dtype=np.float64).ravel().tolist() for k, v in state.items()
        }
    return entry


#: The adaptation file each live agent holds, by task: a task's is applied once per agent.
_APPLIED: weakref.WeakKeyDictionary[Agent, dict[str, str]] = weakref.WeakKeyDictionary()


def apply(agent: Agent, task: str, path: str | None) -> None:
    """Gives the agent the saved adaptation of ``task`` (if any) unless it holds it already."""
    if path is None:
        return
    applied = _APPLIED.setdefault(agent, {})
    if applied.get(task) == path:
        return
    from safetensors.numpy import load_file

    agent.set_adaptation(TaskInfo.of(task), load_file(path))
    applied[task] = path
