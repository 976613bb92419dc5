"""MetaWorld v3 backend: a Sawyer arm, 4-dim action, proprio = hand xyz + gripper."""

from __future__ import annotations

from typing import Any

import numpy as np
from metaworld.env_dict import ALL_V3_ENVIRONMENTS

from cortexmt.catalogue import TaskSpec
from cortexmt.envs.base import SimulatorEnv


class MetaWorldEnv(SimulatorEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 80}

    def __init__(self, task: TaskSpec, **kwargs: Any) -> None:
        super().__init__(task, **kwargs)
        try:
            env_class = ALL_V3_ENVIRONMENTS[task.native_task]
        except KeyError:
            raise ValueError(f"MetaWorld v3 has no environment {task.native_task!r}") from None
        self.simulator = env_class()
        # Goals and object positions vary between resets (as CortexBench), drawn from the
        # simulator's own seeded generator rather than numpy's global one.
        self.simulator._freeze_rand_vec = False
        self.simulator.seeded_rand_vec = True
        self.simulator._partially_observable = True
        self.simulator._set_task_called = True
        self.simulator.max_path_length = task.horizon
        # MetaWorld's own bounds of hand xyz and gripper opening (`obs[:4]`), which its
        # observations keep (the arm's target is clipped inside them).
        native = self.simulator.observation_space
        self._bound_proprio(native.low[: task.proprio_dim], native.high[: task.proprio_dim])

    def _reset_simulator(self, seed: int) -> np.ndarray:
        self.simulator.seed(seed)
        self._native_observation, _ = self.simulator.reset()
        return self._proprio(self._native_observation)

    def _simulate(self, action: np.ndarray) -> tuple[float, bool, np.ndarray]:
        observation, reward, _, _, info = self.simulator.step(action.astype(np.float32))
        self._native_observation = observation
        return float(reward), bool(info["success"]), self._proprio(observation)

    def state(self) -> np.ndarray:
        """MetaWorld's 39-dim observation with the goal filled in (agents never see it)."""
        state = self._native_observation.copy()
        state[-3:] = self.simulator._get_pos_goal()
        return state

    def _proprio(self, observation: np.ndarray) -> np.ndarray:
        # Taken from the step's observation: calling `_get_obs()` again would advance
        # MetaWorld's internal frame buffer.
        return observation[: self.task.proprio_dim]

    def _mujoco(self) -> tuple[Any, Any]:
        return self.simulator.model, self.simulator.data

    def close(self) -> None:
        super().close()
        self.simulator.close()
