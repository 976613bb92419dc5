"""Each backend against its simulator driven directly, from the same simulator seed."""

import gymnasium as gym
import numpy as np
from dm_control import suite

from conftest import make


def _actions(steps, dim, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (steps, dim))


def test_adroit_proprio_is_the_native_hand_qpos():
    env = make("adroit-relocate", pixels=False)
    observation, _ = env.reset(seed=5)
    native = gym.make("AdroitHandRelocate-v1")
    native_observation, _ = native.reset(seed=env.unwrapped.simulator_seed)
    # The native observation starts with the 30 hand joint positions (qpos[:-6]).
    np.testing.assert_array_equal(
        observation["proprio"], native_observation[:30].astype(np.float32)
    )
    for action in _actions(10, 30):
        observation, reward, *_ = env.step(action)
        native_observation, native_reward, *_ = native.step(action)
        np.testing.assert_array_equal(
            observation["proprio"], native_observation[:30].astype(np.float32)
        )
        assert reward == native_reward


def test_adroit_pen_proprio_is_24_joints_then_zeros():
    env = make("adroit-pen", pixels=False)
    env.reset(seed=0)
    observation, *_ = env.step(np.full(30, 0.3))
    hand = env.unwrapped.simulator.data.qpos[:24].astype(np.float32)
    np.testing.assert_array_equal(observation["proprio"][:24], hand)
    assert not observation["proprio"][24:].any()


def test_metaworld_proprio_is_hand_position_and_gripper():
    env = make("metaworld-assembly", pixels=False)
    env.reset(seed=0)
    for action in _actions(5, 30):
        observation, *_ = env.step(action)
        simulator = env.unwrapped.simulator
        np.testing.assert_allclose(
            observation["proprio"][:3], simulator.get_endeff_pos(), atol=1e-6
        )
        assert 0.0 <= observation["proprio"][3] <= 1.0
        assert not observation["proprio"][4:].any()


def test_dmc_repeats_each_action_twice_and_sums_the_reward():
    env = make("dmc-walker-walk", pixels=False)
    observation, _ = env.reset(seed=3)
    assert not observation["proprio"].any()
    native = suite.load("walker", "walk", task_kwargs={"random": env.unwrapped.simulator_seed})
    native.reset()
    for action in _actions(5, 30):
        _, reward, *_ = env.step(action)
        expected = sum(native.step(action[:6]).reward for _ in range(2))
        assert reward == expected
    np.testing.assert_array_equal(
        env.unwrapped.simulator.physics.data.qpos, native.physics.data.qpos
    )
