"""Adroit relocate expert: a phased, privileged controller that picks up the ball and holds it
on the target.

The arm is steered by the palm's grasp site (``S_grasp``), which sits where a grasped ball's
centre ends up. Each step, damped least squares on the site's Jacobian turns the site's
position error into a joint step for the three arm slides and the arm's pitch hinge
(``ARRx``: the vertical slide cannot go below its start, so only pitching the forearm gets
the palm down to the ball). A computed-torque law then turns that joint step into position
servo commands, so the heavy, lightly damped arm moves in a few steps without ringing.

The phases, in order:

1. ``approach``: fingers open, move the site to ``HOVER_HEIGHT`` above the ball; the lead
   of the target is capped so the arm does not hit the ball on the way.
2. ``descend``: once over the ball (or stopped at the edge of the arm's reach), lower the
   site onto the ball's centre.
3. ``close``: hold the arm still and ramp the fingers and thumb into the grasp pose; the
   fingers wrap the ball's far side and the thumb comes in under the palm.
4. ``carry``: keep the grip and move the site by the ball-to-target offset, so the ball
   (not the palm) goes to the target; the same law then holds it there to the end.

Gains and thresholds were tuned on training-range seeds (0-99) only.
"""

from __future__ import annotations

import mujoco
import numpy as np

#: Arm joints the controller drives: ARTx, ARTy, ARTz, ARRx, ARRy, ARRz.
ARM = np.arange(6)
#: The joints inverse kinematics may use (three slides and the pitch hinge); yaw and roll
#: are held at zero so the palm stays level.
IK_JOINTS = np.arange(4)
#: Damping of the least-squares solve: keeps steps bounded near singular poses.
IK_DAMPING = 0.02
#: Joint steps stop this far inside a joint's range (its soft limit acts 0.01 inside).
LIMIT_MARGIN = 0.015
#: Natural frequency (rad/s) of the critically damped arm loop; higher rings on contact.
OMEGA = 20.0

#: Site height above the ball while lining up (m).
HOVER_HEIGHT = 0.07
#: Site height above the ball's centre at the grasp (m).
GRASP_HEIGHT = 0.005
#: Horizontal error below which the hand counts as over the ball (m).
ALIGN_TOLERANCE = 0.01
#: Height error allowed when the descent starts (m).
HOVER_TOLERANCE = 0.03
#: Approach steps before a stopped arm counts as at the limit of its reach.
MIN_APPROACH_STEPS = 15
#: Arm joint speed below which the arm counts as stopped.
STALL_SPEED = 0.02
#: Distance to the grasp point that ends the descent (m) ...
REACH_TOLERANCE = 0.01
#: ... or this many descent steps, whichever comes first.
MAX_DESCEND_STEPS = 25
#: Steps to ramp the hand from open to the grasp pose, then steps to let the grip settle.
CLOSE_STEPS = 20
SETTLE_STEPS = 5
#: Farthest the commanded site may lead the actual site (m): caps the arm's speed.
LEAD = 0.15

#: Grasp pose of each finger's (J3, J2, J1, J0): no spread, the base joints flexed hardest.
FINGER_GRASP = (0.0, 1.4, 1.0, 0.8)
#: Grasp pose of the thumb's (J4, J3, J2, J1, J0): turned under the palm, its tip curled hard
#: enough to stop the ball rolling out towards the wrist during the carry.
THUMB_GRASP = (0.4, 1.3, 0.2, 0.8, -0.7)


def _grasp_pose() -> np.ndarray:
    """Servo targets of the 30 actuators with the hand closed (arm and wrist at zero)."""
    pose = np.zeros(30)
    for first in (8, 12, 16, 21):  # forefinger, middle, ring, little (after LFJ4 at 20)
        pose[first : first + 4] = FINGER_GRASP
    pose[25:30] = THUMB_GRASP
    return pose


GRASP_POSE = _grasp_pose()


