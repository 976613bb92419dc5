"""State-based SAC experts for the five DMC tasks.

Trained with stable-baselines3 on the very task agents face (CortexMT's DMC backend:
action repeat 2, 500 agent steps), from the suite's full state rather than pixels. The
deterministic actor is exported to ``weights/<task>.safetensors`` and run with numpy.

Training is resumable in chunks: ``cortexmt-train-expert --task dmc-walker-walk`` keeps
the SB3 model and replay buffer under ``$CORTEXMT_HOME/experts/<task>/`` (local files,
never shipped), checkpoints every ``--checkpoint-every`` steps, evaluates the actor on
validation seeds (400+i) and re-exports it each time.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TimeLimit

from cortexmt.catalogue import TaskSpec, get_task
from cortexmt.envs.dmc import DMCEnv
from cortexmt.envs.experts.mlp import SquashedMLP
from cortexmt.runfolder import CsvLog, model_card

WEIGHTS = Path(__file__).parent / "weights"
VALIDATION_SEED = 400

#: Validation score (return / 10) at which training stops: the issue's test-seed target
#: plus a margin, so that the shipped actor clears the target on unseen seeds.
DEFAULT_STOP_SCORE = {
    "dmc-walker-stand": 95.0,
    "dmc-walker-walk": 90.0,
    "dmc-reacher-easy": 95.0,
    "dmc-cheetah-run": 66.0,
    "dmc-finger-spin": 86.0,
}
#: Environment steps per task (agent steps, each 2 control steps): a budget, the most a
#: run trains when the stop score is not reached first.
DEFAULT_STEPS = {
    "dmc-walker-stand": 150_000,
    "dmc-walker-walk": 400_000,
    "dmc-reacher-easy": 150_000,
    "dmc-cheetah-run": 600_000,
    "dmc-finger-spin": 300_000,
}


def weights_path(task: str, directory: Path = WEIGHTS) -> Path:
    return Path(directory) / f"{task}.safetensors"


class StateObservation(gym.ObservationWrapper):
    """Replaces the backend's observation by the simulator's flattened state."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = env.unwrapped.state_space

    def observation(self, observation: Any) -> np.ndarray:
        return self.env.unwrapped.state().astype(np.float32)


def make_state_env(spec: TaskSpec) -> gym.Env:
    """The task's own backend (no pixels), its horizon, and state observations."""
    if spec.benchmark != "dmc":
        raise ValueError(f"SAC experts are for DMC tasks, got {spec.name}")
    return TimeLimit(StateObservation(DMCEnv(spec, pixels=False)), spec.horizon)


class DMCExpert:
    """The shipped actor for one DMC task: state in, native action out."""

    def __init__(self, task: str, path: str | Path | None = None) -> None:
        self.spec = get_task(task)
        path = Path(path) if path is not None else weights_path(self.spec.name)
        if not path.exists():
            raise FileNotFoundError(
                f"no expert weights for {self.spec.name} at {path}; train them with "
                f"`cortexmt-train-expert --task {self.spec.name}`"
            )
        self.policy = SquashedMLP.load(path)

    def reset(self) -> None:
        """The actor is memoryless."""

    def act(self, backend: gym.Env) -> np.ndarray:
        return self.policy(backend.unwrapped.state())


def validation_returns(
    policy: SquashedMLP, spec: TaskSpec, episodes: int, first_seed: int
) -> list[float]:
    """Episode returns of ``policy`` on seeds ``first_seed + i``."""
    env = make_state_env(spec)
    returns = []
    for i in range(episodes):
        state, _ = env.reset(seed=first_seed + i)
        total, done = 0.0, False
        while not done:
            state, reward, terminated, truncated, _ = env.step(policy(state))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return returns


@dataclass(frozen=True)
class SACConfig:
    total_steps: int
    seed: int = 0
    learning_rate: float = 3e-4
    batch_size: int = 256
    buffer_size: int = 1_000_000
    learning_starts: int = 5_000
    gamma: float = 0.99
    tau: float = 0.005
    hidden: tuple[int, ...] = (256, 256)
    checkpoint_every: int = 25_000
    eval_episodes: int = 10
    #: Training stops at the first checkpoint whose validation score reaches this.
    stop_score: float | None = None


def export_actor(model: Any, spec: TaskSpec, card: dict[str, Any]) -> SquashedMLP:
    actor = model.policy.actor
    linears = [m for m in actor.latent_pi if hasattr(m, "weight")] + [actor.mu]
    weights = [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in linears]
    return SquashedMLP(weights, card)


