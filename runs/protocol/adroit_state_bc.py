"""Behaviour cloning from the simulator's state on an Adroit expert's demonstrations (issue 39.4).

Why: every pixel agent scores ~0 on Adroit at the cpu scale. Two suspects: perception (at
96 px with 16-px patches the pen spans about one patch) and the demonstrations (the pen
expert is a random-shooting planner, relocate's a phased controller). A policy that reads
the hand env's own observation vector (no pixels) on the same expert's demos tells them
apart: if it succeeds where pixels fail, perception is at fault; if it fails too, the demos
are not imitable.

What it does, per task:

1. Demonstrations: reset seeds from ``DEMO_FIRST_SEED`` upward through the CortexMT env made
   without rendering (``pixels=False, state=True``); the shipped expert acts on
   ``env.unwrapped`` exactly as :func:`cortexmt.collection.record_episode` has it act, and
   the episodes it solves under the task's metric are kept, as collection keeps them. Each
   episode is staged as its own ``.npz`` (resumable). ``--verify-seeds K`` also records the
   first K seeds through ``record_episode`` (rendered, as the datasets are) and checks that
   both give the same actions and success flags.
2. BC: an MLP 256-256-256 ReLU on standardised states, native actions as targets (MSE,
   Adam, lr 1e-3, batch 256: CortexBench's BC recipe), evaluated at each of ``--epochs``.
3. Evaluation: closed loop on validation seeds 400+i, scored with the task's metric; also
   the share of episodes with success at some step, how near the goal each came, and a
   held-out-demo R^2 of the fit.

Variants, to say why state-BC fails: ``--with-change`` (the policy also reads the state's
change since the last step, the motion stacked frames show), ``--residual`` (the MLP predicts
the command relative to the current joint positions), and ``--mode predictability`` (only
ridge fits: how much of a held-out demo's actions the state, or the previous action, explains).

Usage (from the repository root)::

    nice -n 10 .venv/bin/python runs/protocol/adroit_state_bc.py --task adroit-pen --demos 25
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import subprocess
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from cortexmt.atomic import write_atomically
from cortexmt.catalogue import ACTION_SIZE, DEFAULT_OBSERVATION, TaskSpec, get_task
from cortexmt.datasets import DEMO_FIRST_SEED, DEMO_SEED_LIMIT
from cortexmt.envs.experts import make_expert
from cortexmt.evaluation import FIRST_SEED
from cortexmt.metrics import episode_score
from cortexmt.provenance import cortexmt_home

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "adroit-state-bc"
HIDDEN = (256, 256, 256)
BATCH = 256
LEARNING_RATE = 1e-3
#: Demos held out (from the end of the kept list) for the R^2 diagnostic fit.
HELD_OUT_DEMOS = 5
#: What the policy reads, by ``--with-change``.
INPUTS = {False: "state", True: "state+change"}
#: What the MLP predicts, by ``--residual``.
TARGETS = {False: "action", True: "action-minus-joints"}
#: Ridge penalty of the linear predictability fits (on standardised inputs).
RIDGE = 1.0


# --- demonstrations ------------------------------------------------------------------------


def make_state_env(spec: TaskSpec) -> gym.Env:
    """The task's CortexMT env without rendering: physics and seeding as the datasets'."""
    return gym.make(spec.env_id, pixels=False, state=True)


def record_state_episode(spec: TaskSpec, seed: int) -> dict[str, np.ndarray]:
    """One expert episode from reset seed ``seed``: the state before each step (the hand env's
    observation vector), the native action taken, the step's reward and success flag."""
    env = make_state_env(spec)
    expert = make_expert(spec.name)
    started = time.process_time()
    try:
        observation, _ = env.reset(seed=seed)
        expert.reset()
        states, actions, rewards, successes = [observation["state"]], [], [], []
        done = False
        while not done:
            native = np.clip(expert.act(env.unwrapped), -1.0, 1.0)
            padded = np.zeros(ACTION_SIZE, dtype=np.float32)
            padded[: spec.action_dim] = native
            observation, reward, terminated, truncated, info = env.step(padded)
            states.append(observation["state"])
            actions.append(padded[: spec.action_dim])
            rewards.append(reward)
            successes.append(info["success"])
            done = terminated or truncated
        return {
            "states": np.stack(states).astype(np.float32),
            "actions": np.stack(actions),
            "rewards": np.asarray(rewards, dtype=np.float64),
            "success": np.asarray(successes, dtype=bool),
            "seed": np.asarray(seed),
            "simulator_seed": np.asarray(env.unwrapped.simulator_seed),
            "cpu_seconds": np.asarray(time.process_time() - started),
        }
    finally:
        env.close()


