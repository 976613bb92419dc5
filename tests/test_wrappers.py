"""The wrappers on a fake backend whose frames and proprio encode the step count."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from cortexmt.wrappers import PadAction, PadProprio, StackFrames, check_action


class CountingEnv(gym.Env):
    """Frame t is filled with t; proprio is (t, t + 0.5); the last action is kept."""

    def __init__(self, action_dim: int = 2, proprio_dim: int = 2) -> None:
        self.action_space = spaces.Box(-1, 1, (action_dim,), np.float32)
        self.observation_space = spaces.Dict(
            {
                "frame": spaces.Box(0, 255, (4, 4, 3), np.uint8),
                "proprio": spaces.Box(-np.inf, np.inf, (proprio_dim,), np.float32),
            }
        )
        self.t = 0
        self.last_action = None

    def _observation(self):
        proprio = self.t + np.arange(self.observation_space["proprio"].shape[0]) / 2
        return {
            "frame": np.full((4, 4, 3), self.t, np.uint8),
            "proprio": proprio.astype(np.float32),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._observation(), {}

    def step(self, action):
        self.last_action = np.asarray(action)
        self.t += 1
        return self._observation(), 0.0, False, False, {}


def test_stack_is_oldest_first_and_filled_with_the_first_frame_at_reset():
    env = StackFrames(CountingEnv(), num_frames=3)
    observation, _ = env.reset()
    assert observation["pixels"].shape == (3, 4, 4, 3)
    assert observation["pixels"][:, 0, 0, 0].tolist() == [0, 0, 0]
    assert "frame" not in observation
    seen = []
    for _ in range(4):
        observation, *_ = env.step(np.zeros(2))
        seen.append(observation["pixels"][:, 0, 0, 0].tolist())
    assert seen == [[0, 0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4]]
    observation, _ = env.reset()
    assert observation["pixels"][:, 0, 0, 0].tolist() == [0, 0, 0]
    assert env.observation_space.contains(observation)


def test_proprio_is_zero_padded():
    env = PadProprio(CountingEnv(proprio_dim=2), size=5)
    env.reset()
    observation, *_ = env.step(np.zeros(2))
    assert observation["proprio"].tolist() == [1.0, 1.5, 0.0, 0.0, 0.0]
    assert env.observation_space["proprio"].shape == (5,)


def test_padded_action_passes_the_first_components_only():
    inner = CountingEnv(action_dim=2)
    env = PadAction(inner, size=6)
    env.reset()
    env.step([0.1, -0.2, np.nan, np.inf, 7.0, -7.0])
    assert inner.last_action.tolist() == [0.1, -0.2]
    assert env.action_mask.tolist() == [True, True, False, False, False, False]


@pytest.mark.parametrize("bad", [np.zeros(5), np.zeros(2), np.zeros((6, 1)), 0.0])
def test_padded_action_of_the_wrong_shape_is_rejected(bad):
    env = PadAction(CountingEnv(action_dim=2), size=6)
    env.reset()
    with pytest.raises(ValueError, match=r"expects an action of shape \(6,\).*first 2 components"):
        env.step(bad)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: StackFrames(CountingEnv(), num_frames=0), "num_frames must be an int >= 1"),
        (lambda: StackFrames(CountingEnv(), num_frames=2.5), "num_frames must be an int >= 1"),
        (lambda: PadProprio(CountingEnv(proprio_dim=3), size=2), "size must be an int >= 3"),
        (lambda: PadAction(CountingEnv(action_dim=4), size=3), "size must be an int >= 4"),
        (lambda: StackFrames(gym.make("CartPole-v1")), "needs a Dict observation with key 'frame'"),
    ],
)
def test_wrapper_arguments_are_validated(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_check_action_names_expected_and_given_shapes():
    with pytest.raises(ValueError, match=r"thing expects an action of shape \(3,\), got \(2,\)"):
        check_action([1, 2], 3, "thing")
    assert check_action((1, 2, 3), 3, "thing").dtype == np.float64
