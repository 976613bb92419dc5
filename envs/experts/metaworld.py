"""MetaWorld experts: the library's scripted policies, made to keep success to the last step.

The scripted policies solve every task at some step, but CortexMT (like the paper) scores
success at the **last** step, and several policies undo their success afterwards (a door
swings back, a pressed handle sinks past its target, a puck is pushed on). The rule is not
changed; the behaviour after the first success is, per task, one of:

- ``continue``: keep running the scripted policy (buttons spring back if not held down);
- ``hold``: stop moving the arm, keep the gripper command;
- ``track``: servo the hand back to where it was at the first success;
- ``lift``: servo the hand 4 cm above that point (releases a handle before it over-travels).

The choice per task was measured on training-range seeds (0-24): see ``AFTER_SUCCESS``.
"""

from __future__ import annotations

import warnings
from typing import Literal

import numpy as np
from metaworld.policies import ENV_POLICY_MAP

from cortexmt.catalogue import get_task

AfterSuccess = Literal["continue", "hold", "track", "lift"]

AFTER_SUCCESS: dict[str, AfterSuccess] = {
    "metaworld-button-press-topdown": "continue",
    "metaworld-button-press-topdown-wall": "continue",
    "metaworld-handle-press": "lift",
    "metaworld-handle-press-side": "track",
}
DEFAULT_AFTER_SUCCESS: AfterSuccess = "hold"
_LIFT = np.array([0.0, 0.0, 0.04])
#: The scripted policies' own proportional gain for hand moves.
_GAIN = 25.0


class MetaWorldExpert:
    """Acts on one MetaWorld backend from its privileged state (goal included)."""

    def __init__(self, task: str, after_success: AfterSuccess | None = None) -> None:
        self.spec = get_task(task)
        if self.spec.benchmark != "metaworld":
            raise ValueError(f"{task} is not a MetaWorld task")
        self.policy = ENV_POLICY_MAP[self.spec.native_task]()
        self.after_success = after_success or AFTER_SUCCESS.get(
            self.spec.name, DEFAULT_AFTER_SUCCESS
        )
        self.reset()

    def reset(self) -> None:
        self._anchor: np.ndarray | None = None
        self._grip = self._last_grip = 0.0

    def act(self, backend) -> np.ndarray:
        """The native 4-dim action for the backend's current state."""
        state = backend.state()
        hand = state[:3]
        if self._anchor is None and backend.last_success:
            self._anchor, self._grip = hand.copy(), self._last_grip
        if self._anchor is None or self.after_success == "continue":
            with warnings.catch_warnings():
                # The policies warn when their gain exceeds the [-1, 1] action range;
                # clipping is by design.
                warnings.simplefilter("ignore", UserWarning)
                action = np.clip(self.policy.get_action(state), -1.0, 1.0)
            self._last_grip = float(action[3])
            return action
        if self.after_success == "hold":
            move = np.zeros(3)
        else:
            target = self._anchor + (_LIFT if self.after_success == "lift" else 0.0)
            move = np.clip(_GAIN * (target - hand), -1.0, 1.0)
        return np.array([*move, self._grip])
