"""Adapter-policy training throughput: frame sharing vs encoding three frames per sample.

Same policy (the reference ``c-middle-c-top`` preset on the cpu-scale encoder), same
batches (runs of ``--chunk`` consecutive samples), one run, alternating step by step
so that other load on the machine falls on all alike: the shared path encodes each
distinct frame of a batch once, the stacked path encodes the three frames of every sample,
and the cached path (warm-up epochs, presets without middle adapters) reads encoder
outputs computed once. Then full steps (middle adapters training) with the adapters in the
last k blocks only, the frozen blocks before them read from a cached prefix, against k.
Prints training samples/s of each, the ratios, and peak memory.

    python benchmarks/train.py [--batch 64] [--chunk 16] [--steps 6] [--adapted-blocks 12 8 4 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

from cortexmt.catalogue import known_task_names
from cortexmt.datasets import DemoWindows
from cortexmt.policies.adapters.configuration_adapters import AdaptersTrainConfig
from cortexmt.policies.adapters.training_adapters import build_policy, embedding_rows
from cortexmt.policies.encoders import make_encoder
from cortexmt.policies.imitation.batches import ChunkSampler
from cortexmt.policies.imitation.features import encode_frames_once, encode_prefix_once
from cortexmt.policies.imitation.objective import imitation_step
from cortexmt.provenance import git_commit
from cortexmt.runfolder import peak_rss_gb


def shared_forward(policy, data, index, rows, cache=None):
    """Training's forward: each distinct frame of the batch encoded once (or read from cache)."""
    e = policy.task_embedding(torch.from_numpy(rows[data.task_positions[index]]))
    return policy.act_on_samples(data, index, e, cache)


def stacked_forward(policy, data, index, rows):
    """The same actions encoding three frames per sample (the baseline frame sharing beats)."""
    frames = torch.from_numpy(data.frames[data.windows[index]])
    e = policy.task_embedding(torch.from_numpy(rows[data.task_positions[index]]))
    return policy(frames, torch.from_numpy(data.proprio[index]).float(), e)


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


def interleaved_samples_per_second(runs, data, batches, rows) -> list[float]:
    """Samples/s of each ``(policy, forward)``, alternating them batch by batch so that load
    from other processes on a shared machine falls on all alike (ratios are what is reported).
    ``batches``: one list for all runs, or a list per run (e.g. of other chunk lengths)."""
    per_run = batches if isinstance(batches[0], list) else [batches] * len(runs)
    optimisers = [
        torch.optim.Adam([p for p in policy.parameters() if p.requires_grad], lr=1e-4)
        for policy, _ in runs
    ]
    for (policy, forward), optimiser, own in zip(runs, optimisers, per_run, strict=True):
        policy.train()  # and a warm-up step
        training_step(policy, optimiser, data, forward, own[0], rows)
    seconds = [0.0] * len(runs)
    for step in range(1, len(per_run[0])):
        for i, ((policy, forward), optimiser) in enumerate(zip(runs, optimisers, strict=True)):
            seconds[i] += training_step(policy, optimiser, data, forward, per_run[i][step], rows)
    return [sum(len(b) for b in own[1:]) / s for own, s in zip(per_run, seconds, strict=True)]


def full_steps_by_adapted_blocks(data, batches, rows, encoder, adapted, chunks) -> None:
    """Full steps (middle adapters training) with adapters in the last k blocks, the blocks
    before read from the cached prefix: samples/s against k (and against the chunk length,
    which sets how many distinct frames go through the adapted blocks), one interleaved run."""
    runs, sizes, labels, run_batches = [], [], [], []
    for k in adapted:
        preset = "c-middle-c-top" if k == encoder.config.depth else f"c-middle-c-top-last{k}"
        config = AdaptersTrainConfig(tasks=known_task_names(), preset=preset)
        policy = build_policy(config, encoder)
        prefix = None
        if policy.first_adapted:
            prefix = encode_prefix_once(encoder, data.frames, policy.first_adapted, progress=False)
            sizes.append(prefix[0].numel() * prefix.element_size())

        def forward(policy, data, index, rows, prefix=prefix):
            e = policy.task_embedding(torch.from_numpy(rows[data.task_positions[index]]))
            return policy.act_on_samples(data, index, e, prefix=prefix)

        for chunk in chunks:
            runs.append((policy, forward))
            labels.append((k, chunk))
            run_batches.append(batches[chunk])
    rates = interleaved_samples_per_second(runs, data, run_batches, rows)
    print(
        "\n| middle adapters in the last k blocks | chunk | full-step samples/s | cost vs first |"
    )
    print("|---|---|---|---|")
    for (k, chunk), rate in zip(labels, rates, strict=True):
        print(f"| {k} | {chunk} | {rate:.1f} | {rates[0] / rate:.2f} |")
    if sizes:
        print(
            f"cached prefix: {sizes[0] / 1024:.1f} KiB per frame in fp32 (half in fp16), "
            "whatever k (the tokens entering the first adapted block)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--chunk", type=int, default=16)
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument(
        "--adapted-blocks",
        type=int,
        nargs="*",
        default=[12, 8, 4, 2],
        help="full-step cost against k (the first is the reference; none: skip)",
    )
    parser.add_argument(
        "--full-step-chunks",
        type=int,
        nargs="*",
        default=None,
        help="chunk lengths of the full steps against k (default: --chunk)",
    )
    args = parser.parse_args()
    tasks = known_task_names()
    config = AdaptersTrainConfig(tasks=tasks, batch_size=args.batch, chunk=args.chunk)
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

    forwards = (shared_forward, stacked_forward, cached_forward)
    runs = [(policy, forward) for forward in forwards]
    shared, stacked, cached = interleaved_samples_per_second(runs, data, batches, rows)
    peak_gb = peak_rss_gb()
    print("| forward | samples/s |\n|---|---|")
    print(f"| shared frames | {shared:.1f} |\n| 3 frames per sample | {stacked:.1f} |")
    print(f"| cached encoder outputs (warm-up) | {cached:.1f} |")
    print(f"\nshared / stacked: {shared / stacked:.2f}x; cached / shared: {cached / shared:.1f}x")
    if args.adapted_blocks:
        chunks = args.full_step_chunks or [args.chunk]
        by_chunk = {}
        for chunk in chunks:
            chunk_sampler = ChunkSampler(data.windows, chunk)
            chunk_generator = np.random.default_rng(0)
            by_chunk[chunk] = [
                chunk_sampler.batch(args.batch, chunk_generator) for _ in range(args.steps + 1)
            ]
        full_steps_by_adapted_blocks(
            data, by_chunk, rows, policy.encoder, args.adapted_blocks, chunks
        )
        peak_gb = peak_rss_gb()
    print(f"peak memory {peak_gb:.2f} GB")


if __name__ == "__main__":
    main()
