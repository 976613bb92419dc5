"""What a full Table 1 at the paper's scale would cost, from costs measured here in one run.

Measured on this machine: VC-1-sized ViT-B/16 at 224 px, forward (what an agent pays per
env step: it encodes the newest frame) and forward+backward (what a training step through
the adapters pays per distinct frame), and pixel env steps at 224 px cropped from 256 for
one task per benchmark. Counted from the catalogue: every known task's horizon. Given as
options (the paper's protocol, this project's datasets): episodes, epochs, training
windows, models and runs. GPU-hours are the encoder's work divided by a GPU throughput that
was NOT measured here (no GPU was lent): the table gives them for a range of rates, and the
env steps stay on CPU cores whatever the GPU.

    python benchmarks/paper_budget.py [--steps 40] [--batch 8]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from encoder import images_per_second  # noqa: E402  (the encoder benchmark's own timer)

import cortexmt  # noqa: E402,F401  (registers the envs)
from cortexmt.catalogue import CATALOGUE  # noqa: E402
from cortexmt.policies.encoders import make_encoder  # noqa: E402
from cortexmt.provenance import git_commit  # noqa: E402

PAPER_SCALE = {"image_size": 224, "render_size": 256}
ONE_PER_BENCHMARK = ("adroit-relocate", "dmc-walker-walk", "metaworld-assembly")


def pixel_steps_per_second(task: str, steps: int) -> float:
    env = gym.make(CATALOGUE.get(task).env_id, **PAPER_SCALE)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps + 3, 30)).astype(np.float32)
    for action in actions[:3]:  # the first frames allocate GL buffers
        env.step(action)
    start = time.perf_counter()
    for action in actions[3:]:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40, help="env steps timed per task")
    parser.add_argument("--batch", type=int, default=8, help="encoder batch timed")
    parser.add_argument("--episodes", type=int, default=100, help="test episodes per task")
    parser.add_argument("--test-runs", type=int, default=20, help="(a)-(f) runs + (g), (h)")
    parser.add_argument("--models", type=int, default=14, help="trained: a,b,d,f x3 + c,e")
    parser.add_argument("--full-step-models", type=int, default=10, help="c-f: frames encoded")
    parser.add_argument("--epochs", type=int, default=50, help="the paper's")
    parser.add_argument("--windows", type=int, default=132_500, help="this project's datasets")
    parser.add_argument("--frames-per-sample", type=float, default=1.25, help="chunk 8 shares")
    args = parser.parse_args()
    print(
        f"# paper-scale budget; commit {git_commit()[:10]}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {len(os.sched_getaffinity(0))} cores, fp32"
    )
    print(f"command: `python {' '.join(sys.argv)}`\n")
    vit = make_encoder("vc1-vitb", pretrained=False)
    forward = images_per_second(vit, args.batch, 2, backward=False)
    backward = images_per_second(vit, args.batch, 1, backward=True)
    env_rates = {task: pixel_steps_per_second(task, args.steps) for task in ONE_PER_BENCHMARK}
    print("| measured here | per second |\n|---|---|")
    print(f"| ViT-B/16 224 px forward, batch {args.batch} | {forward:.2f} images |")
    print(f"| ViT-B/16 224 px forward+backward, batch {args.batch} | {backward:.2f} images |")
    for task, rate in env_rates.items():
        print(f"| {task} pixel steps, 224 px from 256 | {rate:.1f} steps |")

    known = CATALOGUE.select("known")
    rate_of = {CATALOGUE.get(task).benchmark: rate for task, rate in env_rates.items()}
    env_seconds = sum(args.episodes * spec.horizon / rate_of[spec.benchmark] for spec in known)
    steps = args.episodes * sum(spec.horizon for spec in known)
    frames_trained = args.epochs * args.windows * args.frames_per_sample
    eval_images = steps * (args.test_runs + args.models)  # + one validation run per model
    train_images = frames_trained * args.full_step_models
    cached_images = args.windows * (args.models - args.full_step_models)  # rows (a), (b)
    print(f"\none test run: {steps:,} agent steps ({args.episodes} episodes x 12 known tasks)")
    encoder_hours, env_hours = steps / forward / 3600, env_seconds / 3600
    print(
        f"- on this machine: env {env_hours:.1f} h + encoder {encoder_hours:.1f} h"
        f" = {env_hours + encoder_hours:.1f} h"
    )
    total_env = env_seconds * (args.test_runs + args.models) / 3600
    print(
        f"\nTable 1: {args.test_runs} test runs + {args.models} validation runs, {args.models} "
        f"trained models ({args.full_step_models} with frames through the ViT, "
        f"{args.epochs} epochs of {args.windows:,} windows)"
    )
    print(f"- env stepping: {total_env:,.0f} CPU-core-hours at the rates above")
    print(
        f"- encoder work: {eval_images / 1e6:.1f} M forward images (evaluation), "
        f"{train_images / 1e6:.1f} M forward+backward (training), {cached_images / 1e6:.2f} M "
        "forward (cached rows)"
    )
    cpu_hours = (eval_images + cached_images) / forward / 3600 + train_images / backward / 3600
    print(f"- encoder on this 2-core machine: {cpu_hours:,.0f} hours")
    print("\n| assumed GPU forward+backward images/s (forward 3x that) | GPU-hours |\n|---|---|")
    for rate in (250, 500, 1000, 2000):
        hours = (train_images / rate + (eval_images + cached_images) / (3 * rate)) / 3600
        print(f"| {rate} | {hours:,.0f} |")
    cpus = total_env / 24
    print(
        f"\nTo finish the env stepping in one day: {cpus:,.0f} CPU cores "
        "(each runs one env process; rendering is on the CPU under osmesa, on the GPU under egl)."
    )


if __name__ == "__main__":
    main()
