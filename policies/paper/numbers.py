"""The paper's numbers CortexMT's rows are set beside, and which runs stand for which row.

Values are the paper's (CVPR 2024, *Task-conditioned adaptation of visual features in
multi-task policy learning*): Table 1 (test, Tasks avg over the 12 known tasks, mean of 3
training runs, 100 episodes per task), its appendix ablations and the few-shot results
from 5 demos on the 15 unseen tasks. Those marked ``approximate`` were read off the
authors' published chart. A run stands for a row by what it recorded (agent, training
preset, options, adaptation), whatever its scale: the ``-lastK`` presets (middle adapters
in the last K blocks, the cpu scale) stand for the same rows as the paper's all-block
presets.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class PaperRow:
    key: str
    title: str
    paper: float | None  # None: the paper prints no value for it
    approximate: bool = False


TABLE1 = (
    PaperRow("a", "single-task policies on CLS features", 46.3),
    PaperRow("b", "multi-task, no adapters", 42.5),
    PaperRow("c", "non-conditioned middle adapters", 44.2, approximate=True),
    PaperRow("d", "conditioned middle adapters", 48.8),
    PaperRow("e", "conditioned middle + non-conditioned top", 52.5, approximate=True),
    PaperRow("f", "conditioned middle + conditioned top (the method)", 54.8),
    PaperRow("g", "(f) played with a random task embedding", 3.8),
    PaperRow("h", "(f) played with another task's embedding", 4.6),
)
ROWS = {row.key: row for row in TABLE1}
#: The appendix ablations of the method (f), each a training preset of its own (its key),
#: set beside (f) at the same training seeds.
APPENDIX = (
    PaperRow("policy-without-e", "(f) with the policy blind to the task embedding", None),
    PaperRow("cls", "(f) on the CLS token instead of the aggregated tokens", None),
    PaperRow("c-top-only", "a conditioned top adapter alone, no middle adapters", None),
)

#: The adapters presets of rows (b)-(f) (``configuration_adapters.PRESETS``).
PRESET_ROWS = {
    "no-adapters": "b",
    "nc-middle": "c",
    "c-middle": "d",
    "c-middle-nc-top": "e",
    "c-middle-c-top": "f",
}
#: Rows (g) and (h): row (f)'s weights played with another embedding than the task's own.
EMBEDDING_ROWS = {"random": "g", "random-learned": "h"}
_LAST_K = re.compile(r"-last\d+$")

#: Few-shot means over the 15 unseen tasks by (method, demos): mean and std over the
#: paper's training runs (``None``: the paper gives no std).
FEW_SHOT = {
    ("te-search", 5): (33.0, 2.0),
    ("finetune", 5): (44.0, 3.0),
    ("te-search", 1): (23.8, None),
}
FEW_SHOT_METHODS = ("te-search", "finetune")
#: The demos count of the paper's few-shot table and of its claims.
FEW_SHOT_DEMOS = 5
#: te-search from 5 demos, by unseen task.
TE_SEARCH_PER_TASK = {
    "metaworld-button-press-wall": 2,
    "metaworld-button-press-topdown-wall": 1,
    "metaworld-faucet-open": 55,
    "metaworld-faucet-close": 41,
    "metaworld-door-open": 4,
    "metaworld-door-close": 34,
    "metaworld-drawer-close": 81,
    "metaworld-window-close": 72,
    "metaworld-peg-insert-side": 0,
    "metaworld-plate-slide": 11,
    "metaworld-plate-slide-back": 34,
    "metaworld-plate-slide-back-side": 48,
    "metaworld-handle-press": 47,
    "metaworld-handle-press-side": 53,
    "metaworld-push-back": 4,
}

#: The statistics the tables beside the paper ask of a run (test seeds): fewer episodes per
#: task leave a standard error larger than several of the paper's row-to-row gaps.
TABLE1_EPISODES = 30
FEW_SHOT_EPISODES = 20


def preset_of(data: dict[str, Any]) -> str | None:
    """The training preset a results file's weights were trained with, where recorded."""
    training = data.get("config", {}).get("training") or {}
    return training.get("train", {}).get("preset")


def _paper_preset(data: dict[str, Any]) -> str | None:
    """The paper's configuration an adapters run's preset trained, whatever its scale."""
    preset = preset_of(data) if data["agent"] == "adapters" else None
    return _LAST_K.sub("", preset) if preset else None


def table1_row(data: dict[str, Any]) -> str | None:
    """The Table 1 row a results file stands for, or ``None`` (another agent, an appendix
    ablation, other options, a few-shot run)."""
    if data.get("adaptation"):
        return None
    options = dict(data.get("agent_options") or {})
    if data["agent"] == "single-task-cls":
        return None if options else "a"
    row = PRESET_ROWS.get(_paper_preset(data) or "")
    embedding = options.pop("task_embedding", "learned")
    if options or row is None:
        return None
    if embedding == "learned":
        return row
    return EMBEDDING_ROWS.get(embedding) if row == "f" else None


def appendix_row(data: dict[str, Any]) -> str | None:
    """The appendix ablation a results file stands for (its own task's learned embedding,
    no other options, no adaptation), or ``None``."""
    options = dict(data.get("agent_options") or {})
    if data.get("adaptation") or options.pop("task_embedding", "learned") != "learned" or options:
        return None
    preset = _paper_preset(data)
    return preset if preset in {row.key for row in APPENDIX} else None


def few_shot_method(data: dict[str, Any]) -> str | None:
    """The paper's few-shot method a run of the method's weights used, or ``None``."""
    adaptation = data.get("adaptation")
    if not adaptation or data["agent"] != "adapters" or data.get("agent_options"):
        return None
    if PRESET_ROWS.get(_paper_preset(data) or "") != "f":
        return None
    return adaptation["method"] if adaptation["method"] in FEW_SHOT_METHODS else None
