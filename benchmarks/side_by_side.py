"""Two evaluations side by side on one machine: how many math threads each should take.

The Table 1 runner (``runs/table1/run.sh``) keeps two jobs running at once on the machine's
cores. Each ``cortexmt-eval`` defaults to every core for torch, so two of them hold twice
as many threads as there are cores. This plays one evaluation (agent, checkpoint, one task,
one lockstep batch on validation seeds) as separate ``cortexmt-eval`` processes, as the
runner does: alone at 1 and at all cores' threads, then two at once at 1 thread each and at
all cores' threads each. Prints each mode's wall seconds (the results files'
``wall_time_s``: playing only, start-up left out), the machine's throughput relative to two
runs at the default threads, and whether the runs at one thread count played the same
episodes (they must: the harness's episodes depend on the threads, not on what runs beside).

    MUJOCO_GL=osmesa python benchmarks/side_by_side.py [--task adroit-pen] [--episodes 10]
        [--agent adapters] [--checkpoint policies/weights/adapters-cpu.safetensors]

Absolute times on a shared machine are noise: compare the ratios of one run, on a machine
with nothing else running.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from cortexmt.provenance import git_commit
from cortexmt.workers import usable_cores


def play_at_once(arguments: list[str], threads: int, copies: int, scratch: Path) -> list[dict]:
    """Results of ``copies`` ``cortexmt-eval`` processes started together at ``threads``."""
    runs = []
    for copy in range(copies):
        out = scratch / f"t{threads}-x{copies}-{copy}.json"
        command = ["cortexmt-eval", *arguments, "--threads", str(threads), "--out", str(out)]
        with out.with_suffix(".log").open("w") as log:  # the child keeps its own copy
            runs.append((out, subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)))
    for out, process in runs:
        if process.wait() != 0:
            tail = out.with_suffix(".log").read_text()[-2000:]
            raise SystemExit(f"cortexmt-eval exited {process.returncode} ({out.name}):\n{tail}")
    return [json.loads(out.read_text()) for out, _ in runs]


def episodes_of(results: dict) -> dict:
    return {name: task["episodes"] for name, task in results["tasks"].items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="adapters")
    parser.add_argument("--checkpoint", default="policies/weights/adapters-cpu.safetensors")
    parser.add_argument("--task", default="adroit-pen")
    parser.add_argument("--episodes", type=int, default=10, help="one lockstep batch of them")
    args = parser.parse_args()
    cores = usable_cores()
    arguments = ["--agent", args.agent, "--checkpoint", args.checkpoint, "--tasks", args.task]
    arguments += ["--split", "val", "--episodes", str(args.episodes), "--workers", "1"]
    print(
        f"# two evaluations side by side; commit {git_commit()[:10]}, {cores} cores, "
        f"agent {args.agent} ({args.checkpoint}), {args.task}, {args.episodes} episodes "
        "(one batch, val seeds)"
    )
    print(f"command: `python {' '.join(sys.argv)}`\n", flush=True)
    modes = [(1, 1), (cores, 1), (1, 2), (cores, 2)]
    played = {}
    with tempfile.TemporaryDirectory() as scratch:
        for threads, copies in modes:
            played[threads, copies] = play_at_once(arguments, threads, copies, Path(scratch))
    # Episodes per wall second of the machine: the runs of a mode end when the slowest does.
    rate = {mode: mode[1] / max(r["wall_time_s"] for r in runs) for mode, runs in played.items()}
    default = rate[cores, 2]
    print(f"| runs at once | threads each | wall s of each | throughput / 2 at {cores} each |")
    print("|---|---|---|---|")
    for (threads, copies), runs in played.items():
        walls = ", ".join(f"{r['wall_time_s']:.1f}" for r in runs)
        print(f"| {copies} | {threads} | {walls} | {rate[threads, copies] / default:.2f}x |")
    for threads in sorted({1, cores}):
        runs = played[threads, 1] + played[threads, 2]
        same = all(episodes_of(r) == episodes_of(runs[0]) for r in runs)
        verdict = "yes" if same else "NO"
        print(f"\nat {threads} thread(s), alone and side by side the same episodes: {verdict}")


if __name__ == "__main__":
    main()
