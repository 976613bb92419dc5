"""The leaderboard's generated README: ranked tables with each headline score's standard
error and, from rliable (``cortexmt.metrics``), its stratified-bootstrap 95 % interval and
interquartile mean; the few-shot tables; how to submit; and :func:`render`, which writes it
with the charts (``cortexmt-leaderboard render``)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cortexmt.catalogue import BENCHMARKS, CATALOGUE
from cortexmt.leaderboard import (
    KNOWN,
    UNKNOWN,
    Submission,
    _agent_label,
    _cell,
    _episode_scores,
    _spread,
    check_all_submissions,
    observation_of,
)
from cortexmt.leaderboard_paper import paper_tables, render_block
from cortexmt.leaderboard_recipes import seed_groups, training_seed
from cortexmt.metrics import (
    BOOTSTRAP_REPS,
    BOOTSTRAP_SEED,
    Interval,
    interval_estimates,
    mean_and_standard_error,
    task_groups,
)


@dataclass(frozen=True)
class RowStatistics:
    """A row's headline aggregate: the mean over tasks with its standard error over episodes,
    and rliable's stratified-bootstrap interval of that mean and interquartile mean."""

    mean: float
    error: float | None
    mean_interval: Interval
    iqm: Interval


def row_statistics(s: Submission, key: str) -> RowStatistics:
    """The statistics of aggregate ``key`` (``tasks_avg``, ``few_shot_mean``) of a run."""
    scores = _episode_scores(s, task_groups()[key])
    mean, error = mean_and_standard_error(scores)
    estimates = interval_estimates(scores)
    return RowStatistics(mean, error, estimates["mean"], estimates["iqm"])


#: What markdown or HTML could read in a table cell, as text: ``<`` and ``&`` as entities
#: (HTML shown, not run), ``|`` as an entity (a cell never splits), ``[`` and ``]`` escaped (no
#: link or image), and the backslash and backtick that could undo those escapes.
_CELL_ESCAPES = str.maketrans(
    {
        "&": "&amp;",
        "<": "&lt;",
        ">": "&gt;",
        "|": "&#124;",
        "\\": "\\\\",
        "`": "\\`",
        "[": "\\[",
        "]": "\\]",
    }
)


def cell_text(value: object) -> str:
    """``value`` (text a results file chose: options, hardware, a checkpoint path) as the text
    of one table cell on one line, so that it can neither break the table nor add a heading,
    a link or HTML to the README."""
    return " ".join(str(value).splitlines()).translate(_CELL_ESCAPES)


def _bounds(interval: Interval) -> str:
    return f"[{interval.low:.1f}, {interval.high:.1f}]"


def _statistics_cells(s: Submission, key: str, statistics: RowStatistics) -> str:
    """Headline ± standard error | its 95 % interval | IQM with its 95 % interval."""
    return (
        f"**{_cell(s.data['aggregates'].get(key))}**{_spread(statistics.error)} | "
        f"{_bounds(statistics.mean_interval)} | "
        f"{_cell(statistics.iqm.point)} {_bounds(statistics.iqm)}"
    )


