"""dm-control suite backend: state-free (no proprio), action repeat 2, return-scored."""

from __future__ import annotations

from typing import Any

import numpy as np
from dm_control import suite
from gymnasium import spaces

from cortexmt.catalogue import TaskSpec
from cortexmt.envs.base import SimulatorEnv


class DMCEnv(SimulatorEnv):
    def __init__(self, task: TaskSpec, **kwargs: Any) -> None:
        super().__init__(task, **kwargs)
        domain, name = task.native_task.split("/")
        self.simulator = suite.load(domain, name, task_kwargs={"random": 0})
        spec = self.simulator.action_spec()
        if (
            spec.shape != (task.action_dim,)
            or np.any(spec.minimum != -1)
            or np.any(spec.maximum != 1)
        ):
            raise ValueError(
                f"{task.native_task}: expected a [-1, 1]^{task.action_dim} action, "
                f"got shape {spec.shape} in [{spec.minimum}, {spec.maximum}]"
            )
        control_rate = 1.0 / self.simulator.control_timestep()
        self.metadata = {**self.metadata, "render_fps": round(control_rate / task.action_repeat)}

    def _reset_simulator(self, seed: int) -> np.ndarray:
        # The suite draws its initial state from the task's RandomState.
        self.simulator.task._random = np.random.RandomState(seed)
        self._time_step = self.simulator.reset()
        return np.zeros(0)

    def _simulate(self, action: np.ndarray) -> tuple[float, bool, np.ndarray]:
        self._time_step = self.simulator.step(action)
        return float(self._time_step.reward or 0.0), False, np.zeros(0)

    @property
    def state_space(self) -> spaces.Box:
        size = sum(int(np.prod(s.shape)) for s in self.simulator.observation_spec().values())
        return spaces.Box(-np.inf, np.inf, (size,), np.float32)

    def state(self) -> np.ndarray:
        """The suite's observation dict, flattened in its own key order."""
        parts = [
            np.asarray(v, dtype=np.float64).ravel() for v in self._time_step.observation.values()
        ]
        return np.concatenate(parts)

    def _mujoco(self) -> tuple[Any, Any]:
        return self.simulator.physics.model.ptr, self.simulator.physics.data.ptr

    def close(self) -> None:
        super().close()
        self.simulator.close()
