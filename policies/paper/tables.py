"""CortexMT's rows beside the paper's: Table 1 and the few-shot table from the leaderboard's
test runs, each row the mean ± std over training seeds as the paper prints it, and whether
each of the paper's claims holds at CortexMT's scale, with the paired difference and its
error. Written to ``docs/paper.md`` by ``python -m cortexmt.policies.paper``.

Only runs with the paper's statistics count (:data:`~.numbers.TABLE1_EPISODES` test episodes
per task and more; :data:`~.numbers.FEW_SHOT_EPISODES` for few-shot runs).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from cortexmt.catalogue import CATALOGUE
from cortexmt.leaderboard import KNOWN, UNKNOWN, Submission, _cell, paired_difference
from cortexmt.policies.paper.numbers import (
    APPENDIX,
    FEW_SHOT,
    FEW_SHOT_DEMOS,
    FEW_SHOT_EPISODES,
    FEW_SHOT_METHODS,
    TABLE1,
    TABLE1_EPISODES,
    TE_SEARCH_PER_TASK,
    PaperRow,
    appendix_row,
    few_shot_method,
    preset_of,
    table1_row,
)
from cortexmt.policies.paper.recipes import recipe_groups, training_seed


@dataclass(frozen=True)
class Claim:
    """``A - weight x B > 0`` on the test episodes: the paper's statement of it, and the
    rows or few-shot methods A and B stand for."""

    statement: str
    a: str
    b: str
    weight: float = 1.0


TABLE1_CLAIMS = (
    Claim("the method beats single-task policies: (f) > (a)", "f", "a"),
    Claim("the method beats multi-task without adapters: (f) > (b)", "f", "b"),
    Claim("middle adapters add: (c) > (b)", "c", "b"),
    Claim("conditioning them adds: (d) > (c)", "d", "c"),
    Claim("a top adapter adds: (e) > (d)", "e", "d"),
    Claim("conditioning it adds: (f) > (e)", "f", "e"),
    Claim("the policy follows the embedding: (f) > (g)", "f", "g"),
    Claim("... its own task's: (f) > (h)", "f", "h"),
)
APPENDIX_CLAIMS = (
    Claim("conditioning the policy on e adds: (f) > policy-without-e", "f", "policy-without-e"),
    Claim("aggregated tokens beat the CLS token: (f) > cls", "f", "cls"),
    Claim("middle adapters add to a top one: (f) > c-top-only", "f", "c-top-only"),
)
FEW_SHOT_CLAIM = Claim(
    "te-search reaches ~75 % of finetune: te-search - 0.75 x finetune > 0",
    "te-search",
    "finetune",
    weight=0.75,
)


def _with_statistics(entries: Iterable[Submission], tasks: frozenset, episodes: int):
    """Test runs of all ``tasks`` with at least ``episodes`` per task."""
    return [
        s
        for s in entries
        if s.data["split"] == "test"
        and set(s.data["tasks"]) >= tasks
        and s.data["episodes_per_task"] >= episodes
    ]


def table1_groups(entries: Iterable[Submission]) -> dict[str, list[list[Submission]]]:
    """By Table 1 row and appendix ablation, the recipes run with the paper's statistics,
    each by training seed."""
    eligible = _with_statistics(entries, KNOWN, TABLE1_EPISODES)
    rows = {s.path: table1_row(s.data) or appendix_row(s.data) for s in eligible}
    return {
        row.key: recipe_groups(s for s in eligible if rows[s.path] == row.key)
        for row in TABLE1 + APPENDIX
    }


def few_shot_groups(entries: Iterable[Submission]) -> dict[tuple[str, int], list[list[Submission]]]:
    """By (method, demos), the recipes run with the paper's statistics, by training seed."""

    def key(s: Submission) -> tuple[str, int] | None:
        method = few_shot_method(s.data)
        return (method, s.data["adaptation"]["demos"]) if method else None

    eligible = [s for s in _with_statistics(entries, UNKNOWN, FEW_SHOT_EPISODES) if key(s)]
    return {
        k: recipe_groups(s for s in eligible if key(s) == k) for k in sorted(map(key, eligible))
    }


def _main_group(groups: list[list[Submission]]) -> list[Submission] | None:
    """The recipe a row's claims rest on: the one run on the most training seeds."""
    return max(groups, key=len) if groups else None


def _over_seeds(values: list[float]) -> str:
    if len(values) == 1:
        return f"{values[0]:.1f} (1 seed)"
    return f"**{np.mean(values):.1f}** ± {np.std(values, ddof=1):.1f} ({len(values)} seeds)"


def _runs(runs: list[Submission], key: str, link: str) -> str:
    return ", ".join(
        f"[s{training_seed(r)}]({link}submissions/{r.data['agent']}/{r.path.name}) "
        f"{r.data['aggregates'][key]:.1f}"
        for r in runs
    )


def _recipe_label(runs: list[Submission]) -> str:
    first = runs[0].data
    return f"{preset_of(first) or first['agent']}, {first['episodes_per_task']} eps"


