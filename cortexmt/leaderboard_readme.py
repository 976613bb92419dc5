"""The leaderboard's generated pages, from its entries (:mod:`cortexmt.leaderboard_entries`).

``README.md`` opens with one headline table per setting (known tasks, unseen tasks): one
row per entry, its training seeds' test runs pooled — mean ± sample std over seeds, rliable's
stratified-bootstrap 95 % interval and interquartile mean over the pooled episodes, the
benchmarks' means, the demonstrations it trained on, and how far its runs were verified on
another machine — with the references (expert †, random) under the ranked rows.
``ablations.md`` holds the studies of the headline methods (ablation entries, demo sweeps);
``archive.md`` lists every results file no entry names. :func:`render` writes them and the
charts (``cortexmt-leaderboard render``); nothing here knows of any paper or agent.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cortexmt.catalogue import BENCHMARKS, CATALOGUE
from cortexmt.leaderboard import (
    _BENCHMARK_TITLES,
    Submission,
    _cell,
    _episode_scores,
    check_all_submissions,
    observation_of,
)
from cortexmt.leaderboard_entries import (
    MIN_EPISODES,
    SETTINGS,
    Entry,
    check_entries,
)
from cortexmt.metrics import (
    BOOTSTRAP_REPS,
    BOOTSTRAP_SEED,
    Interval,
    aggregates,
    interval_estimates,
    task_groups,
)

#: The charts ``render`` draws next to README.md (headline entries only).
PER_TASK_CHART = "per_task.png"
PROFILE_CHART = "performance_profile.png"
#: The few-shot mean against the number of demos (ablations page).
DEMOS_CHART = "fewshot_demos.png"
PAGES = ("README.md", "ablations.md", "archive.md")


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
    """``value`` (text a results file or a manifest chose) as the text of one table cell on
    one line, so that it can neither break the table nor add a heading, a link or HTML."""
    return " ".join(str(value).splitlines()).translate(_CELL_ESCAPES)


def _plural(count, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


@dataclass(frozen=True)
class EntryRow:
    """An entry with its runs' submissions and their episodes pooled into one run."""

    entry: Entry
    runs: tuple[Submission, ...]
    pooled: Submission

    @property
    def privileged(self) -> bool:
        return self.pooled.data["privileged"]

    def per_seed(self, key: str) -> list[float]:
        return [s.data["aggregates"][key] for s in self.runs]

    def mean(self, key: str) -> float:
        return float(np.mean(self.per_seed(key)))


def pooled(entry: Entry, runs: Sequence[Submission]) -> Submission:
    """The entry's runs as one: each task's episodes of every training seed together (the
    seeds' runs play the same test seeds with other weights), its means recomputed."""
    first = runs[0]
    tasks = {}
    for task in first.data["tasks"]:
        episodes = [e for s in runs for e in s.data["tasks"][task]["episodes"]]
        scores = [e["score"] for e in episodes]
        tasks[task] = {"episodes": episodes, "mean": float(np.mean(scores))}
    data = {**first.data, "tasks": tasks}
    data["aggregates"] = aggregates({name: t["mean"] for name, t in tasks.items()})
    return Submission(Path("entries") / f"{entry.name}.json", entry.name, data)


def entry_rows(root: Path, checked: Sequence[Submission]) -> list[EntryRow]:
    by_file = {s.path.relative_to(root).as_posix(): s for s in checked}
    rows = []
    for entry in check_entries(root, checked):
        runs = tuple(by_file[run.file] for run in entry.runs)
        rows.append(EntryRow(entry, runs, pooled(entry, runs)))
    return rows


def ranked(rows: Iterable[EntryRow], setting: str, roles: tuple[str, ...]) -> list[EntryRow]:
    """The setting's rows of ``roles``, highest mean first; references after the others."""
    key = SETTINGS[setting][1]
    chosen = [r for r in rows if r.entry.setting == setting and r.entry.role in roles]
    return sorted(chosen, key=lambda r: (r.entry.role == "reference", -r.mean(key), r.entry.name))


def _rank_cells(rows: list[EntryRow]) -> list[str]:
    """1, 2, ... for ranked rows (equal means share a rank); references are not ranked:
    ``†`` where privileged, ``ref`` otherwise."""
    cells, previous, position = [], None, 0
    for row in rows:
        if row.entry.role == "reference":
            cells.append("†" if row.privileged else "ref")
            continue
        position += 1
        value = round(row.mean(row.entry.key), 6)
        if previous is None or value != previous[1]:
            previous = (position, value)
        cells.append(str(previous[0]))
    return cells


def _bounds(interval: Interval) -> str:
    return f"[{interval.low:.1f}, {interval.high:.1f}]"


def _over_seeds(values: list[float]) -> str:
    if len(values) < 2:
        return f"**{values[0]:.1f}**"
    return f"**{np.mean(values):.1f}** ± {np.std(values, ddof=1):.1f}"


