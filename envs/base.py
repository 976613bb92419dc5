"""What every simulator backend shares: spaces, seeding, action checks and frames.

A backend is a native-sized Gymnasium env: its action has the task's own ``action_dim``
components, its observation is ``{"frame": (H, W, 3) uint8, "proprio": (proprio_dim,)}``.
The wrappers in :mod:`cortexmt.wrappers` turn it into the unified interface. That wrapped
env, what ``gym.make`` returns, is the contract agents and checkers see; ``env.unwrapped`` is
this native backend, whose spaces differ (``check_env(env.unwrapped)`` checks the backend).

A backend's proprio bounds are the simulator's own where it declares bounds its
observations keep (MetaWorld's hand box and gripper range), else unbounded (Adroit: see its
backend). The unified env's proprio is unbounded for every task: all 27 share one space,
which must hold Adroit's (:class:`~cortexmt.wrappers.PadProprio`).
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from cortexmt.catalogue import DEFAULT_OBSERVATION, ObservationConfig, TaskSpec
from cortexmt.rendering import FrameRenderer
from cortexmt.wrappers import check_action

# Simulator seeds are drawn from the env's generator, so `reset(seed=s)` fixes a whole
# sequence of episodes and a reset without a seed continues it.
_SEED_BOUND = 2**31 - 1


class SimulatorEnv(gym.Env):
    """Base class of the three backends; subclasses drive their simulator."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: TaskSpec,
        observation: ObservationConfig = DEFAULT_OBSERVATION,
        pixels: bool = True,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task = task
        self.pixels = pixels
        self.render_mode = render_mode
        #: The scale of the frames (render size, centre crop).
        self.observation_config = observation
        self.action_space = spaces.Box(-1.0, 1.0, (task.action_dim,), np.float32)
        components = {"proprio": spaces.Box(-np.inf, np.inf, (task.proprio_dim,), np.float32)}
        if pixels:
            size = observation.image_size
            components["frame"] = spaces.Box(0, 255, (size, size, 3), np.uint8)
        self.observation_space = spaces.Dict(components)
        self._renderer: FrameRenderer | None = None
        self._last_frame: np.ndarray | None = None
        self._needs_reset = True
        #: The seed the simulator's episode was started from (drawn at each reset).
        self.simulator_seed: int | None = None
        #: Whether the last step solved the task (read by privileged experts).
        self.last_success = False

    # --- what a backend implements ----------------------------------------------------

    def _bound_proprio(self, low: np.ndarray, high: np.ndarray) -> None:
        """Declares the simulator's bounds of the native proprio vector (they replace the
        unbounded default); float32, as the observations are."""
        shape = (self.task.proprio_dim,)
        proprio = spaces.Box(
            np.asarray(low, np.float32), np.asarray(high, np.float32), shape, np.float32
        )
        self.observation_space = spaces.Dict({**self.observation_space.spaces, "proprio": proprio})

    @abstractmethod
    def _reset_simulator(self, seed: int) -> np.ndarray:
        """Starts an episode from ``seed``; returns the native proprio vector."""

    @abstractmethod
    def _simulate(self, action: np.ndarray) -> tuple[float, bool, np.ndarray]:
        """Applies ``action`` for one simulator step; returns (reward, success, proprio)."""

    @abstractmethod
    def _mujoco(self) -> tuple[Any, Any]:
        """The ``(MjModel, MjData)`` pair to render."""

    @abstractmethod
    def state(self) -> np.ndarray:
        """The simulator's full low-dimensional observation, for privileged experts only."""

    @property
    def state_space(self) -> spaces.Box:
        """The space of :meth:`state` as it is handed on (float32), known before a reset:
        the gymnasium simulator's own observation space (Adroit, MetaWorld)."""
        return spaces.Box(-np.inf, np.inf, self.simulator.observation_space.shape, np.float32)

    # --- the gymnasium API --------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self.simulator_seed = int(self.np_random.integers(_SEED_BOUND))
        proprio = self._reset_simulator(self.simulator_seed)
        self._needs_reset = False
        self.last_success = False
        return self._observe(proprio), {"success": False, "reward": 0.0}

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise ResetNeeded(f"{self.task.env_id}: call reset() before step()")
        action = check_action(action, self.task.action_dim, f"{self.task.env_id} (native)")
        if not np.all(np.isfinite(action)):
            bad = np.flatnonzero(~np.isfinite(action)).tolist()
            raise ValueError(
                f"{self.task.env_id}: action has non-finite values in components {bad}"
            )
        # Documented contract: out-of-range components are clipped to [-1, 1].
        action = np.clip(action, -1.0, 1.0)
        reward, success = 0.0, False
        for _ in range(self.task.action_repeat):
            step_reward, success, proprio = self._simulate(action)
            reward += step_reward
        self.last_success = bool(success)
        info = {"success": self.last_success, "reward": float(reward)}
        return self._observe(proprio), float(reward), False, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self._last_frame is None:
            self._last_frame = self._render_frame()
        return self._last_frame

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- helpers ------------------------------------------------------------------------

    def _observe(self, proprio: np.ndarray) -> dict[str, np.ndarray]:
        observation = {"proprio": np.asarray(proprio, dtype=np.float32).reshape(-1)}
        self._last_frame = None
        if self.pixels:
            self._last_frame = self._render_frame()
            observation["frame"] = self._last_frame
        return observation

    @property
    def mujoco_model(self):
        """The ``MjModel`` that is rendered: the names behind :meth:`segmentation`'s ids."""
        return self._mujoco()[0]

    def segmentation(self) -> np.ndarray:
        """The current frame's segmentation, pixel for pixel (:meth:`FrameRenderer.segment`):
        ``(H, W, 2)`` int32 object id and ``mjtObj`` type, ``-1`` where nothing is drawn."""
        if self._needs_reset:
            raise ResetNeeded(f"{self.task.env_id}: call reset() before segmentation()")
        model, data = self._mujoco()
        return self._frame_renderer(model).segment(data)

    def _render_frame(self) -> np.ndarray:
        model, data = self._mujoco()
        return self._frame_renderer(model).render(data)

    def _frame_renderer(self, model) -> FrameRenderer:
        if self._renderer is None:
            self._renderer = FrameRenderer(
                model, self.task.camera, self.task.render, self.observation_config
            )
        return self._renderer