def is_demonstration(spec: TaskSpec, episode: dict[str, np.ndarray]) -> bool:
    """The collection's rule: an episode is kept when the expert solves it (score 100)."""
    return episode_score(spec.metric, list(episode["rewards"]), list(episode["success"])) == 100.0


def staged_episode(spec: TaskSpec, seed: int, staging: Path) -> dict[str, np.ndarray]:
    """The episode of ``seed``, recorded once and then read back from ``staging``."""
    path = staging / spec.name / f"seed{seed:04d}.npz"
    if path.exists():
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    episode = record_state_episode(spec, seed)
    path.parent.mkdir(parents=True, exist_ok=True)

    def save(temporary: str) -> None:
        with open(temporary, "wb") as handle:
            np.savez(handle, **episode)

    write_atomically(path, save)
    return episode


def collect_demos(
    spec: TaskSpec, count: int, staging: Path
) -> tuple[list[dict[str, np.ndarray]], list[int]]:
    """The first ``count`` solved episodes from seed ``DEMO_FIRST_SEED`` up, and every seed
    tried (the failed ones say how often the expert fails)."""
    kept: list[dict[str, np.ndarray]] = []
    tried: list[int] = []
    for seed in range(DEMO_FIRST_SEED, DEMO_SEED_LIMIT):
        if len(kept) == count:
            return kept, tried
        episode = staged_episode(spec, seed, staging)
        tried.append(seed)
        if is_demonstration(spec, episode):
            kept.append(episode)
        print(
            f"{spec.name} seed {seed}: {int(episode['success'].sum())} success steps, "
            f"{float(episode['cpu_seconds']):.1f} s CPU, kept {len(kept)}/{count}",
            flush=True,
        )
    raise RuntimeError(f"{spec.name}: only {len(kept)} of seeds below {DEMO_SEED_LIMIT} solved")


def verify_against_collection(spec: TaskSpec, seeds: list[int], staging: Path) -> list[dict]:
    """Records ``seeds`` through the collection's own (rendered) ``record_episode`` and
    compares actions and success flags with the unrendered episodes used here."""
    from cortexmt.collection import record_episode

    checks = []
    for seed in seeds:
        ours = staged_episode(spec, seed, staging)
        theirs = record_episode(spec, seed, DEFAULT_OBSERVATION, make_expert)
        checks.append(
            {
                "seed": seed,
                "same_actions": bool(
                    np.array_equal(ours["actions"], theirs["actions"][:, : spec.action_dim])
                ),
                "same_success": bool(np.array_equal(ours["success"], theirs["success"][1:])),
                "success_steps": int(ours["success"].sum()),
                "collection_success_steps": int(theirs["success"][1:].sum()),
            }
        )
        print(f"verify {spec.name} seed {seed}: {checks[-1]}", flush=True)
    return checks


# --- behaviour cloning ---------------------------------------------------------------------


