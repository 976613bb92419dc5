"""The leaderboard's pictures: per-task scores (one panel per benchmark, error bars) and
rliable performance profiles of the headline entries, each entry in the colour its manifest
keeps; few-shot means against the number of demos. Runs are drawn as submissions (an entry
as its seeds' episodes pooled); ``styles`` gives a run its legend label and colour."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from cortexmt.catalogue import BENCHMARKS
from cortexmt.leaderboard import (
    _BENCHMARK_TITLES,
    Submission,
    _agent_label,
    _episode_scores,
)
from cortexmt.metrics import (
    PROFILE_TAUS,
    mean_and_standard_error,
    performance_profiles,
    score_matrix,
    task_groups,
)

_DPI = 110


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(figure, path: Path) -> None:
    from cortexmt.atomic import write_atomically

    write_atomically(path, lambda temporary: figure.savefig(temporary, dpi=_DPI, format="png"))
    _pyplot().close(figure)


def _legend_label(s: Submission) -> str:
    return f"{_agent_label(s)}: {s.run}"


#: A run's legend label and colour, by its path.
Styles = dict[Path, tuple[str, tuple]]
GREY = (0.6, 0.6, 0.6)


def palette() -> list[tuple]:
    """tab10 without its grey (the references' colour): entry ``color`` indexes it."""
    return [c for c in _pyplot().get_cmap("tab10").colors if len(set(c)) > 1]


def _demo_points(entries: Iterable[Submission]) -> dict[str, list[tuple[int, float]]]:
    """(demos, few-shot mean) points of the test runs, by agent and method."""
    points: dict[str, dict[int, float]] = {}
    for s in entries:
        adaptation = s.data.get("adaptation")
        if adaptation and s.data["split"] == "test":
            key = f"{_agent_label(s)} {adaptation['method']}"
            points.setdefault(key, {})[adaptation["demos"]] = s.data["aggregates"]["few_shot_mean"]
    return {k: sorted(v.items()) for k, v in points.items()}


def has_sweep(entries: Iterable[Submission]) -> bool:
    """The demos chart is drawn once some method was run at two demo counts or more."""
    return any(len(points) >= 2 for points in _demo_points(entries).values())


def _colors(*row_sets: Sequence[Submission]) -> dict[str, tuple]:
    """One colour per agent, the same in every panel and picture; privileged agents (the
    reference rows) in grey."""
    plt = _pyplot()
    rows = [s for row_set in row_sets for s in row_set]
    privileged = {s.data["agent"] for s in rows if s.data["privileged"]}
    entries = sorted({s.data["agent"] for s in rows} - privileged)
    palette = plt.get_cmap("tab10").colors
    palette = [c for c in palette if len(set(c)) > 1]  # tab10's own grey is the references'
    colors = {agent: palette[i % len(palette)] for i, agent in enumerate(entries)}
    return colors | dict.fromkeys(sorted(privileged), (0.6, 0.6, 0.6))


def render_demos_chart(entries: Iterable[Submission], path: Path) -> None:
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(5, 3.5))
    for label, points in _demo_points(entries).items():  # a method at one count: a dot
        demos, means = zip(*points, strict=True)
        axis.plot(demos, means, "o-", label=label)
    axis.set_xscale("log")
    axis.set_xticks([1, 2, 5, 10, 25], ["1", "2", "5", "10", "25"])
    axis.set(xlabel="demonstrations per unseen task", ylabel="few-shot mean (0-100)", ylim=(0, 100))
    axis.legend(fontsize=7)
    figure.tight_layout()
    _save(figure, path)


def _style(s: Submission, colors, styles: Styles | None) -> tuple[str, tuple]:
    if styles and s.path in styles:
        return styles[s.path]
    return _legend_label(s), colors.get(s.path) or colors[s.data["agent"]]


def _task_bars(
    axis, rows: Sequence[Submission], names: list[str], colors, title: str, styles=None
) -> None:
    """Grouped bars: each task's mean over episodes, error bars its standard error;
    ``colors`` by agent, or by results file (its path) where several runs of one agent
    are compared."""
    width = 0.8 / len(rows)
    for k, s in enumerate(rows):
        scores = _episode_scores(s, names)
        per_task = [mean_and_standard_error({n: scores[n]}) for n in names]
        means = [mean for mean, _ in per_task]
        errors = [error or 0.0 for _, error in per_task]  # None: one episode, no bar
        label, color = _style(s, colors, styles)
        axis.bar(
            np.arange(len(names)) - 0.4 + (k + 0.5) * width,
            means,
            width,
            yerr=errors,
            capsize=2,
            error_kw={"elinewidth": 0.8, "capthick": 0.8},
            color=color,
            label=label,
        )
    short = [n.split("-", 1)[1] for n in names]  # the panel names the benchmark
    axis.set_xticks(np.arange(len(names)), short, rotation=30, ha="right", fontsize=8)
    axis.set_xlim(-0.55, len(names) - 0.45)
    axis.set_ylim(0, 105)
    axis.set_title(title, fontsize=10)
    axis.grid(axis="y", alpha=0.3)
    axis.set_axisbelow(True)