def _group_lines(lead: str, groups: list[list[Submission]], key: str, link: str) -> list[str]:
    """One line per recipe run for a row (its cells up to the paper's value in ``lead``),
    or one saying it was not run yet."""
    if not groups:
        return [f"| {lead} | not run yet | | |"]
    return [
        f"| {lead} | {_over_seeds([r.data['aggregates'][key] for r in runs])} | "
        f"{_runs(runs, key, link)} | {_recipe_label(runs)} |"
        for runs in groups
    ]


def _table1_lines(
    groups: dict[str, list[list[Submission]]], link: str, rows: tuple[PaperRow, ...] = TABLE1
) -> list[str]:
    lines = [
        "| row | configuration | paper | CortexMT, mean ± std over training seeds | "
        "runs (training seed, Tasks avg) | recipe |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        paper = "—" if row.paper is None else f"{'≈ ' if row.approximate else ''}{row.paper:.1f}"
        name = row.key if row in APPENDIX else f"({row.key})"
        lines += _group_lines(f"{name} | {row.title} | {paper}", groups[row.key], "tasks_avg", link)
    return lines


def _few_shot_lines(groups: dict[tuple[str, int], list[list[Submission]]], link: str) -> list[str]:
    lines = [
        "| method | demos | paper | CortexMT, mean ± std over training seeds | "
        "runs (training seed, few-shot mean) | recipe |",
        "|---|---|---|---|---|---|",
    ]
    for method, demos in sorted({*groups, *FEW_SHOT}):
        mean, std = FEW_SHOT.get((method, demos), (None, None))
        paper = "—" if mean is None else f"{mean:g}" + ("" if std is None else f" ± {std:g}")
        lead = f"{method} | {demos} | {paper}"
        lines += _group_lines(lead, groups.get((method, demos), []), "few_shot_mean", link)
    return lines


def _ratio_lines(few_shot: dict[tuple[str, int], list[list[Submission]]]) -> list[str]:
    """te-search's share of finetune, the ratio of their means over the seeds run for both."""
    te_search, finetune = (
        _main_group(few_shot.get((method, FEW_SHOT_DEMOS), [])) for method in FEW_SHOT_METHODS
    )
    if not te_search or not finetune:
        return []
    seeds = {training_seed(r) for r in te_search} & {training_seed(r) for r in finetune}
    means = [
        np.mean([r.data["aggregates"]["few_shot_mean"] for r in runs if training_seed(r) in seeds])
        for runs in (te_search, finetune)
    ]
    if means[1] == 0:
        return []
    paper = FEW_SHOT["te-search", FEW_SHOT_DEMOS][0] / FEW_SHOT["finetune", FEW_SHOT_DEMOS][0]
    return [
        f"te-search / finetune from {FEW_SHOT_DEMOS} demos: {100 * means[0] / means[1]:.0f} % "
        f"(mean over training seeds {', '.join(map(str, sorted(seeds)))}; paper "
        f"{100 * paper:.0f} %).",
        "",
    ]


def _per_task_lines(runs: list[Submission] | None) -> list[str]:
    lines = [
        f"| unseen task | paper | CortexMT, mean over training seeds ({_seed_count(runs)}) |",
        "|---|---|---|",
    ]
    for task in (spec.name for spec in CATALOGUE.select("unknown")):
        ours = "—" if runs is None else _over_seeds_plain([_task_mean(r, task) for r in runs])
        lines.append(f"| {task} | {TE_SEARCH_PER_TASK[task]} | {ours} |")
    return lines


def _seed_count(runs: list[Submission] | None) -> str:
    if runs is None:
        return "not run yet"
    return f"te-search, {FEW_SHOT_DEMOS} demos, {len(runs)} seed{'s' if len(runs) > 1 else ''}"


def _task_mean(s: Submission, task: str) -> float:
    return s.data["tasks"][task]["mean"]


def _over_seeds_plain(values: list[float]) -> str:
    if len(values) == 1:
        return _cell(values[0])
    return f"{np.mean(values):.1f} ± {np.std(values, ddof=1):.1f}"


@dataclass(frozen=True)
class Verdict:
    """A claim's paired difference by training seed and over them, with a 95 % interval:
    over seeds (Student's t on the seeds' differences: training runs vary) where two or
    more were paired, else over that one seed's episodes only (normal)."""

    per_seed: list[tuple[int, float, float | None]]
    mean: float
    low: float
    high: float

    @property
    def word(self) -> str:
        if self.low > 0:
            return "holds"
        if self.high < 0:
            return "fails"
        return "not separated"


def verdict(
    a_runs: list[Submission], b_runs: list[Submission], names, weight: float = 1.0
) -> Verdict | None:
    """Runs of A and B paired by training seed (B's run of the same seed), episode by episode
    on the test seeds both played; ``None`` where no training seed was run for both."""
    b_by_seed = {training_seed(r): r for r in b_runs}
    per_seed = [
        (training_seed(a), *paired_difference(a, b_by_seed[training_seed(a)], names, weight, True))
        for a in a_runs
        if training_seed(a) in b_by_seed
    ]
    if not per_seed:
        return None
    differences = np.array([d for _, d, _ in per_seed])
    mean = float(differences.mean())
    if len(per_seed) >= 2:
        half = stats.t.ppf(0.975, len(per_seed) - 1) * differences.std(ddof=1)
        half /= np.sqrt(len(per_seed))
    else:
        error = per_seed[0][2]
        half = np.inf if error is None else stats.norm.ppf(0.975) * error
    return Verdict(per_seed, mean, mean - half, mean + half)


def _claim_line(claim: Claim, found: Verdict | None) -> str:
    if found is None:
        return f"| {claim.statement} | not run yet | | | |"
    seeds = ", ".join(
        f"s{seed} {difference:+.1f}" + ("" if error is None else f" ± {error:.1f}")
        for seed, difference, error in found.per_seed
    )
    basis = "over seeds (t)" if len(found.per_seed) >= 2 else "one seed: over episodes only"
    return (
        f"| {claim.statement} | {seeds} | {found.mean:+.1f} | "
        f"[{found.low:+.1f}, {found.high:+.1f}] {basis} | **{found.word}** |"
    )


def _claims_header(statement: str) -> list[str]:
    return [
        f"| {statement} | A - B by training seed (paired over episodes) | mean | "
        "95 % interval | at CortexMT's scale |",
        "|---|---|---|---|---|",
    ]


def _table1_claim_lines(table1, claims: tuple[Claim, ...]) -> list[str]:
    lines = []
    for claim in claims:
        a, b = (_main_group(table1[key]) for key in (claim.a, claim.b))
        found = verdict(a, b, sorted(KNOWN)) if a and b else None
        lines.append(_claim_line(claim, found))
    return lines


def _claims_lines(table1, few_shot) -> list[str]:
    claim = FEW_SHOT_CLAIM
    a, b = (_main_group(few_shot.get((m, FEW_SHOT_DEMOS), [])) for m in (claim.a, claim.b))
    found = verdict(a, b, sorted(UNKNOWN), claim.weight) if a and b else None
    return [
        *_claims_header("the paper's claim"),
        *_table1_claim_lines(table1, TABLE1_CLAIMS),
        _claim_line(claim, found),
    ]


def paper_tables(entries: Iterable[Submission], link: str = "") -> list[str]:
    """The markdown of the tables beside the paper; ``link`` prefixes the links to results
    files (``leaderboard/`` from the project root)."""
    entries = list(entries)
    table1, few_shot = table1_groups(entries), few_shot_groups(entries)
    te_search = _main_group(few_shot.get(("te-search", FEW_SHOT_DEMOS), []))
    return [
        f"Test seeds, at least {TABLE1_EPISODES} episodes per task ({FEW_SHOT_EPISODES} for",
        "few-shot runs); each CortexMT cell is the mean ± sample std over the training seeds",
        "run so far (the paper: 3 training runs, 100 episodes per task, VC-1 ViT-B at 224 px;",
        "CortexMT: the cpu-scale encoder at 96 px, see each run's recipe). Values marked ≈",
        "were read off the authors' chart.",
        "",
        "Table 1, Tasks avg over the 12 known tasks:",
        "",
        *_table1_lines(table1, link),
        "",
        "Few-shot, the 15 unseen tasks (the method's weights, row (f)):",
        "",
        *_few_shot_lines(few_shot, link),
        "",
        *_ratio_lines(few_shot),
        f"te-search from {FEW_SHOT_DEMOS} demos by unseen task:",
        "",
        *_per_task_lines(te_search),
        "",
        "The paper's claims, paired by training seed on the same test episodes (each",
        "difference ± its paired standard error over episodes); the interval is over",
        "training seeds where two or more were run for both sides:",
        "",
        *_claims_lines(table1, few_shot),
        "",
        "The appendix ablations, Tasks avg over the 12 known tasks (their paper values are",
        "not among this project's records: —), and what each part of the method they take",
        "away adds, paired with (f) at the training seeds run for both:",
        "",
        *_table1_lines(table1, link, APPENDIX),
        "",
        *_claims_header("the part of the method"),
        *_table1_claim_lines(table1, APPENDIX_CLAIMS),
    ]


#: The page the tables are written to, from the checkout's root.
PAGE = Path("docs") / "paper.md"


def render_page(entries: Iterable[Submission]) -> str:
    """``docs/paper.md``: the tables beside the paper, linking to the leaderboard's files."""
    return "\n".join(
        [
            "# The paper's tables at cpu scale",
            "",
            "<!-- Generated by `python -m cortexmt.policies.paper`; edit the submissions, "
            "not this file. -->",
            "",
            "CortexMT's reference agent reproduces *Task-conditioned adaptation of visual",
            "features in multi-task policy learning* (CVPR 2024). This page sets the runs of",
            "its rows, from `leaderboard/submissions/`, beside the paper's numbers. It is a",
            "report on one agent, not the leaderboard: [the leaderboard](../leaderboard/README.md)",
            "ranks entries of any agent.",
            "",
            *paper_tables(entries, link="../leaderboard/"),
            "",
        ]
    )
