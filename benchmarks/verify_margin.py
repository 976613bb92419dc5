"""The design of ``cortexmt-leaderboard verify``'s equivalence test, from the committed runs.

On another CPU a replayed episode is another draw of the same closed-loop episode, paired with
the recorded one by its seed. What matters is the variance of that paired difference, per
task. Two sources, both committed:

* **Honest pairs**: the same agent, weights, options, split and scale played twice on other
  machines, CPUs or thread counts (``leaderboard/submissions``: a 10-episode run of the
  earlier machine and a 30-episode one of the AMD EPYC, on their 10 shared seeds), and the
  AMD EPYC replay report of ``adapters/no-adapters-test-10ep.json``. Their paired variance,
  as a share ``r`` of the variance two independent draws would have (``var(a) + var(b)``),
  says how much of an episode's score its seed fixes.
* **The committed 30- and 100-episode test runs**: each task's score variance ``s_t^2``, from
  which a K-episode replay of that run has the paired error
  ``sqrt(r * sum_t 2 s_t^2 / K) / T`` (``r = 1``: the replay independent of the recorded
  draw, the worst case).

For each episode count K and margin M the table gives, at the largest such error among the
committed runs (at the largest ``r`` measured), the false-failure rate of an honest replay
(the TOST of :mod:`cortexmt.verification.equivalence` at 95 %, normal approximation), the
smallest shift of the Tasks avg that fails with >= 80 % probability and the failure rate of
a 10-point shift (and the median run's false failures); then verify's whole rule, per-task
check included, on resamples of the honest pairs' own differences (K per task drawn with
replacement, each given a random sign: the recorded and the replayed play are two draws of
one episode, either order as likely).

    python benchmarks/verify_margin.py [--root leaderboard] [--draws 2000]
"""

from __future__ import annotations

import argparse
import itertools
import math
import re
from pathlib import Path

import numpy as np
from scipy import stats

from cortexmt.leaderboard import migrated, read_json
from cortexmt.verification.equivalence import (
    ALPHA,
    EPISODES_PER_TASK,
    MARGIN,
    TASK_ALPHA,
    equivalence,
)

EPISODE_COUNTS = (10, 20, 30)
MARGINS = (4.0, 5.0, 6.0, 7.5)
#: The committed replay on another CPU (its recorded and replayed scores, one table per task).
REPORT = "verification/adapters-no-adapters-test-10ep-amd-epyc.txt"
ROW = re.compile(r"^\| (\d+)\*? \| ([^|]+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \| (yes|NO) \|$")


def runs(root: Path) -> dict[str, dict]:
    files = sorted((root / "submissions").glob("*/*.json"))
    return {str(p.relative_to(root / "submissions")): migrated(p, read_json(p)) for p in files}


def replay_identity(data: dict) -> tuple:
    """What two runs share when one is an honest replay of the other's episodes."""
    adaptation = data.get("adaptation") or {}
    return (
        data["agent"],
        (data["checkpoint"] or {}).get("sha256"),
        tuple(sorted((data.get("agent_options") or {}).items())),
        adaptation.get("method"),
        adaptation.get("demos"),
        data["split"],
        data["image_size"],
        data["render_size"],
    )


def machine(data: dict) -> str:
    hardware = data["hardware"]
    cpu = " ".join(str(hardware[k]) for k in ("cpu_model", "cpu_capability") if k in hardware)
    return f"{cpu or 'CPU not recorded'}, commit {data['commit'][:7]}"


def paired(a: dict, b: dict) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    """Each shared task's scores of ``a`` and ``b`` on their shared seeds."""
    scores = {}
    for task in sorted(set(a["tasks"]) & set(b["tasks"])):
        first = {e["seed"]: e["score"] for e in a["tasks"][task]["episodes"]}
        second = {e["seed"]: e["score"] for e in b["tasks"][task]["episodes"]}
        seeds = sorted(set(first) & set(second))
        if len(seeds) < 2:
            return None
        scores[task] = (np.array([first[s] for s in seeds]), np.array([second[s] for s in seeds]))
    return scores or None


def honest_pairs(found: dict[str, dict]) -> list[tuple[str, dict]]:
    """Pairs of committed runs of one replay identity, played apart (another machine, commit
    or thread count): each a replay of the other's shared seeds."""
    groups: dict[tuple, list[str]] = {}
    for name, data in found.items():
        groups.setdefault(replay_identity(data), []).append(name)
    pairs = []
    for names in groups.values():
        for x, y in itertools.combinations(sorted(names), 2):
            scores = paired(found[x], found[y])
            if scores is not None:
                label = f"{x} ({machine(found[x])}) / {y} ({machine(found[y])})"
                pairs.append((label, scores))
    return pairs


