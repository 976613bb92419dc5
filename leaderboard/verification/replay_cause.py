"""Why a replay differs on this machine: the rendering or torch's float kernels?

    python leaderboard/verification/replay_cause.py inputs [THREADS]
    python leaderboard/verification/replay_cause.py batch RESULTS.json TASK [THREADS]

``inputs`` renders the committed regression inputs again (``tests/data``: the first three
observations of one task per benchmark, seed 0, zero actions) and compares them bit for bit
with the committed frames, then runs the shipped policy on the committed frames and compares
its actions with the committed ones. ``batch`` plays the first lockstep batch (10 episodes)
of TASK of a committed results file again, at the file's recorded threads unless THREADS is
given, and says which episodes give the recorded return. Run from the repository's root.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path("tests") / "data"))


def inputs(threads: int) -> None:
    from make_adapters_regression import TASKS, observations
    from safetensors.torch import load_file

    from cortexmt.policies.adapters.agent import DEFAULT_CHECKPOINT
    from cortexmt.policies.adapters.modeling_adapters import AdaptersPolicy
    from cortexmt.policies.imitation.policy_files import load_policy

    committed = load_file("tests/data/adapters_regression.safetensors")
    for i, task in enumerate(TASKS):
        pixels, proprio = observations(task)
        frames = committed["frames"][i].numpy()
        print(
            f"{task}: frames bit-equal {np.array_equal(pixels, frames)}, proprio bit-equal "
            f"{np.array_equal(proprio.astype(np.float32), committed['proprio'][i].numpy())}"
        )
    policy, _ = load_policy(DEFAULT_CHECKPOINT, AdaptersPolicy)
    torch.set_num_threads(threads)
    with torch.no_grad():
        rows = policy.task_embedding(committed["rows"])
        actions = policy(committed["frames"], committed["proprio"], rows)
    gap = (actions - committed["actions"]).abs().max().item()
    print(
        f"actions on the committed frames at {threads} thread(s): bit-equal "
        f"{torch.equal(actions, committed['actions'])}, largest difference {gap:.2e}"
    )


def batch(path: str, task: str, threads: int | None) -> None:
    from cortexmt.evaluation import EvalConfig, evaluate
    from cortexmt.leaderboard import migrated, observation_of

    data = migrated(Path(path), json.loads(Path(path).read_text()))
    threads = threads or data["hardware"].get("threads_per_worker") or 1
    checkpoint = data["checkpoint"]["path"] if data.get("checkpoint") else None
    config = EvalConfig(
        agent=data["agent"],
        checkpoint=checkpoint,
        tasks=(task,),
        split=data["split"],
        episodes=10,
        threads=threads,
        batch_size=10,
        agent_options=tuple((data.get("agent_options") or {}).items()),
        observation=observation_of(Path(path), data),
    )
    replayed = evaluate(config, None, progress=False)["tasks"][task]["episodes"]
    for old, new in zip(data["tasks"][task]["episodes"], replayed, strict=False):
        same = old["return"] == new["return"]
        print(f"seed {old['seed']}: recorded {old['return']!r}, here {new['return']!r}: {same}")


if __name__ == "__main__":
    if sys.argv[1] == "inputs":
        inputs(int(sys.argv[2]) if len(sys.argv) > 2 else 1)
    else:
        batch(sys.argv[2], sys.argv[3], int(sys.argv[4]) if len(sys.argv) > 4 else None)