def _plural(count, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def ranked(entries: Iterable[Submission], key: str) -> list[Submission]:
    """The runs that have aggregate ``key``, highest first; privileged agents (reference
    rows, not entries) after every entry, ranked among themselves."""
    return sorted(
        (s for s in entries if key in s.data["aggregates"]),
        key=lambda s: (s.data["privileged"], -s.data["aggregates"][key], s.data["agent"], s.run),
    )


def _ranks(rows: list[Submission], key: str) -> list[str]:
    """``1``, ``2``, ... for entries (equal scores share a rank), ``†`` for privileged rows."""
    ranks, previous = [], None
    for position, s in enumerate(rows, start=1):
        if s.data["privileged"]:
            ranks.append("†")
            continue
        value = s.data["aggregates"][key]
        if previous is None or value != previous[1]:
            previous = (position, value)
        ranks.append(str(previous[0]))
    return ranks


def headline_rows(rows: Iterable[Submission]) -> list[Submission]:
    """The best run of each agent among ranked ``rows``: what the charts draw."""
    seen: set[str] = set()
    best = []
    for s in rows:
        if s.data["agent"] not in seen:
            seen.add(s.data["agent"])
            best.append(s)
    return best


def _run_link(s: Submission) -> str:
    """The agent and file names are validated to be plain (``RUN_FILE``, the schema)."""
    return f"[{cell_text(s.run)}](submissions/{s.data['agent']}/{s.path.name})"


def _recipe_label(s: Submission) -> str:
    """The agent with its training preset (where it has one) and few-shot adaptation."""
    preset = s.data["config"]["training"]["train"].get("preset")
    parts = [s.data["agent"]] + ([preset] if preset else [])
    if s.data.get("adaptation"):
        parts.append(f"({_adaptation_label(s)})")
    return " ".join(parts)


def _seed_group_lines(groups: list[list[Submission]], key: str) -> list[str]:
    lines = [
        "| agent | split | episodes/task | training seeds | headline, mean ± std over seeds "
        "| runs |",
        "|---|---|---|---|---|---|",
    ]
    for runs in groups:
        first = runs[0]
        scores = [r.data["aggregates"][key] for r in runs]
        seeds = ", ".join(str(training_seed(r)) for r in runs)
        lines.append(
            f"| {cell_text(_recipe_label(first))} | {first.data['split']} | "
            f"{first.data['episodes_per_task']} | {seeds} | "
            f"**{np.mean(scores):.1f}** ± {np.std(scores, ddof=1):.1f} | "
            f"{', '.join(_run_link(r) for r in runs)} |"
        )
    return lines


#: The charts ``render`` draws next to README.md.
PER_TASK_CHART = "per_task.png"
PROFILE_CHART = "performance_profile.png"
#: The few-shot mean against the number of demos, drawn from the submissions themselves.
DEMOS_CHART = "fewshot_demos.png"


def _how_to_submit() -> list[str]:
    return [
        "## How to submit",
        "",
        "1. Evaluate your agent on the test split, on all 12 known tasks and/or all 15 unseen",
        "   tasks, writing its results file straight into this folder: "
        "`submissions/<agent>/<run>.json`,",
        "   `<agent>` being the registered name the file records (`cortexmt-eval --list-agents`)",
        "   and `<run>` any name of letters, digits, `_`, `.` and `-` that tells your runs apart;",
        "   a regular file (no link) of at most 4 MiB. Anything else under `submissions/` is",
        "   refused by name.",
        "",
        "   ```bash",
        "   cortexmt-eval --agent <agent> --tasks known --split test --episodes 10 \\",
        "       --out leaderboard/submissions/<agent>/<run>.json",
        "   # few-shot setting: --tasks unknown --fewshot-demos 5 --adapt <method>",
        "   ```",
        "",
        "2. `cortexmt-leaderboard validate` checks every file here, reading JSON only (nothing",
        "   in a submission is run): the schema; no NaN, malformed JSON or duplicate key; all 12",
        "   known and/or all 15 unseen tasks, each with `episodes_per_task` episodes on seeds",
        "   `first_seed`+i in order, `first_seed` that of the `split` (500 for test, 400 for",
        "   val); every episode's score the one its task's metric gives its return and success",
        "   flags; `privileged` as the agent is registered; the folder matching the `agent`",
        "   field; and every task's mean, std, success rate and every aggregate",
        "   recomputing from the per-episode scores. Text from a results file is escaped here.",
        "3. `cortexmt-leaderboard render` rewrites this README and its charts from the",
        "   submissions (`render --check` fails when README.md is stale). Submit the results",
        "   file with the regenerated README.md and charts; results files are never edited.",
        "4. `cortexmt-leaderboard compare A.json B.json` sets two results files on the same",
        "   seeds side by side, with A - B and the paired standard error of that difference",
        "   per benchmark and overall: a gap within about two paired errors tells nothing. Any",
        "   two `cortexmt-eval` outputs can be compared, in this folder or not.",
        "",
        "The three commands work from any folder: they find this one next to the installed",
        "`cortexmt` package (a checkout installed with `pip install -e .`); `--root DIR` names",
        "another leaderboard folder. An agent that reads simulator state declares itself",
        "privileged: its rows are listed as references (†) after the ranked entries.",
    ]


def tables(entries: Iterable[Submission]) -> tuple[list[Submission], list[Submission]]:
    """The known-task table's rows and the few-shot table's, each ranked: what the README
    lists and what the charts draw the headline rows of."""
    entries = list(entries)
    known = ranked((s for s in entries if set(s.data["tasks"]) >= KNOWN), "tasks_avg")
    few_shot = ranked((s for s in entries if set(s.data["tasks"]) >= UNKNOWN), "few_shot_mean")
    return known, few_shot


def render_readme(entries: Iterable[Submission]) -> str:
    known, few_shot = tables(entries)
    lines = [
        "# CortexMT leaderboard",
        "",
        "<!-- Generated by `cortexmt-leaderboard render`; edit the submissions, not this file. -->",
        "",
        "Scores are 0-100 per task (DMC: return / 10; Adroit: success on more than 20 (pen) or",
        "25 (relocate) steps; MetaWorld: success at the last step), averaged over each run's",
        "episodes. Validation episodes use reset seeds 400+i, test episodes 500+i. Rows are",
        "ranked by their headline score (Tasks avg; few-shot mean), highest first.",
        "**†** marks privileged agents, which read simulator state: their scores are upper",
        "bounds for reference, not entries, listed after them. Every row links to its results",
        "file, which records the command, commit, seeds, per-episode scores and hardware.",
        "",
        "- **±** is the standard error of the headline mean over episodes (tasks' episodes",
        "  taken as independent, the tasks fixed); two runs on the same seeds are compared,",
        "  with the paired error of their difference, by `cortexmt-leaderboard compare`.",
        "- **95 % CI** is a stratified-bootstrap confidence interval of that mean over tasks",
        "  and episodes ([rliable](https://github.com/google-research/rliable), "
        f"{BOOTSTRAP_REPS} resamples,",
        f"  seed {BOOTSTRAP_SEED}): each resample draws the tasks, then each task's episodes.",
        "  It is wider than ±: it also counts how much the score owes to which tasks are in",
        "  the suite.",
        "- **IQM** is the interquartile mean of all the run's episode scores: the mean of",
        "  their middle 50 %, the lowest and the highest quarter left out (rliable's robust",
        "  aggregate, which a few outlying tasks or episodes do not move); it reads 0 where",
        "  about three quarters of a run's episodes score 0. Its interval comes from the",
        "  same resamples.",
        "",
        *_how_to_submit(),
        "",
        "## Known tasks (multi-task setting)",
        "",
        "| # | agent | run | split | episodes/task | scale | Adroit | DMC | MetaWorld | "
        "Benchmarks avg | Tasks avg | 95 % CI | IQM (95 % CI) | hardware |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for rank, s in zip(_ranks(known, "tasks_avg"), known, strict=True):
        a, hw = s.data["aggregates"], s.data["hardware"]
        cells = " | ".join(_cell(a.get(b)) for b in BENCHMARKS)
        statistics = _statistics_cells(s, "tasks_avg", row_statistics(s, "tasks_avg"))
        lines.append(
            f"| {rank} | {cell_text(_agent_label(s))} | {_run_link(s)} | "
            f"{s.data['split']} | {s.data['episodes_per_task']} | {_scale(s)} | {cells} | "
            f"{_cell(a.get('benchmarks_avg'))} | {statistics} | "
            f"{cell_text(_hardware(hw))} |"
        )
    if not known:
        lines.append("| | (no submissions yet) | | | | | | | | | | | | |")
    lines += ["", "## Unseen tasks (few-shot setting)", ""] + _few_shot_tables(few_shot)
    grouped = [
        (key, seed_groups(rows))
        for key, rows in (("tasks_avg", known), ("few_shot_mean", few_shot))
    ]
    if any(groups for _, groups in grouped):
        lines += [
            "",
            "## Over training seeds",
            "",
            "Runs of one recipe (agent, evaluation, agent and training configuration) on",
            "several training seeds, as the paper reports its rows: the mean of their headline",
            "scores (Tasks avg; few-shot mean) ± their standard deviation over seeds (n - 1).",
            "",
        ]
        for key, groups in grouped:
            if groups:
                lines += _seed_group_lines(groups, key) + [""]
    lines += ["", "## Beside the paper", "", *paper_tables(entries)]
    if known or few_shot:
        lines += [
            "",
            "## Per task",
            "",
            f"![Per-task scores]({PER_TASK_CHART})",
            "",
            "*Each task's mean score with its standard error over episodes (error bars), one",
            "panel per benchmark, for the best run of each agent in each table above (the",
            "unseen tasks: the few-shot table's); privileged references in grey.*",
            "",
            "## Performance profiles",
            "",
            f"![Performance profiles]({PROFILE_CHART})",
            "",
            "*rliable's score distributions: the fraction of a run's episode scores (all its",
            "tasks' episodes together) above each threshold τ, with stratified-bootstrap 95 %",
            "bands (episodes resampled within each task), for the same runs as above: a curve",
            "above another at every τ is better whatever score one asks for. Privileged",
            "references in grey.*",
        ]
    lines.append("")
    return "\n".join(lines)


def _scale(s: Submission) -> str:
    """The observation scale a row was measured at (``96px``, ``224px from 256``)."""
    return observation_of(s.path, s.data).label


def _hardware(hardware: dict) -> str:
    model = f" ({hardware['cpu_model']})" if hardware.get("cpu_model") else ""
    workers = _plural(hardware.get("workers", "?"), "worker")
    return f"{hardware.get('cpus', '?')} CPUs{model}, {workers}"


def _adaptation_label(s: Submission) -> str:
    """How a few-shot run adapted (``te-search, 5 demos``); ``—`` for agents that did not."""
    adaptation = s.data.get("adaptation")
    if not adaptation:
        return "—"
    return f"{adaptation['method']}, {_plural(adaptation['demos'], 'demo')}"


def _adaptation_seconds(s: Submission) -> str:
    """Mean and range of the adaptation time per task, as recorded by the harness."""
    adaptation = s.data.get("adaptation")
    if not adaptation:
        return "—"
    seconds = [record["seconds"] for record in adaptation["tasks"].values()]
    return f"{np.mean(seconds):.0f} ({min(seconds):.0f}-{max(seconds):.0f})"


def _few_shot_tables(few_shot: list[Submission]) -> list[str]:
    lines = [
        "| # | agent | run | adaptation | adaptation s/task, mean (range) | split | "
        "episodes/task | scale | few-shot mean (15 tasks) | 95 % CI | IQM (95 % CI) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ranks = _ranks(few_shot, "few_shot_mean")
    for rank, s in zip(ranks, few_shot, strict=True):
        statistics = row_statistics(s, "few_shot_mean")
        lines.append(
            f"| {rank} | {cell_text(_agent_label(s))} | {_run_link(s)} | "
            f"{cell_text(_adaptation_label(s))} | {_adaptation_seconds(s)} | {s.data['split']} | "
            f"{s.data['episodes_per_task']} | {_scale(s)} | "
            f"{_statistics_cells(s, 'few_shot_mean', statistics)} |"
        )
    if not few_shot:
        return lines + ["| | (no submissions yet) | | | | | | | | | |"]
    header = " | ".join(
        f"{'#' + rank if rank != '†' else '†'} {cell_text(s.run)}"
        for rank, s in zip(ranks, few_shot, strict=True)
    )
    lines += [
        "",
        "Per unseen task (columns: the rows above, by rank):",
        "",
        f"| task | {header} |",
        "|---" * (len(few_shot) + 1) + "|",
    ]
    for task in (spec.name for spec in CATALOGUE.select("unknown")):
        cells = " | ".join(_cell(s.data["tasks"][task]["mean"]) for s in few_shot)
        lines.append(f"| {task} | {cells} |")
    if _has_sweep(few_shot):
        lines += [
            "",
            f"![Few-shot mean against the number of demos]({DEMOS_CHART})",
            "",
            "*Few-shot mean against the number of demonstrations adapted from, one line per "
            "agent and method (a dot where a method ran at one count only), from the test "
            "runs above.*",
        ]
    return lines


def _demo_points(entries: Iterable[Submission]) -> dict[str, list[tuple[int, float]]]:
    """(demos, few-shot mean) points of the test runs, by agent and method."""
    points: dict[str, dict[int, float]] = {}
    for s in entries:
        adaptation = s.data.get("adaptation")
        if adaptation and s.data["split"] == "test":
            key = f"{_agent_label(s)} {adaptation['method']}"
            points.setdefault(key, {})[adaptation["demos"]] = s.data["aggregates"]["few_shot_mean"]
    return {k: sorted(v.items()) for k, v in points.items()}


def _has_sweep(entries: Iterable[Submission]) -> bool:
    """The chart is drawn once some method was run at two demo counts or more."""
    return any(len(points) >= 2 for points in _demo_points(entries).values())


def render(root: Path, check: bool = False) -> bool:
    """Regenerates ``README.md`` and the charts, and the tables beside the paper in the
    project README next to ``root`` (where it holds their markers); with ``check``, only
    says whether both are what render would write."""
    entries = check_all_submissions(root)
    texts = {root / "README.md": render_readme(entries)}
    project_readme = root.parent / "README.md"
    if project_readme.is_file():
        current = project_readme.read_text()
        texts[project_readme] = render_block(current, entries)
    if check:
        return all(path.exists() and path.read_text() == text for path, text in texts.items())
    from cortexmt.atomic import write_atomically

    for path, text in texts.items():
        write_atomically(path, lambda temporary, text=text: Path(temporary).write_text(text))
    from cortexmt.leaderboard_charts import (
        render_chart,
        render_demos_chart,
        render_profile_chart,
    )

    known, few_shot = (headline_rows(rows) for rows in tables(entries))
    if known or few_shot:
        render_chart(known, few_shot, root / PER_TASK_CHART)
        render_profile_chart(known, few_shot, root / PROFILE_CHART)
    if _has_sweep(entries):
        render_demos_chart(entries, root / DEMOS_CHART)
    return True
