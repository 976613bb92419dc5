"""A privileged model-predictive expert for ``adroit-pen``.

Method: predictive sampling (random shooting around a warm-started plan) on the env's own
MuJoCo model. At every agent step the expert

1. reads the simulator's full physics state (read-only: ``mj_getState``);
2. perturbs its current plan of ``horizon`` native actions with smooth noise (Gaussian
   values at knots every ``knot_every`` steps, linearly interpolated), keeping the
   unperturbed plan as one of the ``samples`` candidates;
3. rolls every candidate out with ``mujoco.rollout`` on a private ``MjData`` (each action
   held for the env's 5 physics steps, as ``env.step`` does, so predictions are exact);
4. keeps the cheapest candidate as the new plan, returns its first action and shifts the
   plan by one step for the next call.

The cost is built from the benchmark's success test: per predicted step, the orientation
error ``1 - similarity`` plus a strongly weighted distance of the pen from its goal (the
pen starts at the goal, so this mostly means "do not throw it away"), a bonus for steps
that pass the test and a penalty for a dropped pen. The target orientation lives in the
model (``body_quat`` of the target body), which is why the env's own model is rolled out.

Measured (seeds 0-19, training range): 20/20 episodes succeed (at least 47 of the 100
steps successful, against the 21 needed), at about 17-20 s of CPU per episode on one
busy core (32 samples x 25 steps x 5 physics steps per agent step). Everything is
deterministic: the noise generator is reseeded by ``reset()``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout

from cortexmt.catalogue import get_task

#: MuJoCo steps per agent step (the gymnasium-robotics env's ``frame_skip``).
FRAME_SKIP = 5
#: ``mj_step`` computes positions before it integrates, so the env scores a step on the
#: state after its last-but-one physics step; the cost reads that same state.
SCORED_SUBSTEP = FRAME_SKIP - 2
#: The success test of ``AdroitHandPenEnv`` (distance in metres, axis dot product).
SUCCESS_DISTANCE = 0.075
SUCCESS_SIMILARITY = 0.95
#: Below this height the env counts the pen as dropped.
DROP_HEIGHT = 0.075
ACTION_SIZE = 24
#: The seed of the sampling noise, restored at every ``reset()``.
NOISE_SEED = 0

_STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
#: Layout of a FULLPHYSICS state: time, qpos (30), qvel (30).
_QPOS = slice(1, 31)
#: The pen's joints are the last six of qpos: three slides, then hinges about x, y, z.
_PEN_SLIDES = slice(24, 27)
_PEN_HINGE_X, _PEN_HINGE_Y = 27, 28


@dataclass(frozen=True)
class PlannerConfig:
    """Sampling and cost constants (tuned on training seeds 0-19 only)."""

    #: Candidate plans per agent step (the first is the unperturbed plan).
    samples: int = 32
    #: Agent steps looked ahead: 0.25 s, enough to see a reorientation under way.
    horizon: int = 25
    #: Agent steps between noise knots; smooth noise moves fingers coherently.
    knot_every: int = 5
    #: Standard deviation of the noise, in native action units ([-1, 1]).
    noise: float = 0.5
    weight_orientation: float = 1.0
    #: Large so that plans which flick the pen out of the hand lose (0.1 m costs as
    #: much as a full orientation error).
    weight_position: float = 10.0
    weight_success: float = 1.0
    weight_drop: float = 10.0


class PenExpert:
    """Plans on the backend's own simulator model; acts with native 24-dim actions."""

    def __init__(self, task: str = "adroit-pen", config: PlannerConfig | None = None) -> None:
        name = get_task(task).name
        if name != "adroit-pen":
            raise ValueError(f"PenExpert drives adroit-pen only, not {name}")
        self.config = config or PlannerConfig()
        self._scratch: mujoco.MjData | None = None
        self._scratch_model: mujoco.MjModel | None = None
        self.reset()

    def reset(self) -> None:
        """Forgets the plan and restarts the noise, so every episode is reproducible."""
        self._rng = np.random.default_rng(NOISE_SEED)
        self._plan: np.ndarray | None = None

    def act(self, backend) -> np.ndarray:
        """The native action, shape (24,), in [-1, 1], for the backend's current state."""
        sim = backend.simulator
        self._read_task(sim)
        cfg = self.config
        state = np.empty(mujoco.mj_stateSize(sim.model, _STATE_SPEC))
        mujoco.mj_getState(sim.model, sim.data, state, _STATE_SPEC)
        if self._plan is None:
            self._plan = np.zeros((cfg.horizon, ACTION_SIZE))
        candidates = np.clip(self._plan[None] + self._smooth_noise(), -1.0, 1.0)
        controls = np.repeat(sim.act_mean + candidates * sim.act_rng, FRAME_SKIP, axis=1)
        states, _ = rollout.rollout(
            sim.model, self._scratch, np.tile(state, (cfg.samples, 1)), controls
        )
        best = candidates[np.argmin(self._costs(states))]
        self._plan = np.concatenate([best[1:], best[-1:]])
        return best[0].copy()

    # -- the task, read from the model -----------------------------------------------

    def _read_task(self, sim) -> None:
        """Caches the pen's rest pose, the goal and the episode's target axis."""
        model = sim.model
        if self._scratch_model is not model:
            self._scratch = mujoco.MjData(model)
            self._scratch_model = model
        self._pen_rest_rotation = _rotation(model.body_quat[sim.obj_body_id])
        self._pen_rest_position = model.body_pos[sim.obj_body_id].copy()
        self._target_axis = _rotation(model.body_quat[sim.target_obj_body_id])[:, 2]
        self._goal = model.site_pos[sim.eps_ball_site_id].copy()

    def _pen_pose(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pen centre and unit axis (bottom to top site) from its joints, batched.

        The slides move the body along its rest frame; the hinges turn it about x, then
        y, then z of that frame, and the last turn leaves the pen's own axis alone.
        """
        position = self._pen_rest_position + qpos[..., _PEN_SLIDES] @ self._pen_rest_rotation.T
        ax, ay = qpos[..., _PEN_HINGE_X], qpos[..., _PEN_HINGE_Y]
        local_axis = np.stack([np.sin(ay), -np.sin(ax) * np.cos(ay), np.cos(ax) * np.cos(ay)], -1)
        return position, local_axis @ self._pen_rest_rotation.T

    # -- sampling and scoring ----------------------------------------------------------

    def _smooth_noise(self) -> np.ndarray:
        """Piecewise-linear noise (samples, horizon, 24); the first sample is zero."""
        cfg = self.config
        knots = cfg.horizon // cfg.knot_every + 1
        values = self._rng.normal(0.0, cfg.noise, (cfg.samples, knots, ACTION_SIZE))
        values[0] = 0.0
        where = np.arange(cfg.horizon) / cfg.knot_every
        left = np.floor(where).astype(int)
        right = np.minimum(left + 1, knots - 1)
        frac = (where - left)[None, :, None]
        return values[:, left] * (1.0 - frac) + values[:, right] * frac

    def _costs(self, states: np.ndarray) -> np.ndarray:
        """Summed cost of each rolled-out candidate, from the states the env would score."""
        cfg = self.config
        position, axis = self._pen_pose(states[:, SCORED_SUBSTEP::FRAME_SKIP, _QPOS])
        similarity = axis @ self._target_axis
        distance = np.linalg.norm(position - self._goal, axis=-1)
        success = (distance < SUCCESS_DISTANCE) & (similarity > SUCCESS_SIMILARITY)
        dropped = position[..., 2] < DROP_HEIGHT
        step_cost = (
            cfg.weight_orientation * (1.0 - similarity)
            + cfg.weight_position * distance
            + cfg.weight_drop * dropped
            - cfg.weight_success * success
        )
        return step_cost.sum(axis=1)


def _rotation(quat: np.ndarray) -> np.ndarray:
    matrix = np.empty(9)
    mujoco.mju_quat2Mat(matrix, quat)
    return matrix.reshape(3, 3)
