"""``cortexmt-leaderboard verify``: play some of a results file's episodes again and say
whether they confirm it, in one of five verdicts.

A results file records what reproduces each episode (:mod:`cortexmt.verification.recorded`:
agent, options, weights by SHA-256, commit, split, observation scale, lockstep batch size,
threads, a few-shot run's adaptation). Verify replays whole recorded batches, at least K
episodes per task of every task, chosen at random from a printed seed, with the weights found
by hash (:mod:`cortexmt.verification.weights`), after checking every recorded value that
reaches git, a path or an import (:mod:`cortexmt.verification.inputs`). Then:

* **exact**: the file records this machine's CPU (vendor, model, torch's instruction set) and
  torch build, and every replayed episode's score and return are the recorded bits;
  **mismatch** if one is not.
* **reproduced**: played elsewhere (or where the file does not record its CPU). Another CPU's
  float kernels round differently and a closed-loop episode carries that to another return,
  so the replayed scores are another draw of the same episodes, paired seed by seed with the
  recorded ones: the replay passes when a two one-sided test shows the Tasks-avg difference
  within ``±margin`` and no task moved beyond chance (:mod:`cortexmt.verification.
  equivalence`, whose margin and K come from the committed runs); **not reproduced** if not.
* **not verifiable**: what the replay needs is not here (weights of that hash, the agent's
  code, the pinned simulators, a few-shot run's demonstrations, a harness command's batch
  size), so the claim is neither confirmed nor refuted.

What verify cannot hold fixed is said in its report: the code (this checkout against the
recorded commit). ``--record`` keeps the verdict (:mod:`cortexmt.verification.records`).
"""

from __future__ import annotations

import dataclasses
import random
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from cortexmt.agents import Agent, AgentError, load_agent
from cortexmt.evaluation import EvalConfig, EvaluationError, checkpoint_path, replay_batches
from cortexmt.provenance import cpu, git_commit
from cortexmt.verification.adaptation import adaptation_files, file_hashes
from cortexmt.verification.equivalence import (
    ALPHA,
    EPISODES_PER_TASK,
    MARGIN,
    TASK_ALPHA,
    Equivalence,
    equivalence,
)
from cortexmt.verification.inputs import NotVerifiable, VerifyError, check_recorded
from cortexmt.verification.machine import check_simulators, provenance_note, replay_mode
from cortexmt.verification.recorded import load_results, recorded_config
from cortexmt.verification.records import SCHEMA, timestamp
from cortexmt.verification.weights import weight_folders, weights_to_play

__all__ = ["NotVerifiable", "Verification", "VerifyError", "file_hashes", "verify"]

#: The exit code of each verdict: 0 confirmed, 1 refuted, 3 not verifiable here.
EXIT_CODES = {"exact": 0, "reproduced": 0, "not-reproduced": 1, "mismatch": 1, "not-verifiable": 3}


@dataclass(frozen=True)
class Replayed:
    """One episode as the file records it and as it played again."""

    task: str
    seed: int
    recorded: dict[str, Any]
    replayed: dict[str, Any] | None  # None: its task's adaptation differed, not replayed

    @property
    def equal(self) -> bool:
        return self.replayed is not None and all(
            self.recorded[key] == self.replayed[key] for key in ("score", "return")
        )