class StatePolicy(nn.Module):
    """MLP on standardised states; the standardisation is part of the module.

    With ``joint_scale`` (the actuators' ``act_mean``, ``act_rng``) the MLP gives the action
    relative to the hand's current joint positions in action units (the state's first
    ``action_dim`` components are the actuated joints, one per actuator, in both tasks):
    position servos hold a joint where its command points, so a command that must equal the
    current position plus a small correction is learned as that correction.
    """

    def __init__(
        self,
        mean: np.ndarray,
        std: np.ndarray,
        action_dim: int,
        joint_scale: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.residual = joint_scale is not None
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
        centre, spread = joint_scale if joint_scale is not None else (0.0, 1.0)
        self.register_buffer("joint_centre", torch.as_tensor(centre, dtype=torch.float32))
        self.register_buffer("joint_spread", torch.as_tensor(spread, dtype=torch.float32))
        layers: list[nn.Module] = []
        width = len(mean)
        for hidden in HIDDEN:
            layers += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        layers.append(nn.Linear(width, action_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        action = self.net((states - self.mean) / self.std)
        if self.residual:
            joints = states[:, : self.action_dim]
            action = action + (joints - self.joint_centre) / self.joint_spread
        return action


def actuator_scale(spec: TaskSpec) -> tuple[np.ndarray, np.ndarray]:
    """The hand env's map from action units to servo targets (``act_mean``, ``act_rng``)."""
    env = make_state_env(spec)
    try:
        simulator = env.unwrapped.simulator
        return simulator.act_mean.copy(), simulator.act_rng.copy()
    finally:
        env.close()


def policy_inputs(states: np.ndarray, with_change: bool) -> np.ndarray:
    """What the policy reads at each row of an episode's ``states`` (time, dim): the state,
    and with ``with_change`` also its change since the step before (zero at the first): the
    motion a stack of frames shows, which the hand env's observation mostly lacks (relocate's
    has no velocities at all, and its expert's arm law feeds the joint velocities back)."""
    if not with_change:
        return states
    previous = np.concatenate([states[:1], states[:-1]])
    return np.hstack([states, states - previous])


def goal_gap(states: np.ndarray) -> np.ndarray:
    """Norm of the last three state components at each step: in both Adroit observations
    the gap to the goal (pen: orientation minus goal orientation; relocate: ball minus
    target), to say how close an unsuccessful episode came."""
    return np.linalg.norm(states[:, -3:], axis=1)


def pairs(
    episodes: list[dict[str, np.ndarray]], with_change: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(what the policy reads, action taken) for every step of ``episodes``."""
    states = np.concatenate([policy_inputs(e["states"], with_change)[:-1] for e in episodes])
    actions = np.concatenate([e["actions"] for e in episodes])
    return states.astype(np.float32), actions.astype(np.float32)


def standardiser(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and spread of each state component; constant components get spread 1, so they
    are centred but not blown up."""
    std = states.std(axis=0)
    return states.mean(axis=0), np.where(std > 1e-6, std, 1.0)


def train(
    states: np.ndarray,
    actions: np.ndarray,
    epochs: list[int],
    seed: int,
    joint_scale: tuple[np.ndarray, np.ndarray] | None = None,
):
    """Yields ``(epoch, policy, train_mse)`` at each epoch of ``epochs`` of one run."""
    torch.manual_seed(seed)
    order = np.random.default_rng(seed)
    policy = StatePolicy(*standardiser(states), actions.shape[1], joint_scale)
    optimiser = torch.optim.Adam(policy.parameters(), lr=LEARNING_RATE)
    x, y = torch.as_tensor(states), torch.as_tensor(actions)
    for epoch in range(1, max(epochs) + 1):
        permutation = torch.as_tensor(order.permutation(len(x)))
        for start in range(0, len(x), BATCH):
            batch = permutation[start : start + BATCH]
            loss = nn.functional.mse_loss(policy(x[batch]), y[batch])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        if epoch in epochs:
            with torch.no_grad():
                yield epoch, policy, float(nn.functional.mse_loss(policy(x), y))


def r_squared(policy: StatePolicy, states: np.ndarray, actions: np.ndarray) -> float:
    """Share of the actions' variance the policy explains on states it was not trained on."""
    with torch.no_grad():
        predicted = policy(torch.as_tensor(states)).numpy()
    residual = ((predicted - actions) ** 2).sum()
    total = ((actions - actions.mean(axis=0)) ** 2).sum()
    return float(1.0 - residual / total)


def evaluate(
    spec: TaskSpec, policy: StatePolicy, episodes: int, with_change: bool = False
) -> list[dict]:
    """Closed-loop episodes on validation seeds 400+i, scored with the task's metric."""
    results = []
    for index in range(episodes):
        seed = FIRST_SEED["val"] + index
        env = make_state_env(spec)
        try:
            observation, _ = env.reset(seed=seed)
            rewards, successes, done = [], [], False
            seen = [observation["state"]]
            while not done:
                inputs = policy_inputs(np.stack(seen[-2:]), with_change)[-1:]
                with torch.no_grad():
                    native = policy(torch.as_tensor(inputs)).numpy()[0]
                padded = np.zeros(ACTION_SIZE, dtype=np.float32)
                padded[: spec.action_dim] = np.clip(native, -1.0, 1.0)
                observation, reward, terminated, truncated, info = env.step(padded)
                rewards.append(reward)
                successes.append(info["success"])
                seen.append(observation["state"])
                done = terminated or truncated
        finally:
            env.close()
        results.append(
            {
                "seed": seed,
                "score": episode_score(spec.metric, rewards, successes),
                "success_steps": int(np.sum(successes)),
                "success_any": bool(np.any(successes)),
                "min_goal_gap": float(goal_gap(np.stack(seen[1:])).min()),
            }
        )
    return results


def summary(episodes: list[dict]) -> dict[str, float]:
    """Mean score with its standard error over episodes, and the success-at-some-step share."""
    scores = np.array([e["score"] for e in episodes])
    return {
        "score_mean": float(scores.mean()),
        "score_stderr": float(scores.std(ddof=1) / np.sqrt(len(scores))),
        "success_any_pct": 100.0 * float(np.mean([e["success_any"] for e in episodes])),
        "mean_success_steps": float(np.mean([e["success_steps"] for e in episodes])),
        "mean_min_goal_gap": float(np.mean([e.get("min_goal_gap", np.nan) for e in episodes])),
    }


# --- how predictable the expert's actions are ----------------------------------------------


def previous_actions(episodes: list[dict[str, np.ndarray]]) -> np.ndarray:
    """The action before each step's (zeros at an episode's first step, where the planners
    start from a zero plan): the expert's memory, which the state does not hold."""
    return np.concatenate(
        [np.concatenate([np.zeros_like(e["actions"][:1]), e["actions"][:-1]]) for e in episodes]
    ).astype(np.float32)


def ridge_r_squared(
    fit: np.ndarray, fit_targets: np.ndarray, held: np.ndarray, held_targets: np.ndarray
) -> float:
    """Held-out R^2 of a ridge regression (standardised inputs, with intercept)."""
    mean, std = standardiser(fit)

    def design(x: np.ndarray) -> np.ndarray:
        return np.hstack([(x - mean) / std, np.ones((len(x), 1))])

    x = design(fit).astype(np.float64)
    weights = np.linalg.solve(x.T @ x + RIDGE * np.eye(x.shape[1]), x.T @ fit_targets)
    residual = ((design(held) @ weights - held_targets) ** 2).sum()
    total = ((held_targets - held_targets.mean(axis=0)) ** 2).sum()
    return float(1.0 - residual / total)


def predictability(demos: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """Held-out-demo R^2 of linear predictors of the expert's action from the state, from
    the previous action, and from both: if the previous action explains what the state does
    not, the expert acts on a memory (its plan or phase) that a state policy cannot read."""
    fit, held = demos[:-HELD_OUT_DEMOS], demos[-HELD_OUT_DEMOS:]
    (fit_states, fit_actions), (held_states, held_actions) = pairs(fit), pairs(held)
    fit_previous, held_previous = previous_actions(fit), previous_actions(held)
    inputs = {
        "state": (fit_states, held_states),
        "previous_action": (fit_previous, held_previous),
        "state_and_previous_action": (
            np.hstack([fit_states, fit_previous]),
            np.hstack([held_states, held_previous]),
        ),
    }
    result = {
        f"ridge_r2_{name}": ridge_r_squared(x_fit, fit_actions, x_held, held_actions)
        for name, (x_fit, x_held) in inputs.items()
    }
    # In-sample R^2 of the state ridge: how much a linear map fits at all.
    result["ridge_r2_state_in_sample"] = ridge_r_squared(
        fit_states, fit_actions, fit_states, fit_actions
    )
    return result


# --- the run -------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> dict:
    spec = get_task(args.task)
    started_wall, started_cpu = time.time(), time.process_time()
    verification = (
        verify_against_collection(spec, list(range(args.verify_seeds)), args.staging)
        if args.verify_seeds
        else []
    )
    demos, tried = collect_demos(spec, args.demos, args.staging)
    if args.mode == "predictability":
        return {"task": spec.name, "demos": args.demos, **predictability(demos)}
    change = args.with_change
    states, actions = pairs(demos, change)
    held_states, held_actions = pairs(demos[-HELD_OUT_DEMOS:], change)
    fit_states, fit_actions = pairs(demos[:-HELD_OUT_DEMOS], change)
    scale = actuator_scale(spec) if args.residual else None
    rows = []
    for train_seed in args.train_seeds:
        held_out = {
            epoch: r_squared(policy, held_states, held_actions)
            for epoch, policy, _ in train(fit_states, fit_actions, args.epochs, train_seed, scale)
        }
        for epoch, policy, train_mse in train(states, actions, args.epochs, train_seed, scale):
            episodes = evaluate(spec, policy, args.episodes, change)
            row = {
                "train_seed": train_seed,
                "epoch": epoch,
                "train_mse": train_mse,
                "held_out_r2": held_out[epoch],
                **summary(episodes),
                "episodes": episodes,
            }
            rows.append(row)
            shown = {k: v for k, v in row.items() if k != "episodes"}
            print(f"{spec.name} {args.demos} demos: {shown}", flush=True)
    return {
        "task": spec.name,
        "demos": args.demos,
        "inputs": INPUTS[change],
        "targets": TARGETS[args.residual],
        "demo_seeds": [int(d["seed"]) for d in demos],
        "seeds_tried": len(tried),
        "expert_solve_rate_pct": 100.0 * len(demos) / len(tried),
        "expert_mean_min_goal_gap": float(
            np.mean([goal_gap(d["states"][1:]).min() for d in demos])
        ),
        "expert_cpu_seconds_per_episode": float(np.mean([float(d["cpu_seconds"]) for d in demos])),
        "state_dim": int(states.shape[1]),
        "action_dim": spec.action_dim,
        "transitions": int(len(states)),
        "action_variance": float(actions.var(axis=0).mean()),
        "recipe": {"hidden": list(HIDDEN), "batch": BATCH, "lr": LEARNING_RATE, "loss": "mse"},
        "held_out_demos": HELD_OUT_DEMOS,
        "predictability": predictability(demos),
        "verification": verification,
        "results": rows,
        "commit": _commit(),
        "cpu": _cpu(),
        "wall_seconds": time.time() - started_wall,
        "cpu_seconds": time.process_time() - started_cpu,
        "command": args.command,
    }


def write_summary_csv(out: Path) -> None:
    """One row per (task, demos, training seed, epoch) over every results file in ``out``."""
    fields = ["task", "demos", "inputs", "targets", "train_seed", "epoch", "train_mse"]
    fields += ["held_out_r2", "score_mean", "score_stderr", "success_any_pct"]
    fields += ["mean_success_steps", "mean_min_goal_gap", "episodes"]
    lines = []
    for path in sorted(out.glob("*demos*.json")):
        data = json.loads(path.read_text())
        if "results" not in data:  # a predictability file
            continue
        for row in data["results"]:
            # The first files predate the options: they used the defaults.
            variant = {
                "inputs": data.get("inputs", INPUTS[False]),
                "targets": data.get("targets", TARGETS[False]),
            }
            entry = {"task": data["task"], "demos": data["demos"], **variant, **row}
            entry.setdefault("mean_min_goal_gap", "")
            entry["episodes"] = len(row["episodes"])
            lines.append({key: entry[key] for key in fields})
    with open(out / "summary.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(lines)


def _commit() -> str:
    result = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=HERE)
    return result.stdout.strip() or "unknown"


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="adroit-pen", help="adroit-pen or adroit-relocate")
    parser.add_argument(
        "--mode",
        choices=["bc", "predictability"],
        default="bc",
        help="bc: train and evaluate; predictability: only the linear held-out R^2 fits",
    )
    parser.add_argument("--demos", type=int, default=25)
    parser.add_argument(
        "--with-change",
        action="store_true",
        help="the policy also reads the state's change since the previous step",
    )
    parser.add_argument(
        "--residual",
        action="store_true",
        help="the MLP predicts the action minus the current joint positions in action units",
    )
    parser.add_argument("--epochs", type=int, nargs="+", default=[100, 500])
    parser.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=30, help="validation episodes")
    parser.add_argument("--verify-seeds", type=int, default=0)
    parser.add_argument("--staging", type=Path, default=cortexmt_home() / "staging" / "state-bc")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if get_task(args.task).benchmark != "adroit":
        parser.error(f"--task must be an Adroit task, got {args.task!r}")
    if args.demos <= HELD_OUT_DEMOS:
        parser.error(f"--demos must exceed the {HELD_OUT_DEMOS} held-out demos, got {args.demos}")
    if min(args.epochs) < 1:
        parser.error(f"--epochs must be positive, got {args.epochs}")
    args.command = " ".join(["runs/protocol/adroit_state_bc.py", *(argv or [])])
    return args


def main(argv: list[str] | None = None) -> None:
    torch.set_num_threads(1)
    args = parse_args(argv)
    result = run(args)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.mode == "predictability":
        suffix = "-predictability"
    else:
        suffix = "-change" * args.with_change + "-residual" * args.residual
    path = args.out / f"{result['task']}-{result['demos']}demos{suffix}.json"
    path.write_text(json.dumps(result, indent=1) + "\n")
    write_summary_csv(args.out)
    print(f"wrote {path}", flush=True)


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
