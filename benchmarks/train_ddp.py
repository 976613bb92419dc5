"""Data-parallel training throughput: 2 processes (``torchrun``, gloo) against 1.

The cached-feature path (warm-up epochs, presets without middle adapters): the reference
``c-middle-c-top-last4`` preset on the shipped cpu-scale encoder, its outputs on synthetic
96 px demos of the 12 known tasks computed once (in a feature store shared by the runs),
i.i.d. batches of ``--batch`` samples, the global batch in every configuration. Runs one
process at 1 thread, one at 2 threads and 2 processes at 1 thread each, one after the
other, and prints training samples/s of each (epochs after the first, which builds DDP
and reads the cache) and the ratios.

    python benchmarks/train_ddp.py [--batch 64] [--steps 100]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from cortexmt.provenance import git_commit


def worker(args: argparse.Namespace) -> None:
    """One configuration's samples/s, printed as JSON by rank 0."""
    from train import synthetic_demos

    from cortexmt.catalogue import known_task_names
    from cortexmt.datasets import DemoWindows
    from cortexmt.policies.adapters.configuration_adapters import AdaptersTrainConfig
    from cortexmt.policies.adapters.training_adapters import AdaptersTrainer
    from cortexmt.policies.imitation import distributed

    runtime = distributed.start("cpu")
    tasks = known_task_names()
    config = AdaptersTrainConfig(
        preset="c-middle-c-top-last4",
        tasks=tasks,
        batch_size=args.batch,
        steps_per_epoch=args.steps,
        warmup_epochs=args.epochs,
        epochs=args.epochs,
    )
    data = DemoWindows.from_episodes(synthetic_demos(tasks, episodes=2, steps=100))
    store = Path(args.store)
    trainer = AdaptersTrainer(config, data, store / "work", feature_store=store, runtime=runtime)
    trainer.train_epoch(progress=False)  # builds DDP, reads (or computes) the cache
    runtime.wait_for_main()
    start = time.perf_counter()
    for _ in range(args.epochs - 1):
        trainer.train_epoch(progress=False)
    seconds = time.perf_counter() - start
    if runtime.is_main:
        samples = (args.epochs - 1) * args.steps * args.batch
        threads = torch.get_num_threads()
        result = {"processes": runtime.world_size, "threads": threads, "rate": samples / seconds}
        print(json.dumps(result), flush=True)
    distributed.stop(runtime)


def run(command: list[str], threads: int) -> dict:
    environment = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    done = subprocess.run(command, env=environment, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=100, help="steps per timed epoch")
    parser.add_argument("--epochs", type=int, default=3, help="the first is not timed")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--store", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker(args)
    me = [str(Path(__file__).resolve()), "--worker", "--batch", str(args.batch)]
    me += ["--steps", str(args.steps), "--epochs", str(args.epochs)]
    with tempfile.TemporaryDirectory() as store:
        me += ["--store", store]
        one = [sys.executable, *me]
        two = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
        two += ["--nproc-per-node", "2", *me]
        run(one, 1)  # computes the feature store the timed runs read
        rates = [run(one, 1), run(one, 2), run(two, 1)]
    print(
        f"# DDP training throughput; commit {git_commit()[:10]}, torch {torch.__version__}, "
        f"{len(os.sched_getaffinity(0))} cores"
    )
    print(
        f"command: `python {' '.join(sys.argv)}`; cached encoder outputs, i.i.d. global "
        f"batches of {args.batch}, {args.epochs - 1} timed epochs of {args.steps} steps\n"
    )
    print("| processes x threads | samples/s |\n|---|---|")
    for rate in rates:
        print(f"| {rate['processes']} x {rate['threads']} | {rate['rate']:.0f} |")
    base, two_threads, ddp = (rate["rate"] for rate in rates)
    print(
        f"\n2 processes / 1 process at 1 thread: {ddp / base:.2f}x; "
        f"2 processes / 1 process at 2 threads: {ddp / two_threads:.2f}x"
    )


if __name__ == "__main__":
    main()