@dataclass
class Verification:
    path: Path
    seed: int
    per_task: int
    margin: float = MARGIN
    batch_size: int = 0
    #: ``exact`` (bit for bit: the run's CPU and torch build) or ``reproduced`` (paired);
    #: ``None`` until the agent is loaded (and for a file not verifiable here).
    mode: str | None = None
    episodes: list[Replayed] = field(default_factory=list)
    #: Tasks whose adaptation, made again, did not give the recorded file (bit for bit only).
    adaptation_mismatches: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: Why the claim cannot be checked here, when it cannot.
    unverifiable: str | None = None
    #: This checkout's commit when the replay started (the code that replays).
    commit: str = field(default_factory=git_commit)

    @property
    def verdict(self) -> str:
        if self.unverifiable is not None:
            return "not-verifiable"
        if self.mode == "exact":
            equal = not self.adaptation_mismatches and all(e.equal for e in self.episodes)
            return "exact" if equal else "mismatch"
        return "reproduced" if self.test.passed else "not-reproduced"

    @property
    def ok(self) -> bool:
        return self.verdict in ("exact", "reproduced")

    @property
    def bit_equal(self) -> int:
        return sum(e.equal for e in self.episodes)

    @cached_property
    def test(self) -> Equivalence:
        """The equivalence test of the replayed scores against the recorded ones."""
        return equivalence(self._score_differences(), self.margin)

    def _score_differences(self) -> dict[str, list[float]]:
        """Replayed - recorded score of each replayed episode, by task."""
        by_task: dict[str, list[float]] = {}
        for e in self.episodes:
            if e.replayed is not None:
                by_task.setdefault(e.task, []).append(e.replayed["score"] - e.recorded["score"])
        return by_task

    @property
    def reason(self) -> str:
        """The verdict in one line."""
        if self.unverifiable is not None:
            return self.unverifiable
        count = (
            f"{self.bit_equal} of {len(self.episodes)} replayed episodes bit-equal "
            f"(batches of {self.batch_size})"
        )
        if self.mode == "exact":
            differs = "; ".join(f"{t}: adaptation differs" for t in self.adaptation_mismatches)
            where = "on the run's CPU and torch build"
            return f"{count} {where}" + (f"; {differs}" if differs else "")
        return f"{self._test_summary()}; {count}"

    def _test_summary(self) -> str:
        test = self.test
        if test.error is None:
            return (
                f"replayed - recorded Tasks avg {test.difference:+.2f}, no paired error (a task "
                "of one replayed episode differs): equivalence not shown"
            )
        interval = f"[{test.low:+.2f}, {test.high:+.2f}]"
        inside = "within" if test.equivalent else "NOT within"
        text = (
            f"replayed - recorded Tasks avg {test.difference:+.2f} ± {test.error:.2f} (paired "
            f"standard error), {_percent(1 - 2 * ALPHA)} interval {interval} {inside} "
            f"±{test.margin:g} "
            f"(TOST p = {test.p_value:.2g})"
        )
        if test.shifted_tasks:
            moved = ", ".join(f"{t} {d:+.2f}" for t, d in test.shifted_tasks.items())
            text += f"; moved beyond chance (Holm, {_percent(TASK_ALPHA)}): {moved}"
        return text

    def report(self) -> str:
        compared = {
            "exact": "compared bit for bit",
            "reproduced": f"compared as paired samples, margin ±{self.margin:g}",
        }.get(self.mode, "not replayed")
        lines = [
            f"verify {self.path}: at least {self.per_task} episodes per task in whole batches "
            f"chosen by --seed {self.seed}; {compared}"
        ]
        lines += [f"  {note}" for note in self.notes]
        for task in dict.fromkeys(e.task for e in self.episodes):
            lines += ["", *_task_table(task, [e for e in self.episodes if e.task == task])]
        lines += ["", *self._explanation(), f"{self.verdict}: {self.reason}"]
        return "\n".join(lines)

    def _explanation(self) -> list[str]:
        if self.ok or self.unverifiable is not None:
            return []
        lines = [
            f"adaptation of {task} differs: {why} (its episodes were not replayed)"
            for task, why in self.adaptation_mismatches.items()
        ]
        if self.mode == "reproduced":
            return [
                *lines,
                "Replayed with the recorded configuration on the pinned simulators: the recorded "
                "scores are further from these than another CPU's rounding explains, so they "
                "were not produced by this configuration (or by other code; see the notes above).",
            ]
        for e in self.episodes:
            if e.replayed is not None and not e.equal:
                lines.append(
                    f"{e.task} seed {e.seed}: recorded score {e.recorded['score']!r} return "
                    f"{e.recorded['return']!r}, replayed score {e.replayed['score']!r} return "
                    f"{e.replayed['return']!r}"
                )
        lines.append(
            "Replayed with the recorded agent, options, weights, split, observation scale, "
            "batches and threads, on the pinned simulators and the run's CPU: the recorded "
            "numbers were not produced by this configuration, or by other code (see the notes)."
        )
        return lines

    def record(self, results_file: str, results_sha256: str, command: str, wall: float) -> dict:
        """The verdict record (:mod:`cortexmt.verification.records`) of this verification."""
        replayed = self.unverifiable is None and self.mode == "reproduced"
        test = self.test if replayed else None
        torch = sys.modules.get("torch")
        return {
            "schema": SCHEMA,
            "results_file": results_file,
            "results_sha256": results_sha256,
            "verdict": self.verdict,
            "reason": self.reason,
            "mode": self.mode,
            "seed": self.seed,
            "episodes_per_task": self.per_task,
            "episodes_replayed": sum(e.replayed is not None for e in self.episodes),
            "bit_equal": self.bit_equal,
            "difference": test.difference if test else None,
            "paired_error": test.error if test else None,
            "margin": self.margin if test else None,
            "p_value": test.p_value if test else None,
            "interval": [test.low, test.high] if test and test.error is not None else None,
            "shifted_tasks": test.shifted_tasks if test else None,
            "notes": self.notes,
            "cpu": cpu(),
            "torch": torch.__version__ if torch is not None else None,
            "commit": self.commit,
            "command": command,
            "wall_time_s": round(wall, 1),
            "created": timestamp(),
        }