def train(
    spec: TaskSpec, config: SACConfig, home: Path, command: str, weights_dir: Path = WEIGHTS
) -> Path:
    """Trains (or resumes) the SAC expert of ``spec``; returns the exported weights' path."""
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)  # two experts train side by side on a 2-core machine
    run_dir = home / "experts" / spec.name
    run_dir.mkdir(parents=True, exist_ok=True)
    model_path, buffer_path = run_dir / "sac.zip", run_dir / "replay_buffer.pkl"
    log = CsvLog(run_dir / "log.csv", ("steps", "wall_s", "val_mean_return", "val_score"), "steps")
    env = make_state_env(spec)
    if model_path.exists():
        model = SAC.load(model_path, env=env, device="cpu")
        if buffer_path.exists():
            model.load_replay_buffer(buffer_path)
        print(f"{spec.name}: resuming at step {model.num_timesteps}", flush=True)
    else:
        model = SAC(
            "MlpPolicy",
            env,
            learning_rate=config.learning_rate,
            buffer_size=config.buffer_size,
            learning_starts=config.learning_starts,
            batch_size=config.batch_size,
            gamma=config.gamma,
            tau=config.tau,
            seed=config.seed,
            device="cpu",
            policy_kwargs={"net_arch": list(config.hidden)},
            verbose=0,
        )
    started, start_steps = time.time(), model.num_timesteps
    exported = weights_path(spec.name, weights_dir)
    last_checkpoint = [-1, 0.0]  # step and validation score of the latest checkpoint

    def checkpoint() -> float:
        """Saves the training state and the actor; returns the actor's validation score."""
        if last_checkpoint[0] == model.num_timesteps:
            return last_checkpoint[1]
        last_checkpoint[0] = model.num_timesteps
        for path, save in ((model_path, model.save), (buffer_path, model.save_replay_buffer)):
            temporary = path.with_name(path.name + ".tmp")
            save(temporary)
            # SB3 appends ".zip" to model files it saves.
            written = (
                temporary if temporary.exists() else temporary.with_name(temporary.name + ".zip")
            )
            os.replace(written, path)
        card = model_card(
            "expert",
            exported.name,
            command,
            task=spec.name,
            algorithm="SAC (stable-baselines3)",
            steps=model.num_timesteps,
            config=asdict(config),
            observation="dm-control suite observation dict, flattened in its key order",
        )
        policy = export_actor(model, spec, card)
        returns = validation_returns(policy, spec, config.eval_episodes, VALIDATION_SEED)
        policy.card["validation"] = {
            "seeds": f"{VALIDATION_SEED}..{VALIDATION_SEED + len(returns) - 1}",
            "mean_return": float(np.mean(returns)),
        }
        policy.save(exported)
        log.add(
            {
                "steps": model.num_timesteps,
                "wall_s": round(time.time() - started, 1),
                "val_mean_return": round(float(np.mean(returns)), 2),
                "val_score": round(float(np.mean(returns)) / 10, 2),
            }
        )
        print(
            f"{spec.name}: step {model.num_timesteps}, validation score "
            f"{np.mean(returns) / 10:.1f} (return {np.mean(returns):.0f})",
            flush=True,
        )
        last_checkpoint[1] = float(np.mean(returns)) / 10
        return last_checkpoint[1]

    def reached(score: float) -> bool:
        return config.stop_score is not None and score >= config.stop_score

    class Progress(BaseCallback):
        def _on_step(self) -> bool:
            steps = self.num_timesteps
            if steps % 5_000 == 0:
                rate = (steps - start_steps) / max(time.time() - started, 1e-9)
                eta = (config.total_steps - steps) / max(rate, 1e-9)
                print(
                    f"{spec.name}: {steps}/{config.total_steps} steps, {rate:.0f} steps/s, "
                    f"ETA {eta / 60:.0f} min",
                    flush=True,
                )
            if steps % config.checkpoint_every == 0 and reached(checkpoint()):
                print(f"{spec.name}: stop score {config.stop_score} reached", flush=True)
                return False
            return True

    remaining = config.total_steps - model.num_timesteps
    if remaining > 0 and not (model.num_timesteps > 0 and reached(checkpoint())):
        model.learn(remaining, callback=Progress(), reset_num_timesteps=False)
    checkpoint()
    return exported
