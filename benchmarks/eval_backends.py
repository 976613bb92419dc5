"""Ray backend overhead: the same lockstep batches on the local worker pool and on Ray actors.

Plays one run (agent, tasks, episodes, batch size, one math thread per process) three ways,
one after the other in this process: on the local pool of ``--workers`` processes; on as
many Ray actors of a Ray instance started beforehand (``warm``: what a cluster user who ran
``ray start`` pays, the actors' start-up and the dispatch); and on Ray actors of a Ray
instance the run starts and stops itself (``cold``: ``ray.init`` included). Prints the wall
times, the ray / local ratios (the goal: at most 1.10 warm) and whether the three gave the
same episodes. Absolute times on a shared machine are noise; the ratios come from one run.

    python benchmarks/eval_backends.py [--agent random-pixels] [--episodes 4]
        [--tasks metaworld-assembly dmc-walker-walk] [--workers 2] [--batch-size 2]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

from cortexmt.evaluation import EvalConfig, evaluate
from cortexmt.provenance import git_commit
from cortexmt.ray_backend import OBJECT_STORE_BYTES


def timed(config: EvalConfig) -> tuple[float, dict]:
    """Wall seconds of one evaluation of ``config`` (results file in a scratch folder)."""
    with tempfile.TemporaryDirectory() as scratch:
        start = time.perf_counter()
        results = evaluate(config, Path(scratch) / "r.json", progress=False)
        return time.perf_counter() - start, results["tasks"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="random-pixels")
    parser.add_argument("--tasks", nargs="+", default=["metaworld-assembly", "dmc-walker-walk"])
    parser.add_argument("--episodes", type=int, default=4, help="episodes per task")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=2)
    args = parser.parse_args()
    import ray

    shared = dict(agent=args.agent, tasks=tuple(args.tasks), split="val", threads=1)
    shared.update(episodes=args.episodes, batch_size=args.batch_size, workers=args.workers)
    local, remote = EvalConfig(**shared), EvalConfig(**shared, backend="ray")
    print(
        f"# Ray backend vs local pool; commit {git_commit()[:10]}, ray {ray.__version__}, "
        f"{len(os.sched_getaffinity(0))} cores, agent {args.agent}, tasks "
        f"{', '.join(args.tasks)}, {args.episodes} episodes each (val seeds), batches of "
        f"{args.batch_size}, {args.workers} workers / actors, 1 thread each"
    )
    print(f"command: `python {' '.join(sys.argv)}`\n", flush=True)
    seconds, episodes = {}, {}
    seconds["local"], episodes["local"] = timed(local)
    seconds["ray, cold"], episodes["ray, cold"] = timed(remote)
    ray.init(
        include_dashboard=False,
        object_store_memory=OBJECT_STORE_BYTES,
        logging_level=logging.WARNING,
    )
    try:
        seconds["ray, warm"], episodes["ray, warm"] = timed(remote)
    finally:
        ray.shutdown()
    print("| backend | wall s | / local |\n|---|---|---|")
    for name, value in seconds.items():
        print(f"| {name} | {value:.1f} | {value / seconds['local']:.2f}x |")
    same = all(found == episodes["local"] for found in episodes.values())
    print(f"\nthe same episodes on all three: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