def _statistics(row: EntryRow, key: str) -> str:
    """Mean ± std over seeds | 95 % CI of the pooled mean | IQM with its 95 % CI."""
    names = task_groups()[key]
    estimates = interval_estimates(_episode_scores(row.pooled, names))
    return (
        f"{_over_seeds(row.per_seed(key))} | {_bounds(estimates['mean'])} | "
        f"{estimates['iqm'].point:.1f} {_bounds(estimates['iqm'])}"
    )


def _seeds(row: EntryRow) -> str:
    seeds = [run.training_seed for run in row.entry.runs]
    if all(seed is None for seed in seeds):
        return str(len(seeds))
    return f"{len(seeds)} ({', '.join('?' if s is None else str(s) for s in seeds)})"


def _scales(row: EntryRow) -> str:
    """The observation scale(s) its runs were measured at (``96px``, ``224px from 256``)."""
    labels = dict.fromkeys(observation_of(s.path, s.data).label for s in row.runs)
    return ", ".join(labels)


def _demos(row: EntryRow) -> str:
    """Demonstrations per task it trained on, by benchmark (—: no training recorded)."""
    trainings = [(s.data.get("config") or {}).get("training") for s in row.runs]
    if not any(trainings):
        return "—"
    counts = [t.get("demos") if t else None for t in trainings]
    if all(c is None for c in counts):
        return "25 each"  # recorded before the protocol's counts: every dataset held 25
    per_benchmark = []
    for benchmark in BENCHMARKS:
        found = {c[t] for c in counts if c for t in c if t.startswith(f"{benchmark}-")}
        per_benchmark.append("/".join(str(n) for n in sorted(found)) or "—")
    return " / ".join(per_benchmark) + " (A/D/M)"


#: A verdict's words in the table; runs without a record are "not run".
_VERDICTS = {
    "exact": "exact",
    "reproduced": "reproduced",
    "not-reproduced": "NOT reproduced",
    "mismatch": "MISMATCH",
    "not-verifiable": "not verifiable",
}


def _verified(row: EntryRow, verdicts: dict[str, dict]) -> str:
    """Each verdict with the training seeds (or runs) it holds for."""
    grouped: dict[str, list[str]] = {}
    for run in row.entry.runs:
        record = verdicts.get(run.file)
        word = _VERDICTS.get(record["verdict"], record["verdict"]) if record else "not run"
        label = f"s{run.training_seed}" if run.training_seed is not None else "run"
        grouped.setdefault(word, []).append(label)
    return "; ".join(f"{word}: {' '.join(labels)}" for word, labels in grouped.items())


def _link(row: EntryRow) -> str:
    name = cell_text(row.entry.title)
    link = row.entry.link
    if link.startswith(("https://", "http://")) or link.startswith("../"):
        return f"[{name}]({cell_text(link).replace(' ', '%20')})"
    return name


def _runs_cell(row: EntryRow, prefix: str) -> str:
    return " ".join(
        f"[{'s' + str(run.training_seed) if run.training_seed is not None else 'run'}]"
        f"({prefix}{run.file})"
        for run in row.entry.runs
    )