def render_chart(
    known: Sequence[Submission],
    few_shot: Sequence[Submission],
    path: Path,
    per_run: bool = False,
    styles: Styles | None = None,
    chosen: tuple[str, str] = ("best run of each agent", "best few-shot run of each agent"),
) -> None:
    """Per-task scores of the headline runs: the known tasks one panel per benchmark, the
    unseen tasks in a panel of their own, each set with its runs' legend. ``per_run``: any
    results files (``cortexmt-viz bars``), a colour for each file rather than each agent."""
    plt = _pyplot()
    colors = _colors(known, few_shot)
    if per_run:
        palette = plt.get_cmap("tab10").colors
        runs = dict.fromkeys(s.path for s in [*known, *few_shot])
        colors |= {run: palette[i % len(palette)] for i, run in enumerate(runs)}
    chosen = ("results files",) * 2 if per_run else chosen
    sections = [rows for rows in (known, few_shot) if rows]
    figure = plt.figure(figsize=(15, 4.6 * len(sections)), layout="constrained")
    subfigures = np.atleast_1d(figure.subfigures(len(sections), 1))
    subfigure = iter(subfigures)
    if known:
        panel = next(subfigure)
        groups = task_groups()
        counts = [len(groups[b]) for b in BENCHMARKS]
        axes = panel.subplots(1, len(BENCHMARKS), sharey=True, width_ratios=counts)
        for axis, benchmark in zip(axes, BENCHMARKS, strict=True):
            title = f"{_BENCHMARK_TITLES[benchmark]}, known tasks"
            _task_bars(axis, known, groups[benchmark], colors, title, styles)
        axes[0].set_ylabel("score (0-100), mean ± s.e.")
        _legend(panel, axes[0], f"known tasks: {chosen[0]}")
    if few_shot:
        panel = next(subfigure)
        axis = panel.subplots()
        names = task_groups()["few_shot_mean"]
        _task_bars(axis, few_shot, names, colors, "MetaWorld, unseen tasks (few-shot)", styles)
        axis.set_ylabel("score (0-100), mean ± s.e.")
        _legend(panel, axis, f"unseen tasks: {chosen[1]}")
    _save(figure, path)


def _legend(panel, axis, title: str) -> None:
    handles, labels = axis.get_legend_handles_labels()
    panel.legend(
        handles,
        labels,
        loc="outside upper center",
        ncols=min(2, len(labels)),
        fontsize=8,
        title=title,
        title_fontsize=9,
        frameon=False,
    )


def render_profile_chart(
    known: Sequence[Submission],
    few_shot: Sequence[Submission],
    path: Path,
    styles: Styles | None = None,
) -> None:
    """rliable performance profiles (score distributions with 95 % bands) of the headline
    runs, on the known tasks and on the unseen ones."""
    from rliable import plot_utils

    plt = _pyplot()
    colors = _colors(known, few_shot)
    sections = [
        (rows, key, title)
        for rows, key, title in (
            (known, "tasks_avg", "Known tasks (12)"),
            (few_shot, "few_shot_mean", "Unseen tasks (15, few-shot)"),
        )
        if rows
    ]
    figure, axes = plt.subplots(
        1, len(sections), figsize=(6.5 * len(sections), 5.2), layout="constrained", squeeze=False
    )
    for axis, (rows, key, title) in zip(axes[0], sections, strict=True):
        names = task_groups()[key]
        labels = {s.path: _style(s, colors, styles) for s in rows}
        matrices = {labels[s.path][0]: score_matrix(_episode_scores(s, names)) for s in rows}
        profiles, bands = performance_profiles(matrices)
        plot_utils.plot_performance_profiles(
            profiles,
            PROFILE_TAUS,
            performance_profile_cis=bands,
            ax=axis,
            colors=dict(labels.values()),
            xlabel=r"score threshold $\tau$ (0-100)",
            ylabel=r"fraction of episodes with score $> \tau$",
            xticks=[0, 25, 50, 75, 100],
            labelsize="medium",
            ticklabelsize="small",
        )
        axis.set_title(title, fontsize=10)
        axis.legend(
            fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncols=1, frameon=False
        )
    _save(figure, path)


def render_entry_charts(
    known: Sequence, unseen: Sequence, per_task_path: Path, profile_path: Path
) -> None:
    """The leaderboard's two charts of its headline rows (``EntryRow``: the entry with its
    pooled run): each entry in its manifest's colour, references in grey."""
    colors = palette()
    styles: Styles = {
        row.pooled.path: (
            f"{row.entry.name}{' †' if row.privileged else ''}"
            + (f" ({len(row.runs)} seeds)" if len(row.runs) > 1 else ""),
            GREY if row.privileged else colors[row.entry.color % len(colors)],
        )
        for row in [*known, *unseen]
    }
    rows = [r.pooled for r in known], [r.pooled for r in unseen]
    if not any(rows):
        return
    chosen = ("headline entries and references",) * 2
    render_chart(*rows, per_task_path, styles=styles, chosen=chosen)
    render_profile_chart(*rows, profile_path, styles=styles)