class RelocateExpert:
    """Scripted expert for ``adroit-relocate``; reads the ball and target from the simulator."""

    def __init__(self, task: str = "adroit-relocate") -> None:
        if task != "adroit-relocate":
            raise ValueError(f"RelocateExpert drives adroit-relocate only, not {task}")
        self.task = task
        self.reset()

    def reset(self) -> None:
        self.phase = "approach"
        self._phase_steps = 0
        self._hold: np.ndarray | None = None

    def act(self, backend) -> np.ndarray:
        """The native 30-dim action for the backend's current state."""
        sim = backend.simulator
        model, data = sim.model, sim.data
        site = data.site("S_grasp").xpos.copy()
        ball = data.body("Object").xpos.copy()
        goal = data.site("target").xpos.copy()
        target, closed = self._plan(site, ball, goal, data)
        ctrl = closed * GRASP_POSE
        ctrl[ARM] = _arm_ctrl(model, data, _lead(site, target, self.phase))
        return np.clip((ctrl - sim.act_mean) / sim.act_rng, -1.0, 1.0)

    def _plan(self, site, ball, goal, data) -> tuple[np.ndarray, float]:
        """Advances the phase; returns the site's target and how far the hand is closed."""
        grasp = ball + np.array([0.0, 0.0, GRASP_HEIGHT])
        self._phase_steps += 1
        if self.phase == "approach":
            error = grasp + np.array([0.0, 0.0, HOVER_HEIGHT]) - site
            if self._over_ball(error, data):
                self._enter("descend")
            else:
                return site + error, 0.0
        if self.phase == "descend":
            if (
                np.linalg.norm(grasp - site) < REACH_TOLERANCE
                or self._phase_steps > MAX_DESCEND_STEPS
            ):
                self._enter("close")
                self._hold = grasp
            else:
                return grasp, 0.0
        if self.phase == "close":
            if self._phase_steps < CLOSE_STEPS + SETTLE_STEPS:
                return self._hold, min(1.0, self._phase_steps / CLOSE_STEPS)
            self._enter("carry")
        return site + (goal - ball), 1.0

    def _over_ball(self, error: np.ndarray, data) -> bool:
        """Whether the hover point is reached, or the arm has stopped short at its reach."""
        aligned = np.linalg.norm(error[:2]) < ALIGN_TOLERANCE
        stalled = (
            self._phase_steps > MIN_APPROACH_STEPS
            and np.linalg.norm(data.qvel[IK_JOINTS]) < STALL_SPEED
        )
        return (aligned or stalled) and abs(error[2]) < HOVER_TOLERANCE

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self._phase_steps = 1


def _lead(site: np.ndarray, target: np.ndarray, phase: str) -> np.ndarray:
    """The target, pulled to within ``LEAD`` of the site while the arm travels."""
    step = target - site
    distance = np.linalg.norm(step)
    if phase in ("approach", "carry") and distance > LEAD:
        return site + step * (LEAD / distance)
    return target


def _ik_step(model, data, error: np.ndarray) -> np.ndarray:
    """Joint step of ``IK_JOINTS`` that moves the grasp site by ``error``.

    Damped least squares; a joint whose step would leave its range is clamped there and
    the rest of the error is solved again with the others (the vertical slide rests on its
    lower limit, and the pitch hinge must take over the descent).
    """
    jac = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jac, None, model.site("S_grasp").id)
    jac = jac[:, IK_JOINTS]
    q = data.qpos[IK_JOINTS]
    low = model.jnt_range[IK_JOINTS, 0] + LIMIT_MARGIN
    high = model.jnt_range[IK_JOINTS, 1] - LIMIT_MARGIN
    free = np.ones(len(IK_JOINTS), bool)
    step = np.zeros(len(IK_JOINTS))
    for _ in IK_JOINTS:
        rest = error - jac[:, ~free] @ step[~free]
        j = jac[:, free]
        step[free] = j.T @ np.linalg.solve(j @ j.T + IK_DAMPING**2 * np.eye(3), rest)
        out = free & ((q + step < low) | (q + step > high))
        if not out.any():
            break
        step[out] = np.clip(q[out] + step[out], low[out], high[out]) - q[out]
        free &= ~out
    return step


def _arm_ctrl(model, data, site_target: np.ndarray) -> np.ndarray:
    """Servo commands of the six arm actuators that move the grasp site to ``site_target``.

    The servos (force = gain * ctrl + bias * q) are inverted for a computed-torque law:
    the arm's inertia times a critically damped acceleration towards the IK step, plus
    gravity and the joints' own damping, so the arm's 5 kg does not swing.
    """
    step = np.zeros(len(ARM))
    step[IK_JOINTS] = _ik_step(model, data, site_target - data.site("S_grasp").xpos)
    step[len(IK_JOINTS) :] = -data.qpos[ARM[len(IK_JOINTS) :]]
    inertia = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, inertia, data.qM)
    qvel = data.qvel[ARM]
    accel = OMEGA**2 * step - 2.0 * OMEGA * qvel
    force = inertia[ARM][:, ARM] @ accel + model.dof_damping[ARM] * qvel + data.qfrc_bias[ARM]
    gain = model.actuator_gainprm[ARM, 0]
    bias = model.actuator_biasprm[ARM, 1]
    return (force - bias * data.qpos[ARM]) / gain
