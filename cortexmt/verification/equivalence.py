"""Is a replay on another machine the recorded run again? A two one-sided test (TOST) of the
Tasks-avg difference, and a per-task check for a task that moved on its own.

On another CPU (or torch build) a closed-loop episode does not replay bit for bit: the float
kernels round differently and the episode carries that to another return, sometimes another
score. The replayed scores are then another draw of the same episodes, paired seed by seed with
the recorded ones. Absence of a significant difference proves nothing (3 noisy episodes per
task pass any forgery), so the claim is tested the other way round: a replay passes when it
*shows* the Tasks avg (mean over tasks of each task's mean) to lie within ``±margin`` of the
recorded one, at 95 %: both one-sided tests reject (equivalently, the 90 % interval of the
difference lies inside the margin). :data:`MARGIN` and :data:`EPISODES_PER_TASK` come from the
committed runs (``benchmarks/verify_margin.py``, ``leaderboard/verification/README.md``).

A shift of one task moves the Tasks avg by 1/12 of it, which no margin on the average sees, so
each task's paired mean difference is also tested against 0 (Holm over tasks at
:data:`TASK_ALPHA`): a task whose scores all moved the same way fails however small the
others' noise. A shift buried in a task's own noise passes that check, and says so.

Import-light: numpy and scipy only (no torch, no simulators).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

#: The equivalence margin on the Tasks avg, in score points (0-100).
MARGIN = 6.0
#: Episodes per task a verification replays at least (whole recorded batches).
EPISODES_PER_TASK = 20
#: Each one-sided test's level: the TOST's 95 %.
ALPHA = 0.05
#: The per-task check's family-wise level (Holm over the file's tasks).
TASK_ALPHA = 0.01


@dataclass(frozen=True)
class Equivalence:
    """The TOST of replayed - recorded Tasks avg, and the per-task check."""

    #: Replayed - recorded: mean over tasks of each task's mean paired difference.
    difference: float
    #: Its paired standard error (``None``: a task's single episode differs, no error known).
    error: float | None
    #: Welch-Satterthwaite degrees of freedom of ``error`` (``None`` where it is 0 or unknown).
    dof: float | None
    margin: float
    #: The larger of the two one-sided p-values (the TOST's p-value).
    p_value: float
    #: The (1 - 2 * ALPHA) interval of ``difference``: inside ``±margin`` iff the TOST passes.
    low: float
    high: float
    #: Tasks whose paired mean difference is not 0 beyond chance: task -> its difference.
    shifted_tasks: dict[str, float]

    @property
    def equivalent(self) -> bool:
        return self.p_value < ALPHA

    @property
    def passed(self) -> bool:
        return self.equivalent and not self.shifted_tasks


def equivalence(
    differences: Mapping[str, Sequence[float]],
    margin: float = MARGIN,
    alpha: float = ALPHA,
    task_alpha: float = TASK_ALPHA,
) -> Equivalence:
    """The TOST at ``alpha`` that the Tasks-avg difference lies within ``±margin``, from each
    task's paired differences (replayed - recorded score, one per replayed seed), and the
    per-task check at ``task_alpha``."""
    if margin <= 0:
        raise ValueError(f"the margin must be > 0 points, got {margin}")
    arrays = {task: np.asarray(d, dtype=float) for task, d in differences.items()}
    if not arrays or any(len(a) == 0 for a in arrays.values()):
        raise ValueError("every task needs at least one paired difference")
    difference = float(np.mean([a.mean() for a in arrays.values()]))
    error, dof = paired_error(arrays)
    shifted = shifted_tasks(arrays, task_alpha)
    if error is None:
        return Equivalence(difference, None, None, margin, 1.0, -math.inf, math.inf, shifted)
    if error == 0.0:  # every difference the same: the difference is known exactly
        p_value = 0.0 if abs(difference) < margin else 1.0
        return Equivalence(difference, 0.0, None, margin, p_value, difference, difference, shifted)
    from scipy import stats

    t = stats.t(dof)
    p_value = float(max(t.sf((difference + margin) / error), t.sf((margin - difference) / error)))
    half = float(t.ppf(1 - alpha)) * error
    return Equivalence(
        difference, error, dof, margin, p_value, difference - half, difference + half, shifted
    )


def paired_error(arrays: Mapping[str, np.ndarray]) -> tuple[float | None, float | None]:
    """The standard error of the mean over tasks of each task's mean difference (episodes
    independent: ``sqrt(sum(s_t^2 / n_t)) / T``, as :func:`cortexmt.metrics.mean_and_standard_
    error`) and its Welch-Satterthwaite degrees of freedom. A task of one episode adds nothing
    when its difference is 0 and makes the error unknown (``None``) otherwise."""
    shares = []
    for a in arrays.values():
        if len(a) < 2:
            if a[0] != 0:
                return None, None
            continue
        shares.append((a.var(ddof=1) / len(a), len(a) - 1))
    variance = sum(share for share, _ in shares)
    if variance == 0:
        return 0.0, None
    dof = variance**2 / sum(share**2 / n for share, n in shares if share > 0)
    return math.sqrt(variance) / len(arrays), dof


def shifted_tasks(arrays: Mapping[str, np.ndarray], alpha: float = TASK_ALPHA) -> dict[str, float]:
    """Tasks whose mean paired difference is not 0, by a paired t-test per task with Holm's
    correction over the tasks at family-wise level ``alpha``. A task whose differences are all
    one non-zero value is shifted (p = 0); a task of one episode is not tested."""
    from scipy import stats

    p_values = {}
    for task, a in arrays.items():
        if len(a) < 2:
            continue
        mean, sd = float(a.mean()), float(a.std(ddof=1))
        if sd == 0:
            p_values[task] = 0.0 if mean != 0 else 1.0
        else:
            p_values[task] = float(2 * stats.t(len(a) - 1).sf(abs(mean) / (sd / math.sqrt(len(a)))))
    shifted = {}
    for rank, (task, p) in enumerate(sorted(p_values.items(), key=lambda item: item[1])):
        if p >= alpha / (len(p_values) - rank):
            break  # Holm: stop at the first that does not reject
        shifted[task] = float(arrays[task].mean())
    return shifted
