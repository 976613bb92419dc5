"""Episode scores (0-100) and the paper's aggregates, computed in one place.

The harness scores episodes with :func:`episode_score`; the leaderboard validator
recomputes every aggregate with :func:`aggregates` from the per-episode scores.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from cortexmt.catalogue import BENCHMARKS, CATALOGUE, Metric


def episode_score(metric: Metric, rewards: Sequence[float], successes: Sequence[bool]) -> float:
    """Scores one episode from its per-step rewards and ``success`` flags."""
    if len(rewards) != len(successes) or len(rewards) == 0:
        raise ValueError("an episode needs as many rewards as success flags, at least one")
    if metric.kind == "last_step_success":
        return 100.0 * bool(successes[-1])
    if metric.kind == "success_steps":
        return 100.0 * (int(np.sum(successes)) > metric.min_success_steps)
    return float(np.sum(rewards)) / metric.return_divisor


def task_groups() -> dict[str, list[str]]:
    """The tasks each task-averaged aggregate averages: every known benchmark, "tasks_avg"
    (the 12 known tasks) and "few_shot_mean" (the 15 unseen ones)."""
    groups = {b: [s.name for s in CATALOGUE.select(b, "known")] for b in BENCHMARKS}
    groups["tasks_avg"] = [s.name for s in CATALOGUE.select("known")]
    groups["few_shot_mean"] = [s.name for s in CATALOGUE.select("unknown")]
    return groups


def aggregates(task_means: Mapping[str, float]) -> dict[str, float]:
    """Per-benchmark means, "Benchmarks avg", "Tasks avg" and the few-shot mean.

    Each aggregate is present only when every task it averages is in ``task_means``.
    """
    result = {
        key: _mean(task_means[n] for n in names)
        for key, names in task_groups().items()
        if all(n in task_means for n in names)
    }
    if all(b in result for b in BENCHMARKS):
        result["benchmarks_avg"] = _mean(result[b] for b in BENCHMARKS)
    order = [*BENCHMARKS, "benchmarks_avg", "tasks_avg", "few_shot_mean"]  # as results files read
    return {key: result[key] for key in order if key in result}


def _mean(values) -> float:
    return float(np.mean(list(values)))


def mean_and_standard_error(scores: Mapping[str, Sequence[float]]) -> tuple[float, float | None]:
    """Mean over tasks of each task's episode mean, and its standard error.

    Episodes are taken as independent draws, so the error is ``sqrt(sum(s_t^2 / n_t)) / T``
    with ``s_t`` the sample standard deviation of task ``t``'s ``n_t`` episodes; ``None``
    where a task has fewer than two episodes. Passed per-seed differences of two runs on the
    same seeds, this is the paired error of their difference, which is what a comparison
    of two agents needs (the seeds' shared difficulty cancels).
    """
    if not scores:
        raise ValueError("no tasks to average")
    arrays = [np.asarray(v, dtype=float) for v in scores.values()]
    if any(len(a) == 0 for a in arrays):
        raise ValueError("every task needs at least one episode")
    mean = _mean(a.mean() for a in arrays)
    if any(len(a) < 2 for a in arrays):
        return mean, None
    variance = sum(a.var(ddof=1) / len(a) for a in arrays)
    return mean, float(np.sqrt(variance)) / len(arrays)
