"""Small wrappers that make every backend look alike.

Applied in this order by :func:`cortexmt.registration.make_task_env`:
``SuccessInfo`` -> [``AddState``] -> ``PadProprio`` -> ``StackFrames`` -> [``StackChannels``]
-> ``PadAction`` (then gymnasium's ``TimeLimit``); the bracketed ones only when asked for
(``state=True``, ``pixel_layout="channels"``; ``pixel_layout="frame"`` leaves out
``StackFrames``). The env they make is the interface's contract: ``env.unwrapped`` is the
native backend under them, with the task's own action, proprio and one frame.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cortexmt.catalogue import ACTION_SIZE, FRAME_STACK, PROPRIO_SIZE


def check_action(action: Any, size: int, context: str, hint: str = "") -> np.ndarray:
    """Returns ``action`` as a float64 vector of ``size``; rejects other shapes.

    ``context`` names what expects the action and ``hint`` follows the shapes, for the
    error message.
    """
    array = np.asarray(action, dtype=np.float64)
    if array.shape != (size,):
        raise ValueError(f"{context} expects an action of shape ({size},), got {array.shape}{hint}")
    return array


def _check_size(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return value


def _check_dict_key(env: gym.Env, key: str, wrapper: str) -> spaces.Box:
    space = env.observation_space
    if not isinstance(space, spaces.Dict) or key not in space.spaces:
        raise ValueError(f"{wrapper} needs a Dict observation with key {key!r}, got {space}")
    return space.spaces[key]


class PadProprio(gym.ObservationWrapper):
    """Zero-pads ``proprio`` to ``size`` so that every task's vector has the same length.

    Its space is unbounded, whatever the backend declares: every task shares one space (one
    vector env can mix benchmarks, one policy reads them all), so it must hold each task's
    proprio, and Adroit's joint positions have no bound (its backend says why). A
    backend's own bounds are on ``env.unwrapped.observation_space`` (MetaWorld's).
    """

    def __init__(self, env: gym.Env, size: int = PROPRIO_SIZE) -> None:
        super().__init__(env)
        native = _check_dict_key(env, "proprio", "PadProprio").shape[0]
        self.size = _check_size("size", size, native)
        self._native = native
        self.observation_space = spaces.Dict(
            {
                **env.observation_space.spaces,
                "proprio": spaces.Box(-np.inf, np.inf, (self.size,), np.float32),
            }
        )

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        padded = np.zeros(self.size, dtype=np.float32)
        padded[: self._native] = observation["proprio"]
        return {**observation, "proprio": padded}


class StackFrames(gym.Wrapper):
    """Replaces ``frame`` by ``pixels``: the last ``num_frames`` frames, oldest first.

    At reset the first frame fills the whole history, so the first observation already
    has the full shape and shows no motion.
    """

    def __init__(self, env: gym.Env, num_frames: int = FRAME_STACK) -> None:
        super().__init__(env)
        frame_space = _check_dict_key(env, "frame", "StackFrames")
        self.num_frames = _check_size("num_frames", num_frames, 1)
        others = {k: v for k, v in env.observation_space.spaces.items() if k != "frame"}
        pixels = spaces.Box(0, 255, (self.num_frames, *frame_space.shape), np.uint8)
        self.observation_space = spaces.Dict({"pixels": pixels, **others})
        self._frames: deque[np.ndarray] = deque(maxlen=self.num_frames)

    def reset(self, **kwargs: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        observation, info = self.env.reset(**kwargs)
        self._frames.clear()
        self._frames.extend([observation["frame"]] * self.num_frames)
        return self._stacked(observation), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], Any, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._frames.append(observation["frame"])
        return self._stacked(observation), reward, terminated, truncated, info

    def _stacked(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        rest = {k: v for k, v in observation.items() if k != "frame"}
        return {"pixels": np.stack(self._frames), **rest}


class PadAction(gym.ActionWrapper):
    """Accepts a ``size``-dim action and passes on its first ``action_dim`` components.

    The rest are ignored entirely (even NaN there changes nothing), so one policy head
    serves every task; ``action_mask`` says which components a task uses.
    """

    def __init__(self, env: gym.Env, size: int = ACTION_SIZE) -> None:
        super().__init__(env)
        native = env.action_space.shape[0]
        self.size = _check_size("size", size, native)
        self._native = native
        self.action_space = spaces.Box(-1.0, 1.0, (self.size,), np.float32)
        self.action_mask = np.arange(self.size) < native
        task = getattr(env.unwrapped, "task", None)
        name = task.env_id if task is not None else type(env.unwrapped).__name__
        self._context = name
        self._hint = f" (the task uses the first {native} components, the rest are ignored)"

    def action(self, action: Any) -> np.ndarray:
        return check_action(action, self.size, self._context, self._hint)[: self._native]


class StackChannels(gym.ObservationWrapper):
    """Turns ``pixels`` of shape ``(k, H, W, C)`` into one ``(H, W, k * C)`` image.

    Frame ``i`` of the stack (oldest first) becomes channels ``[i * C, (i + 1) * C)``, so
    the oldest frame's RGB comes first. The result is an ordinary channels-last uint8
    image, which image libraries (stable-baselines3's ``NatureCNN``, ...) recognise.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = _check_dict_key(env, "pixels", "StackChannels")
        if len(space.shape) != 4:
            raise ValueError(
                f"StackChannels needs pixels of shape (frames, H, W, C), got {space.shape}"
            )
        frames, height, width, channels = space.shape
        self.observation_space = spaces.Dict(
            {
                **env.observation_space.spaces,
                "pixels": spaces.Box(0, 255, (height, width, frames * channels), np.uint8),
            }
        )

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        pixels = observation["pixels"]
        frames, height, width, channels = pixels.shape
        stacked = pixels.transpose(1, 2, 0, 3).reshape(height, width, frames * channels)
        return {**observation, "pixels": stacked}


class AddState(gym.ObservationWrapper):
    """Adds ``state``: the simulator's full observation (``env.unwrapped.state()``), float32.

    For privileged (state-based) agents and baselines; agents scored on pixels must not
    read it. What it holds depends on the benchmark: DMC, the suite's observation dict
    flattened in its own key order (exactly what the SAC experts read); MetaWorld, the
    39-dim observation with the goal position filled in; Adroit, the hand env's own
    observation vector.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if not isinstance(env.observation_space, spaces.Dict):
            raise ValueError(f"AddState needs a Dict observation, got {env.observation_space}")
        declared = getattr(env.unwrapped, "state_space", None)
        if not callable(getattr(env.unwrapped, "state", None)) or declared is None:
            raise ValueError(
                f"AddState needs a backend with state() and state_space, got {type(env.unwrapped)}"
            )
        self.observation_space = spaces.Dict(
            {
                **env.observation_space.spaces,
                "state": spaces.Box(-np.inf, np.inf, declared.shape, np.float32),
            }
        )

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        state = np.asarray(self.env.unwrapped.state(), dtype=np.float32).reshape(-1)
        return {**observation, "state": state}


class SuccessInfo(gym.Wrapper):
    """Copies ``info["success"]`` to ``info["is_success"]``, the key stable-baselines3 reads.

    Its ``Monitor``-based success rate and ``EvalCallback`` look for ``is_success``.
    """

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(**kwargs)
        return observation, self._with_is_success(info)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        return observation, reward, terminated, truncated, self._with_is_success(info)

    @staticmethod
    def _with_is_success(info: dict[str, Any]) -> dict[str, Any]:
        if "success" in info:
            info = {**info, "is_success": info["success"]}
        return info
