"""Episode scores (0-100) and the paper's aggregates, computed in one place.

The harness scores episodes with :func:`episode_score`; the leaderboard validator
recomputes every aggregate with :func:`aggregates` from the per-episode scores. The
leaderboard's statistics beyond mean and standard error (interquartile mean,
stratified-bootstrap intervals, performance profiles) are rliable's, called here; rliable
is imported only when they are asked for.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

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


def possible_scores(metric: Metric, episode: Mapping) -> tuple[float, ...]:
    """The scores ``metric`` can give an episode whose record (a results file's or the
    journal's) holds its return and success flags. The last-step and return metrics read
    only what the record keeps, so they score it as a one-step episode; the Adroit metric
    counts successful steps, of which the record keeps only whether there was any."""
    if metric.kind == "success_steps":
        return (0.0, 100.0) if episode["success_any"] else (0.0,)
    return (episode_score(metric, [episode["return"]], [episode["success_last"]]),)


def task_groups() -> dict[str, list[str]]:
    """The tasks each task-averaged aggregate averages: every known benchmark, "tasks_avg"
    (the 12 known tasks) and "few_shot_mean" (the 15 unseen ones)."""
    groups = {b: [s.name for s in CATALOGUE.select(b, "known")] for b in BENCHMARKS}
    groups["tasks_avg"] = [s.name for s in CATALOGUE.select("known")]
    groups["few_shot_mean"] = [s.name for s in CATALOGUE.select("unknown")]
    return groups


#: The suffix of an aggregate over only some of its tasks: ``tasks_avg_subset`` is the mean
#: of the known tasks a run played when it did not play all 12.
SUBSET = "_subset"


def aggregates(task_means: Mapping[str, float]) -> dict[str, float]:
    """Per-benchmark means, "Benchmarks avg", "Tasks avg" and the few-shot mean.

    An aggregate whose tasks are all in ``task_means`` has its own key (``tasks_avg``, the
    paper's numbers, which the leaderboard ranks by). One of which only some were run is the
    mean over those, marked by its key, ``<key>_subset`` (``dmc_subset``,
    ``tasks_avg_subset``): a run on a few tasks gets its averages without passing for the
    protocol's. "Benchmarks avg" needs the three benchmarks whole.
    """
    result = {}
    for key, names in task_groups().items():
        ran = [n for n in names if n in task_means]
        if ran:
            result[key if len(ran) == len(names) else key + SUBSET] = _mean(
                task_means[n] for n in ran
            )
    if all(b in result for b in BENCHMARKS):
        result["benchmarks_avg"] = _mean(result[b] for b in BENCHMARKS)
    order = [*BENCHMARKS, "benchmarks_avg", "tasks_avg", "few_shot_mean"]  # as results files read
    keys = [key for name in order for key in (name, name + SUBSET)]
    return {key: result[key] for key in keys if key in result}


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


# --- rliable: interquartile mean, stratified-bootstrap intervals, performance profiles --

#: Bootstrap repetitions of the leaderboard's intervals: enough for stable 95 % bounds at
#: one decimal, few enough that ``cortexmt-leaderboard render`` stays quick.
BOOTSTRAP_REPS = 2000
#: Every bootstrap starts from this seed, so a rendered leaderboard is reproducible.
BOOTSTRAP_SEED = 0
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Interval:
    """A point estimate with the bounds of its confidence interval."""

    point: float
    low: float
    high: float


def score_matrix(scores: Mapping[str, Sequence[float]]) -> np.ndarray:
    """The episodes x tasks matrix rliable takes: column ``t`` holds task ``t``'s episode
    scores, in the order of ``scores``; every task needs the same number of episodes."""
    if not scores:
        raise ValueError("no tasks to average")
    counts = {len(v) for v in scores.values()}
    if len(counts) != 1 or 0 in counts:
        raise ValueError(f"every task needs the same number (>= 1) of episodes, got {counts}")
    return np.column_stack([np.asarray(v, dtype=float) for v in scores.values()])


@contextmanager
def _seeded(seed: int):
    """rliable's ``StratifiedBootstrap`` draws its resamples from NumPy's global generator
    (it ignores ``random_state``): seed that one, and give it back as it was."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def interval_estimates(
    scores: Mapping[str, Sequence[float]],
    reps: int = BOOTSTRAP_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> dict[str, Interval]:
    """The mean over tasks and the interquartile mean (IQM, rliable's ``aggregate_iqm``:
    the mean of the middle 50 % of all episode scores) with their stratified-bootstrap 95 %
    intervals over tasks and episodes (``rliable.library.get_interval_estimates`` with
    ``task_bootstrap``: each resample draws tasks, then episodes within each task). Both
    come from the same resamples; the same scores and seed give the same bounds."""
    from rliable import library, metrics

    matrix = score_matrix(scores)

    def aggregate(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])

    with _seeded(seed):
        points, intervals = library.get_interval_estimates(
            {"run": matrix},
            aggregate,
            task_bootstrap=True,
            reps=reps,
            confidence_interval_size=CONFIDENCE,
        )
    point, (low, high) = points["run"], intervals["run"]
    return {
        key: Interval(float(point[i]), float(low[i]), float(high[i]))
        for i, key in enumerate(("mean", "iqm"))
    }


#: The thresholds of a performance profile: scores are 0-100, every 2 points.
PROFILE_TAUS = np.linspace(0.0, 100.0, 51)


def performance_profiles(
    matrices: Mapping[str, np.ndarray],
    taus: np.ndarray = PROFILE_TAUS,
    reps: int = BOOTSTRAP_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Score distributions (the fraction of episode scores above each ``tau``, over all
    tasks) of episodes x tasks matrices, with their stratified-bootstrap 95 % bands, by
    ``rliable.library.create_performance_profile``; each run is bootstrapped from ``seed``,
    so adding a run leaves the others' bands as they were."""
    from rliable import library

    profiles, bands = {}, {}
    for key, matrix in matrices.items():
        with _seeded(seed):
            profile, band = library.create_performance_profile(
                {key: matrix}, taus, reps=reps, confidence_interval_size=CONFIDENCE
            )
        profiles[key], bands[key] = profile[key], band[key]
    return profiles, bands
