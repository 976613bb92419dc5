"""The wrappers on a fake backend whose frames and proprio encode the step count, then the
make-time options that apply them, through ``gym.make``."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import cortexmt
from conftest import ONE_PER_BENCHMARK, TEST_IMAGE_SIZE, make, rollout
from cortexmt.wrappers import (
    AddState,
    PadAction,
    PadProprio,
    StackChannels,
    StackFrames,
    SuccessInfo,
    check_action,
)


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


class SuccessfulStateEnv(CountingEnv):
    """Succeeds on even steps; its state is (t, -t, 2t) and declared by ``state_space``."""

    state_space = spaces.Box(-np.inf, np.inf, (3,), np.float64)

    def state(self):
        return np.array([self.t, -self.t, 2 * self.t], np.float64)

    def reset(self, *, seed=None, options=None):
        observation, _ = super().reset(seed=seed)
        return observation, {"success": False}

    def step(self, action):
        observation, *rest, _ = super().step(action)
        return observation, *rest, {"success": self.t % 2 == 0, "reward": 0.0}


def test_channel_stack_puts_the_oldest_frame_in_the_first_channels():
    env = StackChannels(StackFrames(CountingEnv(), num_frames=3))
    assert env.observation_space["pixels"] == spaces.Box(0, 255, (4, 4, 9), np.uint8)
    assert env.observation_space["proprio"] == CountingEnv().observation_space["proprio"]
    observation, _ = env.reset()
    assert observation["pixels"].shape == (4, 4, 9)
    assert not observation["pixels"].any()
    for _ in range(3):
        observation, *_ = env.step(np.zeros(2))
    assert observation["pixels"][2, 1].tolist() == [1] * 3 + [2] * 3 + [3] * 3
    assert observation["proprio"].tolist() == [3.0, 3.5]
    assert env.observation_space.contains(observation)


def test_success_is_copied_to_is_success():
    env = SuccessInfo(SuccessfulStateEnv())
    _, info = env.reset()
    assert info == {"success": False, "is_success": False}
    for _ in range(3):
        *_, info = env.step(np.zeros(2))
        assert info["is_success"] == info["success"] == (env.unwrapped.t % 2 == 0)


def test_state_key_is_the_backend_state_as_float32():
    env = AddState(SuccessfulStateEnv())
    assert env.observation_space["state"] == spaces.Box(-np.inf, np.inf, (3,), np.float32)
    env.reset()
    observation, *_ = env.step(np.zeros(2))
    assert observation["state"].dtype == np.float32
    assert observation["state"].tolist() == [1.0, -1.0, 2.0]
    assert observation["proprio"].tolist() == [1.0, 1.5]
    assert env.observation_space.contains(observation)


@pytest.mark.parametrize(
    "make_wrapper, message",
    [
        (lambda: StackChannels(CountingEnv()), "needs a Dict observation with key 'pixels'"),
        (lambda: AddState(CountingEnv()), "needs a backend with state()"),
        (lambda: AddState(gym.make("CartPole-v1")), "needs a Dict observation"),
    ],
)
def test_new_wrapper_arguments_are_validated(make_wrapper, message):
    with pytest.raises(ValueError, match=message):
        make_wrapper()


# --- the make-time options, through gym.make ------------------------------------------


def test_default_layout_is_unchanged():
    env = make("dmc-reacher-easy")
    size = TEST_IMAGE_SIZE
    assert env.observation_space["pixels"] == spaces.Box(0, 255, (3, size, size, 3), np.uint8)
    assert set(env.observation_space.spaces) == {"pixels", "proprio"}
    observation, _ = env.reset(seed=0)
    assert set(observation) == {"pixels", "proprio"}
    env.close()


@pytest.mark.parametrize("task", ONE_PER_BENCHMARK)
def test_channel_layout_holds_the_same_frames(task, random_actions):
    actions = random_actions(4, seed=3)
    frames, channels = (
        rollout(make(task, pixel_layout=layout), seed=5, actions=actions)
        for layout in ("frames", "channels")
    )
    size = TEST_IMAGE_SIZE
    for stack, image in zip(frames["pixels"], channels["pixels"], strict=True):
        assert image.shape == (size, size, 9) and image.dtype == np.uint8
        for i in range(3):
            np.testing.assert_array_equal(image[..., 3 * i : 3 * i + 3], stack[i])
    np.testing.assert_array_equal(np.array(frames["proprio"]), np.array(channels["proprio"]))
    env = make(task, pixel_layout="channels")
    assert env.observation_space["pixels"] == spaces.Box(0, 255, (size, size, 9), np.uint8)
    env.close()


@pytest.mark.parametrize(
    "task",  # the layout is the wrappers' (one backend quick, the others slow: 3-5 s each)
    [
        t if t.startswith("dmc") else pytest.param(t, marks=pytest.mark.slow)
        for t in ONE_PER_BENCHMARK
    ],
)
def test_frame_layout_is_the_newest_frame_of_the_stack(task, random_actions):
    """``pixel_layout="frame"``: what a dataset stores per step, what its recovered env emits."""
    size = TEST_IMAGE_SIZE
    stacked, single = make(task), make(task, pixel_layout="frame")
    assert set(single.observation_space.spaces) == {"frame", "proprio"}
    assert single.observation_space["frame"] == spaces.Box(0, 255, (size, size, 3), np.uint8)
    assert single.observation_space["proprio"] == stacked.observation_space["proprio"]
    pairs = [(stacked.reset(seed=5)[0], single.reset(seed=5)[0])]
    for action in random_actions(3, seed=3):
        pairs.append((stacked.step(action)[0], single.step(action)[0]))
    for stack, one in pairs:
        np.testing.assert_array_equal(one["frame"], stack["pixels"][-1])
        np.testing.assert_array_equal(one["proprio"], stack["proprio"])
        assert single.observation_space.contains(one)
    stacked.close()
    single.close()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (
            {"pixel_layout": "chw"},
            r"pixel_layout must be 'frames' \(pixels \(3, H, W, 3\).*"
            r"or 'channels' \(pixels \(H, W, 9\).*got 'chw'",
        ),
        ({"pixel_layout": None}, "pixel_layout must be 'frames'.*got None"),
        ({"pixel_layout": "channels", "pixels": False}, "needs pixels=True, got pixels=False"),
        ({"pixel_layout": "frame", "pixels": False}, "needs pixels=True, got pixels=False"),
        ({"state": "yes"}, "state must be True or False, got 'yes'"),
        ({"pixels": "no"}, "pixels must be True or False, got 'no'"),
    ],
)
def test_bad_options_are_rejected_with_what_was_expected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make("dmc-reacher-easy", **kwargs)


@pytest.mark.parametrize("task", ONE_PER_BENCHMARK)
def test_state_option_adds_the_simulator_observation(task, random_actions):
    env = make(task, pixels=False, state=True)
    space = env.observation_space["state"]
    assert space.dtype == np.float32 and len(space.shape) == 1
    assert set(env.observation_space.spaces) == {"proprio", "state"}
    observation, _ = env.reset(seed=2)
    for action in random_actions(3, seed=4):
        assert env.observation_space.contains(observation)
        np.testing.assert_array_equal(
            observation["state"], env.unwrapped.state().astype(np.float32)
        )
        observation, *_ = env.step(action)
    assert observation["state"].any()
    env.close()


def test_state_option_changes_nothing_else(random_actions):
    actions = random_actions(3, seed=6)
    plain = rollout(make("metaworld-drawer-open"), seed=1, actions=actions)
    with_state = rollout(make("metaworld-drawer-open", state=True), seed=1, actions=actions)
    for key in ("pixels", "proprio", "reward", "success"):
        np.testing.assert_array_equal(np.array(plain[key]), np.array(with_state[key]), err_msg=key)


def test_dmc_state_is_what_the_experts_read(random_actions):
    from cortexmt.envs.experts.dmc import make_state_env

    spec = cortexmt.get_task("dmc-walker-walk")
    expert_env = make_state_env(spec)
    env = make(spec.name, pixels=False, state=True)
    assert env.observation_space["state"] == expert_env.observation_space
    expected, _ = expert_env.reset(seed=9)
    observation, _ = env.reset(seed=9)
    for action in random_actions(5, seed=8):
        np.testing.assert_array_equal(observation["state"], expected)
        expected, *_ = expert_env.step(action[: spec.action_dim])
        observation, *_ = env.step(action)
    expert_env.close()
    env.close()


@pytest.mark.parametrize("task", ONE_PER_BENCHMARK)
def test_is_success_is_reported_beside_success(task, random_actions):
    env = make(task, pixels=False)
    _, info = env.reset(seed=0)
    assert info["is_success"] is info["success"] is False
    for action in random_actions(3, seed=1):
        *_, info = env.step(action)
        assert info["is_success"] == info["success"]
    env.close()
