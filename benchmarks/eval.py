"""Evaluation throughput for a pixel agent: episodes per hour with 1 and 2 workers.

Runs ``random-pixels`` (uniform actions, but rendered like any visual agent) on the same
episodes with ``--workers 1`` and ``--workers 2`` in one run and prints the ratio. On a
2-core machine the ideal is 2x; rendering and the agent share the cores.

    python benchmarks/eval.py [--tasks metaworld-assembly dmc-walker-walk] [--episodes 4]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

from cortexmt.evaluation import EvalConfig, evaluate
from cortexmt.provenance import git_commit


def episodes_per_hour(tasks: tuple[str, ...], episodes: int, workers: int) -> float:
    config = EvalConfig(
        agent="random-pixels",
        tasks=tasks,
        split="val",
        episodes=episodes,
        workers=workers,
        batch_size=max(1, episodes // 2),
    )
    with tempfile.TemporaryDirectory() as scratch:
        start = time.perf_counter()
        evaluate(config, os.path.join(scratch, "r.json"), progress=False)
        elapsed = time.perf_counter() - start
    return len(tasks) * episodes * 3600 / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["metaworld-assembly", "dmc-walker-walk"])
    parser.add_argument("--episodes", type=int, default=4, help="episodes per task")
    args = parser.parse_args()
    tasks = tuple(args.tasks)
    print(
        f"# pixel-agent evaluation throughput; commit {git_commit()[:10]}, "
        f"{len(os.sched_getaffinity(0))} cores, tasks {', '.join(tasks)}, "
        f"{args.episodes} episodes each"
    )
    print(f"command: `python {' '.join(sys.argv)}`\n")
    one = episodes_per_hour(tasks, args.episodes, workers=1)
    two = episodes_per_hour(tasks, args.episodes, workers=2)
    print("| workers | episodes/hour |\n|---|---|")
    print(f"| 1 | {one:.0f} |\n| 2 | {two:.0f} |\n\n2 workers / 1 worker: {two / one:.2f}x")


if __name__ == "__main__":
    main()
