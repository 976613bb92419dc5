"""One success and one failure per benchmark, as mp4s and a contact sheet (the paper's
Figure 5), for any registered agent.

Episodes are played by the harness's own :func:`cortexmt.lockstep.run_batch` (one seed a
batch, its video written), so what is shown is what ``cortexmt-eval`` scores. Candidates
go round the benchmark's tasks, seed after seed of the split, until a success and a
failure are both found or the benchmark's episode budget is spent; what was played and
found is recorded either way (today's agents score 0 on Adroit: no success there).
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt.catalogue import ObservationConfig, TaskSpec
from cortexmt.evaluation import FIRST_SEED
from cortexmt.lockstep import run_batch

#: The outcomes a rollout is looked for with.
OUTCOMES = ("success", "failure")


@dataclass
class Played:
    task: str
    seed: int
    score: float
    outcome: str


@dataclass
class BenchmarkRollouts:
    benchmark: str
    played: list[Played] = field(default_factory=list)
    #: outcome -> the episode shown and its mp4 (absent: none in the budget)
    found: dict[str, dict[str, Any]] = field(default_factory=dict)

    def summary(self) -> str:
        found = ", ".join(
            f"{o}: {self.found[o]['task']} seed {self.found[o]['seed']} "
            f"(score {self.found[o]['score']:.1f})"
            if o in self.found
            else f"no {o}"
            for o in OUTCOMES
        )
        return f"{self.benchmark}: {len(self.played)} episodes played; {found}"


def candidates(specs: Sequence[TaskSpec], split: str, budget: int) -> list[tuple[str, int]]:
    """``budget`` (task, seed) pairs going round ``specs``: the first seed of each task,
    then the second, ..."""
    first = FIRST_SEED[split]
    return [(specs[i % len(specs)].name, first + i // len(specs)) for i in range(budget)]


def sheet_steps(horizon: int, count: int) -> list[int]:
    """``count`` steps from the first frame to the last, evenly spaced."""
    return sorted({round(x) for x in np.linspace(0, horizon, count)})


def find_rollouts(
    agent: str,
    checkpoint: str | None,
    specs: Sequence[TaskSpec],
    split: str,
    budget: int,
    observation: ObservationConfig,
    out: Path,
    success_score: float,
    agent_options: tuple[tuple[str, str], ...] = (),
    play: Callable[..., list[dict[str, Any]]] = run_batch,
    progress: bool = True,
) -> BenchmarkRollouts:
    """Plays candidates of one benchmark's ``specs`` until a success (score at least
    ``success_score``) and a failure are found; their mp4s are written to
    ``out/<benchmark>-<outcome>.mp4``."""
    from tqdm import tqdm

    benchmark = specs[0].benchmark
    result = BenchmarkRollouts(benchmark)
    with tempfile.TemporaryDirectory(prefix="cortexmt-viz-") as scratch:
        bar = tqdm(
            candidates(specs, split, budget), desc=f"{benchmark} rollouts", disable=not progress
        )
        for task, seed in bar:
            video = Path(scratch) / f"{task}-{seed}.mp4"
            (record,) = play(
                agent, checkpoint, task, (seed,), observation, str(video), agent_options
            )
            outcome = OUTCOMES[0] if record["score"] >= success_score else OUTCOMES[1]
            result.played.append(Played(task, seed, float(record["score"]), outcome))
            if outcome not in result.found:
                target = out / f"{benchmark}-{outcome}.mp4"
                shutil.move(video, target)
                result.found[outcome] = {**asdict(result.played[-1]), "video": target.name}
            if len(result.found) == len(OUTCOMES):
                break
        bar.close()
    return result


def video_frames(path: Path, steps: Sequence[int]) -> list[np.ndarray]:
    """The frames of an episode's mp4 at ``steps`` (frame 0 is the reset frame)."""
    import imageio.v2 as imageio

    reader = imageio.get_reader(path, format="FFMPEG")
    try:
        return [np.asarray(reader.get_data(step)) for step in steps]
    finally:
        reader.close()


def count_frames(path: Path) -> int:
    import imageio.v2 as imageio

    reader = imageio.get_reader(path, format="FFMPEG")
    try:
        return reader.count_frames()
    finally:
        reader.close()


def write_rollouts(
    agent: str,
    checkpoint: str | None,
    specs: Sequence[TaskSpec],
    split: str,
    budget: int,
    observation: ObservationConfig,
    out: Path,
    success_score: float,
    agent_options: tuple[tuple[str, str], ...],
    sheet_frames: int,
    command: str,
) -> list[BenchmarkRollouts]:
    """Per benchmark of ``specs``, :func:`find_rollouts`; then ``contact-sheet.png`` (a row
    per episode found), ``rollouts.md`` and ``rollouts.json`` (every episode played)."""
    from cortexmt.viz import provenance, write_json, write_text
    from cortexmt.viz.figures import SheetRow, contact_sheet

    out.mkdir(parents=True, exist_ok=True)
    results, rows = [], []
    for benchmark in dict.fromkeys(s.benchmark for s in specs):
        group = [s for s in specs if s.benchmark == benchmark]
        found = find_rollouts(
            agent, checkpoint, group, split, budget, observation, out, success_score, agent_options
        )
        print(found.summary())
        results.append(found)
        for outcome, episode in found.found.items():
            horizon = next(s.horizon for s in group if s.name == episode["task"])
            steps = sheet_steps(horizon, sheet_frames)
            task = episode["task"].split("-", 1)[1]  # the benchmark is in the file name
            label = (
                f"{outcome}: {benchmark}\n{task}\nseed {episode['seed']}, {episode['score']:.0f}"
            )
            rows.append(SheetRow(label, video_frames(out / episode["video"], steps), steps))
    shown = agent + (f" ({Path(checkpoint).name})" if checkpoint else "")
    if rows:
        contact_sheet(rows, f"{shown}, {split} seeds", out / "contact-sheet.png")
    write_text(out / "rollouts.md", "".join(f"- {r.summary()}\n" for r in results))
    benchmarks = {
        r.benchmark: {"played": [asdict(p) for p in r.played], "found": r.found} for r in results
    }
    record = {
        **provenance(command),
        "agent": agent,
        "checkpoint": checkpoint,
        "agent_options": dict(agent_options),
        "split": split,
        "success_score": success_score,
        "benchmarks": benchmarks,
    }
    write_json(out / "rollouts.json", record)
    return results
