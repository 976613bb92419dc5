"""Adapter-policy training throughput: frame sharing vs encoding three frames per sample.

Same policy (the reference ``c-middle-c-top`` preset on the cpu-scale encoder), same
batches (runs of ``--chunk`` consecutive samples), one run, alternating step by step
so that other load on the machine falls on all alike: the shared path encodes each
distinct frame of a batch once, the stacked path encodes the three frames of every sample,
and the cached path (warm-up epochs, presets without middle adapters) reads encoder
outputs computed once. Prints training samples/s of each, the ratios, and peak memory.

    python benchmarks/train.py [--batch 64] [--chunk 16] [--steps 6]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time

import numpy as np
import torch

from cortexmt.catalogue import CATALOGUE
from cortexmt.datasets import DemoWindows
from cortexmt.policies.adapters.modeling_adapters import imitation_step
from cortexmt.policies.adapters.training import (
    ChunkSampler,
    TrainConfig,
    build_policy,
    embedding_rows,
    encode_frames_once,
    shared_forward,
    stacked_forward,
)
from cortexmt.policies.encoders import make_encoder
from cortexmt.provenance import git_commit


def synthetic_demos(tasks, episodes=2, steps=200, size=96):
    rng = np.random.default_rng(0)
    return {
        task: [
            {
                "frames": rng.integers(0, 256, (steps + 1, size, size, 3), dtype=np.uint8),
                "proprio": np.zeros((steps + 1, 30), np.float32),
                "actions": rng.uniform(-1, 1, (steps, 30)).astype(np.float32),
            }
            for _ in range(episodes)
        ]
        for task in tasks
    }


def training_step(policy, optimiser, data, forward, index, rows) -> float:
    """One optimiser step; returns its wall time."""
    start = time.perf_counter()
    imitation_step(optimiser, forward(policy, data, index, rows), data, index)
    return time.perf_counter() - start


def interleaved_samples_per_second(policy, data, forwards, batches, rows) -> list[float]:
    """Samples/s of each forward, alternating them batch by batch so that load from other
    processes on a shared machine falls on both alike (the ratio is what is reported)."""
    optimiser = torch.optim.Adam([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
    policy.train()
    for forward in forwards:  # warm-up
        training_step(policy, optimiser, data, forward, batches[0], rows)
    seconds = [0.0] * len(forwards)
    for index in batches[1:]:
        for i, forward in enumerate(forwards):
            seconds[i] += training_step(policy, optimiser, data, forward, index, rows)
    samples = sum(len(b) for b in batches[1:])
    return [samples / s for s in seconds]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--chunk", type=int, default=16)
    parser.add_argument("--steps", type=int, default=6)
    args = parser.parse_args()
    tasks = tuple(s.name for s in CATALOGUE.select("known"))
    config = TrainConfig(tasks=tasks, batch_size=args.batch, chunk=args.chunk)
    data = DemoWindows.from_episodes(synthetic_demos(tasks))
    rows = embedding_rows(tasks)
    sampler = ChunkSampler(data.windows, args.chunk)
    generator = np.random.default_rng(0)
    batches = [sampler.batch(args.batch, generator) for _ in range(args.steps + 1)]
    distinct = np.mean([len(np.unique(data.windows[b])) for b in batches])
    print(
        f"# adapter training throughput; commit {git_commit()[:10]}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {len(os.sched_getaffinity(0))} cores"
    )
    print(
        f"command: `python {' '.join(sys.argv)}`; batch {args.batch} = runs of {args.chunk} "
        f"consecutive samples; {distinct:.0f} distinct frames per batch vs {3 * args.batch}\n"
    )
    policy = build_policy(config, make_encoder("mae-tiny-cortexmt", pretrained=False))
    cache = encode_frames_once(policy.encoder, data.frames, progress=False)

    def cached_forward(policy, data, index, rows):
        return shared_forward(policy, data, index, rows, cache)

    shared, stacked, cached = interleaved_samples_per_second(
        policy, data, (shared_forward, stacked_forward, cached_forward), batches, rows
    )
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print("| forward | samples/s |\n|---|---|")
    print(f"| shared frames | {shared:.1f} |\n| 3 frames per sample | {stacked:.1f} |")
    print(f"| cached encoder outputs (warm-up) | {cached:.1f} |")
    print(f"\nshared / stacked: {shared / stacked:.2f}x; cached / shared: {cached / shared:.1f}x")
    print(f"peak memory {peak_gb:.2f} GB")


if __name__ == "__main__":
    main()
