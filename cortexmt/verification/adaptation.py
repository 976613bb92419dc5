"""A few-shot run's adaptations, made again as the run played them.

A results file records each adapted task's adaptation file by its SHA-256 and, where it is
small enough, the state itself. The replay rebuilds the file from that state when that gives
the recorded hash, else adapts again from the same demonstrations: bit for bit, that must give
the recorded file; on another CPU the adaptation rounds differently too, so its episodes are
played with this machine's arrays and compared as the rest are (paired, not bit for bit).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt.agents import Agent, TaskInfo
from cortexmt.evaluation import EvalConfig, torch_threads
from cortexmt.verification.inputs import NotVerifiable


@dataclass
class Adaptations:
    """The adaptation file of each task to play, and what became of the others."""

    files: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: Tasks whose adaptation, made again, did not give the recorded file (bit for bit only).
    mismatches: dict[str, str] = field(default_factory=dict)


def adaptation_files(
    data: dict[str, Any],
    agent: Agent,
    config: EvalConfig,
    folder: Path,
    bit_for_bit: bool,
    say: Callable[[str], None],
) -> Adaptations:
    """Each adapted task's adaptation file in ``folder``, as the run played it (see the
    module's docstring); ``bit_for_bit``: an adaptation made again must give the recorded
    hash, or its task is a mismatch and not played."""
    found = Adaptations()
    adaptation = data.get("adaptation")
    if adaptation is None:
        return found
    for task, record in adaptation["tasks"].items():
        path = folder / f"{task}.safetensors"  # task names are catalogue names (inputs.py)
        writers = _writers(record, adaptation["method"])
        if _rebuilt_from_record(record, writers, path):
            found.notes.append(f"{task}: adaptation from the results file's state")
        else:
            say(f"verify: adapting to {task} again from its {adaptation['demos']} demos")
            if _adapt_again(agent, task, adaptation, writers, config, path):
                found.notes.append(f"{task}: adapted again, the recorded file's hash")
            elif not bit_for_bit:  # another CPU's adaptation: part of what is compared
                found.notes.append(
                    f"{task}: adapted again, other arrays than the recorded file; its "
                    "episodes are played with them"
                )
            else:
                found.mismatches[task] = (
                    f"adapted again from demos {record['demo_seeds']}, it gives other arrays "
                    f"than the recorded file {record['sha256']}"
                )
                continue
        found.files[task] = str(path)
    return found


def _writers(record: dict[str, Any], method: str) -> list:
    """Ways :func:`cortexmt.fewshot.prepare` has written an adaptation file from its arrays
    (today's one metadata entry, and the three entries of text of files written before it):
    each ``write(arrays, path)``; the recorded hash says which one a run used."""
    from safetensors.numpy import save_file

    from cortexmt import fewshot

    older = {
        "seconds": f"{record['seconds']:.2f}",
        "demo_seeds": ",".join(map(str, record["demo_seeds"])),
        "method": method,
    }
    return [
        lambda arrays, path: fewshot.write_adaptation(
            path, arrays, record["seconds"], record["demo_seeds"], method
        ),
        lambda arrays, path: save_file(arrays, str(path), older),
    ]


def _written_as_recorded(arrays: dict, writers: list, record: dict, path: Path) -> bool:
    """Writes ``arrays`` each way in turn until the file is the recorded one."""
    for write in writers:
        write(arrays, path)
        if record["sha256"] in file_hashes(path):
            return True
    return False


def _rebuilt_from_record(record: dict[str, Any], writers: list, path: Path) -> bool:
    """Writes the recorded state as the adaptation file; ``True`` if it is the recorded file.
    The state is kept flattened and as float64: it is tried as flat float32 arrays (what
    agents return), then float64, and the recorded hash decides."""
    if "state" not in record:
        return False
    return any(
        _written_as_recorded(
            {k: np.asarray(v, dtype) for k, v in record["state"].items()}, writers, record, path
        )
        for dtype in (np.float32, np.float64)
    )


def _adapt_again(
    agent: Agent, task: str, adaptation: dict, writers: list, config: EvalConfig, path: Path
) -> bool:
    """Adapts to ``task`` again from the run's demos; ``True`` if that gives its file."""
    from cortexmt import fewshot
    from cortexmt.datasets import DatasetError

    try:
        demos, seeds = fewshot.demonstrations(task, adaptation["demos"], config.observation)
    except DatasetError as error:
        raise NotVerifiable(
            f"{task}: its adaptation is not in the results file (only its hash), and adapting "
            f"again needs its demonstrations under $CORTEXMT_HOME: {error}"
        ) from None
    record = adaptation["tasks"][task]
    if seeds != record["demo_seeds"]:
        raise NotVerifiable(
            f"{task}: the run adapted from demo seeds {record['demo_seeds']}, found {seeds}"
        )
    with torch_threads(config.threads):
        state = agent.adapt(TaskInfo.of(task), demos, adaptation["method"])
    arrays = {k: np.ascontiguousarray(v) for k, v in state.items()}
    return _written_as_recorded(arrays, writers, record, path)


def file_hashes(path: Path) -> set[str]:
    """The SHA-256 a safetensors file has under every order of its metadata keys.
    safetensors writes the metadata from a hash map, in an order that changes from one
    process to the next, so the same arrays and metadata make files of several hashes (of
    the 15 adaptations of one committed run, 5 come out in the order written today)."""
    raw = path.read_bytes()
    size = int.from_bytes(raw[:8], "little")
    header, body = json.loads(raw[8 : 8 + size]), raw[8 + size :]
    metadata = header.pop("__metadata__", None)
    orders = itertools.permutations(metadata) if metadata else [()]
    hashes = {hashlib.sha256(raw).hexdigest()}
    for order in orders:
        front = {"__metadata__": {k: metadata[k] for k in order}} if metadata else {}
        text = json.dumps({**front, **header}, separators=(",", ":")).encode()
        text += b" " * (-len(text) % 8)
        hashes.add(hashlib.sha256(len(text).to_bytes(8, "little") + text + body).hexdigest())
    return hashes