def _percent(share: float) -> str:
    return f"{100 * share:g} %"


def _task_table(task: str, episodes: list[Replayed]) -> list[str]:
    lines = [
        task,
        "| seed | recorded score | recorded return | replayed score | replayed return | equal |",
        "|---|---|---|---|---|---|",
    ]
    for e in episodes:
        replayed = [repr(e.replayed[k]) for k in ("score", "return")] if e.replayed else ["-"] * 2
        lines.append(
            f"| {e.seed} | {e.recorded['score']!r} | {e.recorded['return']!r} | "
            f"{' | '.join(replayed)} | {'yes' if e.equal else 'NO'} |"
        )
    return lines


# --- the replay ------------------------------------------------------------------------------


def choose_batches(
    config: EvalConfig, data: dict[str, Any], per_task: int, seed: int
) -> list[tuple[str, tuple[int, ...]]]:
    """Whole recorded batches of each task, drawn at random from ``seed`` until they hold at
    least ``per_task`` episodes (every batch of a task with fewer). Whole batches cost no
    more than the first K seeds, and a submitter cannot know which will be replayed."""
    generator = random.Random(seed)
    harness = config.batches()
    chosen = []
    for task, entry in data["tasks"].items():
        own = [batch for t, batch in harness if t == task]
        recorded = sorted(e["seed"] for e in entry["episodes"])
        if recorded != sorted(s for batch in own for s in batch):
            raise VerifyError(
                f"{task}: the file's seeds are not the {config.episodes} the harness plays per "
                f"task for split {config.split!r}"
            )
        order, count = generator.sample(own, len(own)), 0
        for batch in order:
            if count >= per_task:
                break
            chosen.append((task, batch))
            count += len(batch)
    return sorted(chosen, key=lambda item: (list(data["tasks"]).index(item[0]), item[1]))


def load_checked_agent(
    config: EvalConfig, data: dict[str, Any], agent_path: Sequence[Path] = ()
) -> Agent:
    """The recorded agent on the recorded weights (found by hash before), imported from
    ``agent_path`` first (an agent given by import path; the worker processes of the replay
    inherit that search path); not verifiable where it cannot be loaded here, or where it
    plays default weights the run did not record."""
    options = dict(config.agent_options)
    try:
        agent = load_agent(
            config.agent, config.checkpoint, search_path=tuple(agent_path), **options
        )
    except (AgentError, KeyError, ValueError, ImportError) as error:
        why = error.args[0] if isinstance(error, KeyError) and error.args else error
        raise NotVerifiable(f"agent {config.agent!r} cannot be loaded here: {why}") from None
    if data["checkpoint"] is None:
        played = checkpoint_path(None, agent)
        if played is not None:
            raise NotVerifiable(
                f"the results record no checkpoint, but the agent plays {played}: the weights "
                "the run played are unknown"
            )
    return agent


def _with_weights(
    config: EvalConfig, data: dict[str, Any], checkpoint: Path | None, folders: Sequence[Path]
) -> tuple[EvalConfig, str]:
    recorded = data["checkpoint"]
    if recorded is None:
        if checkpoint is not None:
            raise VerifyError(
                f"--checkpoint {checkpoint}: the results record no weights to replace"
            )
        return config, "weights: none recorded (the agent's own, checked once it is loaded)"
    path, note = weights_to_play(recorded, checkpoint, folders)
    return dataclasses.replace(config, checkpoint=str(path)), note


