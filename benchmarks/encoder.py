"""Encoder throughput: images/s at the cpu scale (forward, forward+backward) and the paper
scale (forward), in one run.

Forward+backward is what training the adapters costs: the encoder's weights are frozen, but
gradients flow through every block to the adapters between them, so a parameter-free
backward still traverses the whole network (measured here with a requires-grad input).

    python benchmarks/encoder.py [--batch 32] [--paper-batch 8] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import torch

from cortexmt.policies.encoders import make_encoder
from cortexmt.provenance import git_commit


def images_per_second(encoder, batch: int, repeats: int, backward: bool) -> float:
    size = encoder.config.image_size
    images = torch.randn(batch, 3, size, size)

    def run():
        if backward:
            inputs = images.clone().requires_grad_(True)
            encoder(inputs).patches.sum().backward()
        else:
            with torch.no_grad():
                encoder(images)

    run()  # warm-up: allocator, oneDNN kernels
    start = time.perf_counter()
    for _ in range(repeats):
        run()
    return batch * repeats / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=32, help="cpu-scale batch")
    parser.add_argument("--paper-batch", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(
        f"# encoder throughput; commit {git_commit()[:10]}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {len(os.sched_getaffinity(0))} cores, fp32"
    )
    print(f"command: `python {' '.join(sys.argv)}`\n")
    cpu = make_encoder("mae-tiny-cortexmt", pretrained=False)
    paper = make_encoder("vc1-vitb", pretrained=False)
    rows = [
        (
            "mae-tiny-cortexmt 96 px (cpu)",
            "forward",
            args.batch,
            images_per_second(cpu, args.batch, args.repeats, backward=False),
        ),
        (
            "mae-tiny-cortexmt 96 px (cpu)",
            "forward+backward",
            args.batch,
            images_per_second(cpu, args.batch, args.repeats, backward=True),
        ),
        (
            "vc1-vitb 224 px (paper)",
            "forward",
            args.paper_batch,
            images_per_second(paper, args.paper_batch, max(1, args.repeats // 2), backward=False),
        ),
    ]
    print("| encoder | pass | batch | images/s |\n|---|---|---|---|")
    for name, kind, batch, rate in rows:
        print(f"| {name} | {kind} | {batch} | {rate:.1f} |")
    print(f"\ncpu scale forward / paper scale forward: {rows[0][3] / rows[2][3]:.1f}x")


if __name__ == "__main__":
    main()
