import numpy as np
import pytest

from conftest import make
from cortexmt.catalogue import get_task
from cortexmt.envs.experts.adroit import RelocateExpert

TASK = "adroit-relocate"


def _episode(env, expert: RelocateExpert, seed: int) -> tuple[np.ndarray, int]:
    """Runs one full episode; returns the actions taken and the number of successful steps."""
    env.reset(seed=seed)
    expert.reset()
    actions, successes, done = [], 0, False
    while not done:
        action = expert.act(env.unwrapped)
        actions.append(action)
        _, _, terminated, truncated, info = env.step(action)
        successes += info["success"]
        done = terminated or truncated
    return np.array(actions), successes


def _simulator_state(env) -> list[np.ndarray]:
    data = env.unwrapped.simulator.data
    return [data.qpos.copy(), data.qvel.copy(), data.ctrl.copy(), data.act.copy(), data.time]


def test_actions_are_native_sized_and_in_range():
    env = make(TASK, pixels=False)
    expert = RelocateExpert()
    env.reset(seed=0)
    expert.reset()
    for _ in range(40):
        action = expert.act(env.unwrapped)
        assert action.shape == (30,)
        assert np.all(np.isfinite(action))
        assert np.all((action >= -1.0) & (action <= 1.0))
        env.step(action)


def test_act_only_reads_the_simulator():
    env = make(TASK, pixels=False)
    expert = RelocateExpert()
    env.reset(seed=0)
    expert.reset()
    for _ in range(5):
        env.step(expert.act(env.unwrapped))
    before = _simulator_state(env)
    expert.act(env.unwrapped)
    for was, now in zip(before, _simulator_state(env), strict=True):
        np.testing.assert_array_equal(was, now)


def test_reset_makes_a_seed_replay_the_same_actions():
    env = make(TASK, pixels=False)
    expert = RelocateExpert()
    first, _ = _episode(env, expert, seed=3)
    second, _ = _episode(env, expert, seed=3)
    assert first.shape == (get_task(TASK).horizon, 30)
    np.testing.assert_array_equal(first, second)


def test_rejects_other_tasks():
    with pytest.raises(ValueError, match="adroit-relocate only"):
        RelocateExpert("adroit-pen")


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_relocates_the_ball_under_the_benchmark_rule(seed):
    """Success on more than ``min_success_steps`` of the 200 steps (the Adroit metric)."""
    env = make(TASK, pixels=False)
    _, successes = _episode(env, RelocateExpert(), seed)
    assert successes > get_task(TASK).metric.min_success_steps
