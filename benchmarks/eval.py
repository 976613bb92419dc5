"""Evaluation throughput: episodes per hour of a model-free and a model pixel agent.

Runs ``random-pixels`` (uniform actions, no model, but rendered like any visual agent) and
``adapters`` (the shipped checkpoint, ``policies/weights/adapters-cpu.safetensors``: the
frozen ViT and the adapter policy on every step) on the same episodes, with each
``--workers`` count, in one run. Prints episodes/hour per agent and worker count, the
adapters / random-pixels ratio (what the model costs on top of simulation and
rendering) and, with two worker counts, the scaling. Episodes are full length (the
task's own horizon); keep ``--episodes`` small for a short run.

    python benchmarks/eval.py [--tasks metaworld-assembly dmc-walker-walk] [--episodes 2]
        [--workers 1 2] [--checkpoint policies/weights/adapters-cpu.safetensors]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

from cortexmt.evaluation import EvalConfig, evaluate
from cortexmt.provenance import git_commit

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "policies" / "weights" / "adapters-cpu.safetensors"


def episodes_per_hour(
    agent: str, checkpoint: str | None, tasks: tuple[str, ...], episodes: int, workers: int
) -> float:
    config = EvalConfig(
        agent=agent,
        tasks=tasks,
        split="val",
        episodes=episodes,
        checkpoint=checkpoint,
        workers=workers,
        batch_size=max(1, episodes // 2),
    )
    with tempfile.TemporaryDirectory() as scratch:
        start = time.perf_counter()
        evaluate(config, os.path.join(scratch, "r.json"), progress=False)
        elapsed = time.perf_counter() - start
    return len(tasks) * episodes * 3600 / elapsed


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["metaworld-assembly", "dmc-walker-walk"])
    parser.add_argument("--episodes", type=int, default=2, help="episodes per task")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED, help="the adapters agent's")
    args = parser.parse_args()
    tasks = tuple(args.tasks)
    checkpoint = args.checkpoint.resolve()
    try:
        shown = checkpoint.relative_to(ROOT)
    except ValueError:
        shown = checkpoint
    print(
        f"# evaluation throughput, random-pixels and adapters; commit {git_commit()[:10]}, "
        f"{len(os.sched_getaffinity(0))} cores, OMP_NUM_THREADS="
        f"{os.environ.get('OMP_NUM_THREADS', 'unset')}, tasks {', '.join(tasks)}, "
        f"{args.episodes} episodes each (val seeds)"
    )
    print(f"adapters checkpoint: {shown} (sha256 {sha256(checkpoint)[:8]})")
    print(f"command: `python {' '.join(sys.argv)}`\n", flush=True)
    agents = {"random-pixels": None, "adapters": str(checkpoint)}
    rate = {
        (agent, workers): episodes_per_hour(agent, path, tasks, args.episodes, workers)
        for workers in args.workers
        for agent, path in agents.items()
    }
    print("| agent | workers | episodes/hour |\n|---|---|---|")
    for (agent, workers), value in rate.items():
        print(f"| {agent} | {workers} | {value:.0f} |")
    print()
    for workers in args.workers:
        ratio = rate["adapters", workers] / rate["random-pixels", workers]
        print(f"adapters / random-pixels, {workers} worker(s): {ratio:.2f}x")
    if len(args.workers) > 1:
        low, high = min(args.workers), max(args.workers)
        for agent in agents:
            scaling = rate[agent, high] / rate[agent, low]
            print(f"{agent}, {high} workers / {low}: {scaling:.2f}x")


if __name__ == "__main__":
    main()
