import mujoco
import numpy as np
import pytest

from conftest import make
from cortexmt.envs.experts.adroit_pen import ACTION_SIZE, PenExpert

TASK = "adroit-pen"
_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


def _physics_state(sim) -> np.ndarray:
    state = np.empty(mujoco.mj_stateSize(sim.model, _FULL))
    mujoco.mj_getState(sim.model, sim.data, state, _FULL)
    return state


def _step(env, native: np.ndarray) -> dict:
    action = np.zeros(env.action_space.shape)
    action[:ACTION_SIZE] = native
    return env.step(action)[-1]


@pytest.fixture
def env():
    env = make(TASK, pixels=False)
    yield env
    env.close()


def test_action_is_native_and_in_range(env):
    env.reset(seed=0)
    action = PenExpert().act(env.unwrapped)
    assert action.shape == (ACTION_SIZE,)
    assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)


def test_acting_leaves_the_simulator_alone(env):
    env.reset(seed=1)
    sim = env.unwrapped.simulator
    expert = PenExpert()
    for _ in range(2):
        before, quat = _physics_state(sim), sim.model.body_quat.copy()
        action = expert.act(env.unwrapped)
        np.testing.assert_array_equal(_physics_state(sim), before)
        np.testing.assert_array_equal(sim.model.body_quat, quat)
        _step(env, action)


def test_same_seed_gives_the_same_actions(env):
    expert = PenExpert()
    runs = []
    for _ in range(2):
        env.reset(seed=3)
        expert.reset()
        actions = []
        for _ in range(5):
            actions.append(expert.act(env.unwrapped))
            _step(env, actions[-1])
        runs.append(np.array(actions))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_pen_pose_matches_the_env_sites(env):
    """The planner's closed-form pen pose agrees with MuJoCo's kinematics."""
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(15):
        _step(env, rng.uniform(-1, 1, ACTION_SIZE))
    sim = env.unwrapped.simulator
    data = mujoco.MjData(sim.model)
    mujoco.mj_setState(sim.model, data, _physics_state(sim), _FULL)
    mujoco.mj_kinematics(sim.model, data)
    expert = PenExpert()
    expert._read_task(sim)
    position, axis = expert._pen_pose(data.qpos.copy())
    top, bottom = data.site_xpos[sim.obj_t_site_id], data.site_xpos[sim.obj_b_site_id]
    np.testing.assert_allclose(position, data.xpos[sim.obj_body_id], atol=1e-9)
    np.testing.assert_allclose(axis, (top - bottom) / np.linalg.norm(top - bottom), atol=1e-9)
    target = data.site_xpos[sim.tar_t_site_id] - data.site_xpos[sim.tar_b_site_id]
    np.testing.assert_allclose(expert._target_axis, target / np.linalg.norm(target), atol=1e-9)


def test_rejects_other_tasks():
    with pytest.raises(ValueError, match="adroit-pen only"):
        PenExpert("adroit-relocate")


@pytest.mark.slow
def test_expert_solves_a_training_episode(env):
    """Seed 0 needs a reorientation of about 125 degrees; the benchmark needs > 20 steps."""
    env.reset(seed=0)
    expert = PenExpert()
    successes = sum(_step(env, expert.act(env.unwrapped))["success"] for _ in range(100))
    assert successes > 20