def verify(
    path: Path,
    schema: dict[str, Any],
    per_task: int = EPISODES_PER_TASK,
    seed: int | None = None,
    checkpoint: Path | None = None,
    say: Callable[[str], None] = lambda line: print(line, file=sys.stderr),
    workers: int = 1,
    margin: float = MARGIN,
    weights_dirs: Sequence[Path] = (),
    agent_path: Sequence[Path] = (),
) -> Verification:
    """Replays whole batches of the results file at ``path``, at least ``per_task`` episodes
    of each task chosen by ``seed`` (a random one when ``None``), and returns the
    verification (its ``verdict``); raises :class:`VerifyError` for a file that is no results
    file or records values it may not (refused, not verified). ``checkpoint``: the recorded
    weights at a given path (held to the hash); ``weights_dirs``: more folders to find them
    in by hash; ``agent_path``: folders an agent given by import path imports from;
    ``workers``: processes replaying batches at once, each at the run's threads; ``margin``:
    the equivalence margin of a replay on another CPU, in Tasks-avg points."""
    if per_task < 1:
        raise ValueError(f"episodes per task must be >= 1, got {per_task}")
    seed = random.SystemRandom().randrange(2**32) if seed is None else seed
    data = load_results(path, schema)
    check_recorded(path, data)
    result = Verification(path, seed, per_task, margin)
    try:
        _replay_into(
            result, data, checkpoint, weight_folders(weights_dirs), agent_path, say, workers
        )
    except NotVerifiable as why:
        result.unverifiable, result.mode, result.episodes = str(why), None, []
    return result


def _replay_into(
    result: Verification,
    data: dict[str, Any],
    checkpoint: Path | None,
    folders: Sequence[Path],
    agent_path: Sequence[Path],
    say: Callable[[str], None],
    workers: int,
) -> None:
    """Checks what a replay needs, replays the chosen batches and adds them to ``result``."""
    config, notes = recorded_config(result.path, data)
    result.batch_size = config.batch_size
    result.notes += [check_simulators(data["commit"]), *notes]
    config, weights_note = _with_weights(config, data, checkpoint, folders)
    result.notes += [weights_note, provenance_note(data)]
    batches = choose_batches(config, data, result.per_task, result.seed)
    fewer = [t for t, entry in data["tasks"].items() if len(entry["episodes"]) < result.per_task]
    if fewer:
        result.notes.append(
            f"{len(fewer)} of {len(data['tasks'])} tasks have fewer than {result.per_task} "
            "episodes in the file: all of theirs are replayed (on another CPU, the test has "
            "less power than designed)"
        )
    say(f"verify: --seed {result.seed}; {len(batches)} batches to replay")
    agent = load_checked_agent(config, data, agent_path)
    result.mode, cpu_note = replay_mode(data["hardware"])  # torch is loaded now, if used
    result.notes.append(cpu_note)
    with tempfile.TemporaryDirectory(prefix="cortexmt-verify-") as scratch:
        exact = result.mode == "exact"
        adapted = adaptation_files(data, agent, config, Path(scratch), exact, say)
        result.notes += adapted.notes
        result.adaptation_mismatches = adapted.mismatches
        playable = [b for b in batches if b[0] not in adapted.mismatches]
        replayed = _replay(config, playable, agent, adapted.files, say, workers)
    recorded = {t: {e["seed"]: e for e in entry["episodes"]} for t, entry in data["tasks"].items()}
    for task, batch in batches:
        for s in batch:
            result.episodes.append(Replayed(task, s, recorded[task][s], replayed.get((task, s))))


def _replay(config, batches, agent, adaptations, say, workers) -> dict[tuple[str, int], dict]:
    episodes = {}
    try:
        for task, seeds, played in replay_batches(config, batches, agent, adaptations, workers):
            say(f"verify: replayed {task} seeds {seeds[0]}..{seeds[-1]}")
            episodes.update({(task, e["seed"]): e for e in played})
    except EvaluationError as error:
        raise VerifyError(f"the replay stopped: {error}") from None
    return episodes
