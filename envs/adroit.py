"""Adroit hand backend (gymnasium-robotics): proprio = the hand's joint positions.

Proprio stays unbounded (``check_env`` warns so): gymnasium-robotics declares the hand's
observation unbounded, and the joint ranges are soft limits that contacts push past (under
random actions relocate's thumb left its range by 0.37 rad), so they bound no observation.
Since every task shares the unified space, the unified proprio is unbounded for all 27.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from gymnasium_robotics.envs.adroit_hand.adroit_pen import AdroitHandPenEnv
from gymnasium_robotics.envs.adroit_hand.adroit_relocate import AdroitHandRelocateEnv

import cortexmt
from cortexmt.catalogue import TaskSpec
from cortexmt.envs.base import SimulatorEnv

# gymnasium-robotics' reward-function notice, which `import cortexmt` took off stderr:
# logged here, once per process, for those who turn INFO logging on.
for _notice in cortexmt._held_notices:
    logging.getLogger(__name__).info("gymnasium-robotics notice: %s", _notice)

_ENV_CLASSES = {
    "AdroitHandPen-v1": AdroitHandPenEnv,
    "AdroitHandRelocate-v1": AdroitHandRelocateEnv,
}


class AdroitEnv(SimulatorEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, task: TaskSpec, **kwargs: Any) -> None:
        super().__init__(task, **kwargs)
        try:
            env_class = _ENV_CLASSES[task.native_task]
        except KeyError:
            raise ValueError(f"no Adroit backend for {task.native_task!r}") from None
        self.simulator = env_class()

    def _reset_simulator(self, seed: int) -> np.ndarray:
        self._native_observation, _ = self.simulator.reset(seed=seed)
        return self._proprio()

    def _simulate(self, action: np.ndarray) -> tuple[float, bool, np.ndarray]:
        self._native_observation, reward, _, _, info = self.simulator.step(action)
        return float(reward), bool(info["success"]), self._proprio()

    def state(self) -> np.ndarray:
        return self._native_observation.copy()

    def _proprio(self) -> np.ndarray:
        return self.simulator.data.qpos[: self.task.proprio_dim].copy()

    def _mujoco(self) -> tuple[Any, Any]:
        return self.simulator.model, self.simulator.data

    def close(self) -> None:
        super().close()
        self.simulator.close()