def report_pair(root: Path) -> tuple[str, dict] | None:
    """The recorded and replayed scores of the committed AMD EPYC replay report."""
    path = root / REPORT
    if not path.is_file():
        return None
    scores: dict[str, tuple[list, list]] = {}
    task = None
    for line in path.read_text().splitlines():
        if line.endswith("(* chosen, others played in the same batch)"):
            task = line.split(" ")[0]
        match = ROW.match(line)
        if match and task:
            recorded, replayed = scores.setdefault(task, ([], []))
            recorded.append(float(match[2]))
            replayed.append(float(match[4]))
    arrays = {t: (np.array(a), np.array(b)) for t, (a, b) in scores.items()}
    return f"{REPORT} (replayed on AMD EPYC)", arrays


def share_of_independent(scores: dict) -> tuple[float, float, int, int]:
    """``r``: the paired variance over the variance of two independent draws; the paired
    error at 10 episodes per task; equal scores; episodes."""
    paired_variance = sum(np.var(b - a, ddof=1) for a, b in scores.values())
    independent = sum(np.var(a, ddof=1) + np.var(b, ddof=1) for a, b in scores.values())
    error10 = math.sqrt(paired_variance / 10) / len(scores)
    equal = sum(int(np.sum(a == b)) for a, b in scores.values())
    count = sum(len(a) for a, _ in scores.values())
    return (paired_variance / independent if independent else 0.0), error10, equal, count


def run_variances(found: dict[str, dict]) -> dict[str, np.ndarray]:
    """Each 30- or 100-episode test run's per-task score variances."""
    return {
        name: np.array(
            [np.var([e["score"] for e in t["episodes"]], ddof=1) for t in d["tasks"].values()]
        )
        for name, d in found.items()
        if d["split"] == "test" and d["episodes_per_task"] >= 30
    }


def model_error(variances: np.ndarray, share: float, episodes: int) -> float:
    return math.sqrt(share * 2 * variances.sum() / episodes) / len(variances)


def failure_rate(error: float, margin: float, shift: float = 0.0) -> float:
    """P(the TOST fails) for a difference ~ N(shift, error^2) (normal approximation)."""
    inner = margin - stats.norm.ppf(1 - ALPHA) * error
    if inner <= 0:
        return 1.0
    passes = stats.norm.cdf((inner - shift) / error) - stats.norm.cdf((-inner - shift) / error)
    return float(1 - passes)


def detectable_shift(error: float, margin: float, power: float = 0.8) -> float:
    """The smallest shift that fails with probability >= ``power``."""
    low, high = 0.0, 100.0
    for _ in range(60):
        middle = (low + high) / 2
        low, high = (
            (low, middle) if failure_rate(error, margin, middle) >= power else (middle, high)
        )
    return high


def rule_fails(differences: np.ndarray, margin: float) -> np.ndarray:
    """verify's rule (:func:`cortexmt.verification.equivalence.equivalence`) on many replays
    at once: ``differences`` is draws x tasks x episodes; ``True`` where a replay fails."""
    draws, tasks, episodes = differences.shape
    means = differences.mean(axis=2)
    shares = differences.var(axis=2, ddof=1) / episodes
    variance = shares.sum(axis=1)
    difference = means.mean(axis=1)
    error = np.sqrt(variance) / tasks
    with np.errstate(divide="ignore", invalid="ignore"):
        dof = variance**2 / (shares**2 / (episodes - 1)).sum(axis=1)
        t_low, t_high = (difference + margin) / error, (margin - difference) / error
        p_value = np.maximum(stats.t.sf(t_low, dof), stats.t.sf(t_high, dof))
        task_t = np.abs(means) / np.sqrt(shares)
        task_p = 2 * stats.t.sf(task_t, episodes - 1)
    p_value = np.where(variance == 0, np.where(np.abs(difference) < margin, 0.0, 1.0), p_value)
    task_p = np.where(shares == 0, np.where(means != 0, 0.0, 1.0), task_p)
    shifted = task_p.min(axis=1) < TASK_ALPHA / tasks  # Holm rejects any iff its first does
    return (p_value >= ALPHA) | shifted


def resampled(scores: dict, episodes: int, draws: int, generator) -> np.ndarray:
    """Honest replays under the null: each task's paired differences drawn with replacement
    and given random signs (recorded and replayed are two draws of one episode, so either
    order is as likely): draws x tasks x episodes."""
    differences = [b - a for a, b in scores.values()]
    drawn = np.stack([generator.choice(d, size=(draws, episodes)) for d in differences], axis=1)
    return drawn * generator.choice([-1.0, 1.0], size=drawn.shape)


def check_against_verify(sample: np.ndarray, margin: float) -> None:
    """The vectorised rule gives :func:`equivalence`'s verdicts (a few replays checked)."""
    fails = rule_fails(sample, margin)
    for index in range(min(20, len(sample))):
        verdict = equivalence({str(t): d for t, d in enumerate(sample[index])}, margin)
        assert fails[index] == (not verdict.passed), (index, verdict)


