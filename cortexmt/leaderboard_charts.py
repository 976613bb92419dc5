"""The leaderboard's pictures: per-task scores of every run, and few-shot means against the
number of demos, drawn from the checked submissions."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from cortexmt.catalogue import CATALOGUE
from cortexmt.leaderboard import Submission, _agent_label, _demo_points


def render_demos_chart(entries: Iterable[Submission], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cortexmt.atomic import write_atomically

    figure, axis = plt.subplots(figsize=(5, 3.5))
    for label, points in _demo_points(entries).items():  # a method at one count: a dot
        demos, means = zip(*points, strict=True)
        axis.plot(demos, means, "o-", label=label)
    axis.set_xscale("log")
    axis.set_xticks([1, 2, 5, 10, 25], ["1", "2", "5", "10", "25"])
    axis.set(xlabel="demonstrations per unseen task", ylabel="few-shot mean (0-100)", ylim=(0, 100))
    axis.legend(fontsize=7)
    figure.tight_layout()
    write_atomically(path, lambda temporary: figure.savefig(temporary, dpi=110, format="png"))
    plt.close(figure)


def render_chart(entries: Iterable[Submission], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cortexmt.atomic import write_atomically

    entries = list(entries)
    names = [s.name for s in CATALOGUE if any(s.name in e.data["tasks"] for e in entries)]
    figure, axis = plt.subplots(figsize=(max(8, 0.45 * len(names) * max(1, len(entries))), 4))
    width = 0.8 / max(1, len(entries))
    for k, entry in enumerate(entries):
        values = [entry.data["tasks"].get(n, {}).get("mean", np.nan) for n in names]
        axis.bar(
            np.arange(len(names)) + k * width,
            values,
            width,
            label=f"{_agent_label(entry)} ({entry.run})",
        )
    axis.set_xticks(
        np.arange(len(names)) + 0.4 - width / 2, names, rotation=70, ha="right", fontsize=7
    )
    axis.set_ylabel("score (0-100)")
    axis.set_ylim(0, 105)
    if entries:
        axis.legend(fontsize=7)
    figure.tight_layout()
    write_atomically(path, lambda temporary: figure.savefig(temporary, dpi=110, format="png"))
    plt.close(figure)
