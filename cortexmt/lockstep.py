"""One lockstep batch of episodes of one task, in whichever process plays it: this one, a
local worker or a Ray actor (:mod:`cortexmt.evaluation` decides which and keeps the records).

The batch's episodes step together, so the agent sees one stacked observation per step and a
batch's result never depends on scheduling. Whatever goes wrong in the agent is an
:class:`EvaluationError` naming agent, task and step: a call that raises, one that hangs past
the step timeout, or a read of pixels an agent declared it does not need.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from cortexmt import fewshot
from cortexmt.agents import Agent, AgentError, TaskInfo, describe_error, load_agent
from cortexmt.atomic import write_atomically
from cortexmt.catalogue import ACTION_SIZE, ObservationConfig
from cortexmt.metrics import episode_score


class EvaluationError(RuntimeError):
    """An agent misbehaved; the run stops rather than score a broken episode."""


#: The agents this process has built, by (name, checkpoint, options, device): a worker
#: process or Ray actor builds each once and keeps it across batches.
_AGENTS: dict[tuple, Agent] = {}


def _agent(
    name: str, checkpoint: str | None, options: tuple[tuple[str, str], ...], device: str
) -> Agent:
    key = (name, checkpoint, options, device)
    if key not in _AGENTS:
        _AGENTS[key] = load_to_play(name, checkpoint, options, device)
    return _AGENTS[key]


def keep_agent(agent: Agent, name: str, checkpoint, options, device: str) -> None:
    """Lets this process's batches play ``agent``, an instance already loaded (or handed in
    by the caller) for these arguments, rather than build another."""
    _AGENTS[(name, checkpoint, options, device)] = agent


def forget_agents() -> None:
    """Drops the agents kept so far: a new run loads its own."""
    _AGENTS.clear()


def load_to_play(
    name: str, checkpoint: str | None, options: tuple[tuple[str, str], ...], device: str = "cpu"
) -> Agent:
    """:func:`load_agent`, an agent's own failure to start made an :class:`EvaluationError`
    (the registry's refusals, an unknown name or option, stay ``KeyError``/``ValueError``)."""
    try:
        return load_agent(name, checkpoint, device=device, **dict(options))
    except AgentError as error:
        raise EvaluationError(str(error)) from error


class _StepTimeout(BaseException):
    """Raised into an agent's call when its time is up: not an ``Exception``, so that an
    agent's own ``except Exception`` cannot swallow it."""


@contextmanager
def _time_limit(seconds: float | None):
    """Raises :class:`_StepTimeout` into the block once it has run ``seconds`` (a SIGALRM
    timer: this process's main thread only; ``None``: no limit)."""
    if seconds is None:
        yield
        return

    def expire(signum, frame):
        raise _StepTimeout

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _call_agent(method: Callable, arguments: tuple, where: str, timeout: float | None) -> Any:
    """``method(*arguments)`` (an agent's ``reset`` or ``act``), whatever goes wrong in it an
    :class:`EvaluationError` saying ``where``: the agent's own error in one line (its
    traceback stays the error's cause), a call that outlasts ``timeout``, or a read of the
    pixels an agent declaring ``needs_pixels = False`` is not given."""
    name = method.__name__
    try:
        with _time_limit(timeout):
            return method(*arguments)
    except _StepTimeout:
        raise EvaluationError(
            f"{where}: {name} did not return within the step timeout ({timeout:g} s)"
        ) from None
    except EvaluationError:
        raise
    except KeyError as error:
        if error.args == ("pixels",) and not method.__self__.needs_pixels:
            raise EvaluationError(
                f"{where}: {name} read observations['pixels'], but the agent declares "
                "needs_pixels = False, so none are rendered (declare needs_pixels = True)"
            ) from error
        raise EvaluationError(f"{where}: {name} raised {describe_error(error)}") from error
    except Exception as error:
        raise EvaluationError(f"{where}: {name} raised {describe_error(error)}") from error


def check_actions(actions: Any, batch: int, agent: str, task: str, step: int) -> np.ndarray:
    array = np.asarray(actions, dtype=np.float64)
    where = f"agent {agent!r} on {task}, step {step}"
    if array.shape != (batch, ACTION_SIZE):
        raise EvaluationError(
            f"{where}: actions of shape {array.shape}, expected {(batch, ACTION_SIZE)}"
        )
    if not np.all(np.isfinite(array)):
        raise EvaluationError(f"{where}: non-finite actions")
    return array


def run_batch(
    agent_name: str,
    checkpoint: str | None,
    task: str,
    seeds: Sequence[int],
    observation: ObservationConfig,
    video_path: str | None = None,
    agent_options: tuple[tuple[str, str], ...] = (),
    adaptation: str | None = None,
    step_timeout: float | None = None,
    device: str = "cpu",
) -> list[dict[str, Any]]:
    """Plays one lockstep batch of episodes at the ``observation`` scale; returns one record
    per episode.

    With ``video_path``, the batch's first episode is also written there as an mp4.
    ``step_timeout``: the seconds each of the agent's calls may take; ``device``: where the
    agent's models run.
    """
    import gymnasium as gym

    agent = _agent(agent_name, checkpoint, agent_options, device)
    fewshot.apply(agent, task, adaptation)
    info = TaskInfo.of(task)
    spec = info.spec
    record_video = video_path is not None
    envs = [
        gym.make(
            spec.env_id,
            observation=observation,
            pixels=agent.needs_pixels,
            render_mode="rgb_array" if record_video and i == 0 else None,
        )
        for i in range(len(seeds))
    ]
    try:
        observations = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds, strict=True)]
        simulators = [env.unwrapped for env in envs] if agent.privileged else None
        where = f"agent {agent_name!r} on {task}"
        reset = (info, list(seeds), simulators)
        _call_agent(agent.reset, reset, f"{where}, reset for seeds {list(seeds)}", step_timeout)
        rewards = np.zeros((len(envs), spec.horizon))
        successes = np.zeros((len(envs), spec.horizon), dtype=bool)
        frames = [envs[0].render()] if record_video else []
        for step in range(spec.horizon):
            batch = {key: np.stack([o[key] for o in observations]) for key in observations[0]}
            output = _call_agent(agent.act, (batch,), f"{where}, step {step}", step_timeout)
            actions = check_actions(output, len(envs), agent_name, task, step)
            for row, env in enumerate(envs):
                observation, reward, _, _, step_info = env.step(actions[row])
                observations[row] = observation
                rewards[row, step] = reward
                successes[row, step] = step_info["success"]
            if record_video:
                frames.append(envs[0].render())
        if record_video:
            _write_video(Path(video_path), frames, envs[0])
    finally:
        for env in envs:
            env.close()
    return [
        {
            "seed": int(seed),
            "score": episode_score(spec.metric, list(rewards[row]), list(successes[row])),
            "return": float(rewards[row].sum()),
            "success_last": bool(successes[row, -1]),
            "success_any": bool(successes[row].any()),
        }
        for row, seed in enumerate(seeds)
    ]


def _write_video(path: Path, frames: list[np.ndarray], env) -> None:
    import imageio.v2 as imageio

    fps = env.unwrapped.metadata.get("render_fps", 20)

    def write(temporary: str) -> None:
        imageio.mimsave(temporary, frames, fps=fps, format="FFMPEG")

    write_atomically(path, write)