def bootstrap_failures(
    pairs: list[tuple[str, dict]], episodes: int, margin: float, draws: int
) -> tuple[float, float, float, float]:
    """Shares of resampled replays of the honest pairs that fail: as they are (mean over the
    pairs, and the worst pair's), with every recorded score raised by 10 points, and with one
    task's raised by 10 (each task in turn)."""
    generator = np.random.default_rng(0)
    honest, shifted, one = [], [], []
    for _, scores in pairs:
        sample = resampled(scores, episodes, draws, generator)
        check_against_verify(sample, margin)
        honest.append(rule_fails(sample, margin).mean())
        shifted.append(rule_fails(sample - 10.0, margin).mean())
        tasks = sample.shape[1]
        raise_one = np.zeros_like(sample)
        raise_one[np.arange(draws), np.arange(draws) % tasks, :] = 10.0
        one.append(rule_fails(sample - raise_one, margin).mean())
    return (
        float(np.mean(honest)),
        float(np.max(honest)),
        float(np.mean(shifted)),
        float(np.mean(one)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--root", type=Path, default=Path(__file__).resolve().parent.parent / "leaderboard"
    )
    parser.add_argument("--draws", type=int, default=2000, help="bootstrap replays per pair")
    args = parser.parse_args()
    found = runs(args.root)
    pairs = honest_pairs(found)
    extra = report_pair(args.root)
    if extra is not None:
        pairs.append(extra)
    print("## Honest replays on another machine (committed)\n")
    print("| pair | tasks | episodes | equal scores | r | paired error at K=10 |")
    print("|---|---|---|---|---|---|")
    known_shares = []
    for label, scores in pairs:
        share, error10, equal, count = share_of_independent(scores)
        if len(scores) == 12:
            known_shares.append(share)
        print(f"| {label} | {len(scores)} | {count} | {equal} | {share:.2f} | {error10:.2f} |")
    known_pairs = [(label, s) for label, s in pairs if len(s) == 12]
    share = max(known_shares)
    variances = run_variances(found)
    worst_run = max(variances, key=lambda n: model_error(variances[n], share, 10))
    print(f"\nr used below: {share:.2f} (the largest of the known-task pairs); worst case r = 1.")
    print(
        f"{len(variances)} committed 30/100-episode test runs; the largest modelled error is "
        f"{worst_run}'s.\n"
    )
    median_run = sorted(variances, key=lambda n: model_error(variances[n], share, 10))[
        len(variances) // 2
    ]
    print(
        "| K | margin | error, worst run | false failures, worst run | false failures, median "
        "run | shift failing 80 %, worst run | 10-point shift fails, worst run | false "
        "failures, worst run, r = 1 | bootstrap false failures (mean / worst pair) | "
        "bootstrap 10-point shift fails | bootstrap one task +10 fails |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for episodes, margin in itertools.product(EPISODE_COUNTS, MARGINS):
        error = model_error(variances[worst_run], share, episodes)
        median = model_error(variances[median_run], share, episodes)
        worst = model_error(variances[worst_run], 1.0, episodes)
        honest, worst_pair, shifted, one = bootstrap_failures(
            known_pairs, episodes, margin, args.draws
        )
        chosen = "**" if (episodes, margin) == (EPISODES_PER_TASK, MARGIN) else ""
        print(
            f"| {chosen}{episodes}{chosen} | {chosen}{margin:g}{chosen} | {error:.2f} | "
            f"{failure_rate(error, margin):.1%} | "
            f"{failure_rate(median, margin):.1%} | {detectable_shift(error, margin):.1f} | "
            f"{failure_rate(error, margin, 10.0):.1%} | {failure_rate(worst, margin):.1%} | "
            f"{honest:.1%} / {worst_pair:.1%} | {shifted:.1%} | {one:.1%} |"
        )
    few_shot = [(label, s) for label, s in pairs if len(s) != 12]
    for label, scores in few_shot:
        honest, _, shifted, _ = bootstrap_failures(
            [(label, scores)], EPISODES_PER_TASK, MARGIN, args.draws
        )
        print(
            f"\nFew-shot pair {label}: at K = {EPISODES_PER_TASK}, margin {MARGIN:g}, bootstrap "
            f"false failures {honest:.1%}, a 10-point shift fails {shifted:.1%}."
        )
    print(
        f"\nChosen (bold): K = {EPISODES_PER_TASK}, margin {MARGIN:g}. TOST at {1 - ALPHA:.0%} "
        f"(each one-sided test at {ALPHA}); per-task check: paired "
        f"t-test per task, Holm over tasks at {TASK_ALPHA}."
    )


if __name__ == "__main__":
    main()