def _table(rows: list[EntryRow], setting: str, verdicts: dict[str, dict], prefix: str = ""):
    key = SETTINGS[setting][1]
    benchmarks = BENCHMARKS if setting == "known" else ()
    head = "| # | entry | what it is | training seeds | episodes/task at scale |"
    head += " demos/task | adaptation |" if setting == "unknown" else " demos/task |"
    head += "".join(f" {_BENCHMARK_TITLES[b]} |" for b in benchmarks)
    headline = "Tasks avg" if setting == "known" else "few-shot mean"
    head += f" {headline}, mean ± std over seeds | 95 % CI | IQM (95 % CI) | verified | runs |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for rank, row in zip(_rank_cells(rows), rows, strict=True):
        first = row.runs[0].data
        cells = [
            rank,
            f"{_link(row)}{' †' if row.privileged else ''}",
            cell_text(row.entry.description),
            _seeds(row),
            f"{min(s.data['episodes_per_task'] for s in row.runs)} at {_scales(row)}",
            _demos(row),
        ]
        if setting == "unknown":
            adaptation = first.get("adaptation")
            cells.append(
                cell_text(f"{adaptation['method']}, {_plural(adaptation['demos'], 'demo')}")
                if adaptation
                else "—"
            )
        cells += [
            _cell(float(np.mean([s.data["aggregates"][b] for s in row.runs]))) for b in benchmarks
        ]
        cells += [
            _statistics(row, key),
            cell_text(_verified(row, verdicts)),
            _runs_cell(row, prefix),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    if not rows:
        lines.append("| | (no entries yet) |" + " |" * (head.count("|") - 3))
    return lines


def _per_task_lines(rows: list[EntryRow], setting: str) -> list[str]:
    """Each task's mean (pooled over seeds) of the rows, one column per row."""
    if not rows:
        return []
    header = " | ".join(cell_text(r.entry.name) + (" †" if r.privileged else "") for r in rows)
    lines = [f"| task | {header} |", "|---" * (len(rows) + 1) + "|"]
    for spec in CATALOGUE.select(setting):
        cells = " | ".join(_cell(r.pooled.data["tasks"][spec.name]["mean"]) for r in rows)
        lines.append(f"| {spec.name} | {cells} |")
    return lines


def _header() -> list[str]:
    return [
        "Scores are 0-100 per task (DMC: return / 10; Adroit: success on more than 20 (pen) or",
        "25 (relocate) steps; MetaWorld: success at the last step), on the **test** seeds",
        f"(500+i), at least {MIN_EPISODES['known']} episodes per known task and "
        f"{MIN_EPISODES['unknown']} per unseen task. One row per",
        "entry (a method with its recipe, `entries/<name>.json`), ranked by its headline",
        "score: the mean over its training seeds' runs ± their sample standard deviation (n - 1).",
        "",
        "- **95 % CI** and **IQM**: rliable's stratified-bootstrap interval of the mean over",
        f"  tasks and its interquartile mean ({BOOTSTRAP_REPS} resamples, seed {BOOTSTRAP_SEED}),",
        "  over the entry's episodes of every seed pooled (each resample draws the tasks, then",
        "  each task's episodes): it counts the tasks and episodes, the ± the seeds.",
        "- **demos/task**: the expert demonstrations per task it trained on, Adroit / DMC /",
        "  MetaWorld (CortexBench's protocol: 100 / 100 / 25; `25 each`: the earlier datasets).",
        "- **verified**: the newest `cortexmt-leaderboard verify --record` verdict of each run",
        "  (`verification/records/`): *exact* (bit for bit on a machine like the run's),",
        "  *reproduced* (replayed elsewhere, the Tasks-avg difference equivalent to zero within",
        "  the stated margin), *NOT reproduced* or *MISMATCH* (the replay contradicts the file),",
        "  *not verifiable* (weights not published by hash, or code not importable), *not run*.",
        "- **†** privileged references (they read simulator state): upper bounds; **ref** other",
        "  references (random actions): lower bounds. Neither is ranked.",
        "",
        "Ablations and diagnostics of the headline methods are on [ablations.md](ablations.md);",
        "every other results file (earlier protocols, retired checkpoints, shorter runs) on",
        "[archive.md](archive.md). Nothing is deleted: results files are never edited.",
    ]


def _how_to_submit() -> list[str]:
    return [
        "## How to submit",
        "",
        "1. Evaluate your agent on the test split, every task of a setting, writing a new",
        "   results file (`--out` never overwrites one). A registered agent is named by its",
        "   name, any other by its import path, found on `sys.path` or in `--agent-path DIR`:",
        "",
        "   ```bash",
        "   cortexmt-eval --agent my_agent:MyAgent --agent-path path/to/code \\",
        "       --tasks known --split test --episodes 30 --out my-agent-s0.json",
        "   # unseen tasks: --tasks unknown --episodes 20 --fewshot-demos 5 --adapt <method>",
        "   ```",
        "",
        "2. Add it to an entry (one per method; one results file per training seed):",
        "",
        "   ```bash",
        "   cortexmt-leaderboard submit my-agent-s0.json --entry my-agent \\",
        '       --title "My agent" --description "one line: what it is" --link https://...',
        "   ```",
        "",
        "   `submit` validates the file (reading JSON only: nothing in it is run; the schema,",
        "   every score recomputed from its episodes, seeds, privileged flag), copies it to",
        "   `submissions/<agent>/<run>.json`, writes `entries/<entry>.json` and renders these",
        "   pages. Then **open a pull request** with those files (results file, manifest,",
        "   regenerated pages and charts).",
        "3. Anyone can check a claim: `cortexmt-leaderboard verify submissions/<agent>/<run>.json",
        "   --record` replays it (the weights found by their SHA-256 under `policies/weights/`,",
        "   `$CORTEXMT_HOME/weights/` or `--weights-dir`) and records its verdict here.",
        "4. `cortexmt-leaderboard compare A.json B.json` sets two results files side by side on",
        "   their common tasks and seeds, with the paired standard error of A - B.",
    ]


def render_readme(rows: list[EntryRow], verdicts: dict[str, dict]) -> str:
    known = ranked(rows, "known", ("headline", "reference"))
    unseen = ranked(rows, "unknown", ("headline", "reference"))
    lines = [
        "# CortexMT leaderboard",
        "",
        "<!-- Generated by `cortexmt-leaderboard render`; edit the entries, not this file. -->",
        "",
        "## Known tasks (12; one policy for all, told the task)",
        "",
        *_table(known, "known", verdicts),
        "",
        "## Unseen tasks (15 MetaWorld tasks, few-shot: adapted from demonstrations)",
        "",
        *_table(unseen, "unknown", verdicts),
        "",
        *_header(),
        "",
        "## Per task",
        "",
        f"![Per-task scores]({PER_TASK_CHART})",
        "",
        "*Each task's mean over the entry's pooled episodes (error bars: its standard error),",
        "the headline entries and references above.*",
        "",
        f"![Performance profiles]({PROFILE_CHART})",
        "",
        "*rliable's score distributions: the fraction of an entry's episode scores above each",
        "threshold τ, with stratified-bootstrap 95 % bands.*",
        "",
        "Unseen tasks, each task's mean:",
        "",
        *_per_task_lines(unseen, "unknown"),
        "",
        *_how_to_submit(),
        "",
    ]
    return "\n".join(lines)


def render_ablations(rows: list[EntryRow], verdicts: dict[str, dict], sweep: bool) -> str:
    lines = [
        "# Ablations and diagnostics",
        "",
        "<!-- Generated by `cortexmt-leaderboard render`; edit the entries, not this file. -->",
        "",
        "Studies of the headline methods of [the leaderboard](README.md): what each part of a",
        "method adds, diagnostics of what it learned, other demo counts. Same statistics as the",
        "leaderboard; not ranked against its entries.",
    ]
    for setting, title in (("known", "Known tasks"), ("unknown", "Unseen tasks")):
        chosen = ranked(rows, setting, ("ablation",))
        if chosen:
            lines += ["", f"## {title}", "", *_table(chosen, setting, verdicts)]
    if sweep:
        lines += [
            "",
            f"![Few-shot mean against the number of demos]({DEMOS_CHART})",
            "",
            "*Few-shot mean against the number of demonstrations adapted from, by agent and",
            "method, from the test runs of every entry and archived file.*",
        ]
    return "\n".join(lines + [""])


def render_archive(checked: Sequence[Submission], rows: list[EntryRow], root: Path) -> str:
    """Every results file no entry names: kept, listed, never ranked."""
    named = {run.file for row in rows for run in row.entry.runs}
    lines = [
        "# Archive",
        "",
        "<!-- Generated by `cortexmt-leaderboard render`. -->",
        "",
        "Every results file under `submissions/` that no entry names: runs of earlier protocols",
        "or checkpoints, shorter runs, validation runs, one-off checks. Each stays as it was",
        "written and records its command, commit, seeds and hardware; none is ranked.",
        "",
        "| results file | agent | split | episodes/task | tasks | headline | created |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in checked:
        relative = s.path.relative_to(root).as_posix()
        if relative in named:
            continue
        key = next((k for k in ("tasks_avg", "few_shot_mean") if k in s.data["aggregates"]), None)
        headline = f"{key} {s.data['aggregates'][key]:.1f}" if key else "—"
        lines.append(
            f"| [{cell_text(relative)}]({relative}) | {cell_text(s.data['agent'])} | "
            f"{s.data['split']} | {s.data['episodes_per_task']} | {len(s.data['tasks'])} | "
            f"{headline} | {cell_text(s.data['created'][:10])} |"
        )
    return "\n".join(lines + [""])


def _verdicts(root: Path) -> dict[str, dict]:
    from cortexmt.verification import latest_verdicts

    return latest_verdicts(root)


def render(root: Path, check: bool = False, charts: bool = True) -> bool:
    """Regenerates the pages and (``charts``) the charts; with ``check``, only says whether
    the pages are what render would write."""
    from cortexmt.leaderboard_charts import has_sweep

    checked = check_all_submissions(root)
    rows = entry_rows(root, checked)
    verdicts = _verdicts(root)
    sweep = has_sweep(checked)
    texts = {
        root / "README.md": render_readme(rows, verdicts),
        root / "ablations.md": render_ablations(rows, verdicts, sweep),
        root / "archive.md": render_archive(checked, rows, root),
    }
    if check:
        return all(path.exists() and path.read_text() == text for path, text in texts.items())
    from cortexmt.atomic import write_atomically

    for path, text in texts.items():
        write_atomically(path, lambda temporary, text=text: Path(temporary).write_text(text))
    if not charts:
        return True
    from cortexmt.leaderboard_charts import render_entry_charts

    render_entry_charts(
        ranked(rows, "known", ("headline", "reference")),
        ranked(rows, "unknown", ("headline", "reference")),
        root / PER_TASK_CHART,
        root / PROFILE_CHART,
    )
    if sweep:
        from cortexmt.leaderboard_charts import render_demos_chart

        render_demos_chart(checked, root / DEMOS_CHART)
    return True
