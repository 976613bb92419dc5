"""How many te-search steps: held-out demonstration loss against steps, and time per step.

For each unseen task, te-search adapts on the task's first ``--demos`` demonstrations (what
the harness does at that count) and, every ``--every`` steps, the embedding is scored by
masked action MSE on a fixed sample of windows from the task's *other* demonstrations —
seeds the search never saw, and far below the validation and test seeds. Where that loss
stops falling, more steps only cost time. Needs datasets with more than ``--demos`` demos
(``cortexmt-collect --tasks unknown --demos 25``). One run; prints a markdown table.

    python benchmarks/fewshot_steps.py [--tasks unknown] [--demos 5] [--steps 600] [--every 50]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

from cortexmt.catalogue import CATALOGUE
from cortexmt.datasets import DemoWindows, load_episodes
from cortexmt.policies.adapters.adaptation import SearchConfig, search_embedding
from cortexmt.policies.adapters.agent import DEFAULT_CHECKPOINT
from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
from cortexmt.policies.imitation.objective import masked_mse
from cortexmt.policies.imitation.policy_files import load_agent_checkpoint
from cortexmt.provenance import git_commit


@torch.no_grad()
def held_out_loss(policy, data, index: np.ndarray, embedding: torch.Tensor, batch=64) -> float:
    """Masked MSE of the policy's actions on samples ``index`` of ``data`` under ``embedding``."""
    total, weight = 0.0, 0.0
    for start in range(0, len(index), batch):
        part = index[start : start + batch]
        predicted = policy.act_on_samples(data, part, embedding.expand(len(part), -1))
        mask = torch.from_numpy(data.action_masks[part])
        loss = masked_mse(predicted, torch.from_numpy(data.actions[part]), mask)
        total += loss.item() * mask.sum().item()
        weight += mask.sum().item()
    return total / weight


def curve(policy, task: str, args) -> tuple[list[float], float]:
    """Held-out loss at steps 0, every, 2*every, ...; and seconds per search step."""
    episodes = load_episodes(task)
    if len(episodes) <= args.demos:
        raise SystemExit(
            f"{task}: {len(episodes)} demos, none held out beyond the first {args.demos}; "
            f"run `cortexmt-collect --tasks {task} --demos 25` first"
        )
    adapt = DemoWindows.from_episodes({task: episodes[: args.demos]})
    held = DemoWindows.from_episodes({task: episodes[args.demos :]})
    rng = np.random.default_rng(0)
    index = rng.choice(len(held.windows), min(args.windows, len(held.windows)), replace=False)
    zero = torch.zeros(policy.config.embedding_dim)
    losses = [held_out_loss(policy, held, index, zero)]
    scoring = [0.0]

    def score(step: int, embedding: torch.Tensor) -> None:
        if step % args.every == 0:
            start = time.perf_counter()
            losses.append(held_out_loss(policy, held, index, embedding))
            scoring[0] += time.perf_counter() - start

    start = time.perf_counter()
    search_embedding(policy, adapt, SearchConfig(steps=args.steps), after_step=score)
    per_step = (time.perf_counter() - start - scoring[0]) / args.steps
    return losses, per_step


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="unknown", help="a tag or comma-separated names")
    parser.add_argument("--checkpoint", help="default: the shipped adapters checkpoint")
    parser.add_argument("--demos", type=int, default=5)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--windows", type=int, default=512, help="held-out windows per task")
    args = parser.parse_args()
    if args.steps % args.every:
        parser.error(f"--steps must be a multiple of --every, got {args.steps} and {args.every}")
    torch.manual_seed(0)
    path, policy, _ = load_agent_checkpoint(args.checkpoint, DEFAULT_CHECKPOINT, AdaptersPolicy)
    tasks = [spec.name for spec in CATALOGUE.resolve(args.tasks.split(","))]
    rows, per_step = {}, []
    for task in tasks:
        rows[task], seconds = curve(policy, task, args)
        per_step.append(seconds)
        print(f"{task}: held-out loss {rows[task][0]:.4f} -> {rows[task][-1]:.4f}", flush=True)
    steps = list(range(0, args.steps + 1, args.every))
    table = np.array([rows[t] for t in tasks])
    relative = table / table[:, :1]
    print(
        f"\ncommit {git_commit()}, checkpoint {path.name}, {len(tasks)} tasks, "
        f"{args.demos} demos adapted on, {args.windows} held-out windows per task, "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
        f"command: python {' '.join(sys.argv)}\n"
    )
    print("| steps | held-out MSE (mean over tasks) | relative to e = 0 | tasks at their best |")
    print("|---|---|---|---|")
    best = table.argmin(axis=1)
    for k, step in enumerate(steps):
        print(
            f"| {step} | {table[:, k].mean():.4f} | {relative[:, k].mean():.3f} "
            f"| {int((best == k).sum())} |"
        )
    mean_step = float(np.mean(per_step))
    print(
        f"\nsearch step: {mean_step * 1000:.0f} ms mean ({min(per_step) * 1000:.0f}-"
        f"{max(per_step) * 1000:.0f} ms over tasks); {SearchConfig.steps} steps (the default) "
        f"= {SearchConfig.steps * mean_step:.0f} s per task"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
