"""Every registered task, through the public `gym.make` path."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cortexmt
from conftest import ALL_TASKS, ONE_PER_BENCHMARK, TEST_IMAGE_SIZE, make, rollout


# gymnasium advises checking the raw env; the wrapped one is the interface agents see.
@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
@pytest.mark.parametrize("task", ALL_TASKS)
def test_gymnasium_check_env(task):
    env = make(task)
    check_env(env.unwrapped, skip_render_check=True)
    check_env(env, skip_render_check=True)
    env.close()


@pytest.mark.parametrize(
    "task, unbounded",
    [("adroit-pen", True), ("dmc-reacher-easy", False), ("metaworld-hammer", False)],
)
def test_a_backend_declares_its_simulators_proprio_bounds_where_it_has_them(task, unbounded):
    """``check_env(env.unwrapped)`` warns of unbounded proprio only for Adroit, whose joint
    limits are soft (contacts push past them); MetaWorld's backend takes its simulator's
    bounds, DMC has no proprio. The unified env's proprio is unbounded for every task: one
    space for all 27, which must hold Adroit's."""
    import warnings

    env = make(task)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()
    infinite = [str(w.message) for w in caught if "infinity" in str(w.message)]
    assert bool(infinite) == unbounded, infinite
    assert env.observation_space["proprio"] == make("adroit-pen").observation_space["proprio"]


def _metaworld_task_params():
    """One MetaWorld task quick; the other 19 (~1 s each, pixels off) as slow checks."""
    names = [spec.name for spec in cortexmt.CATALOGUE if spec.benchmark == "metaworld"]
    return [
        name if name == "metaworld-hammer" else pytest.param(name, marks=pytest.mark.slow)
        for name in names
    ]


@pytest.mark.parametrize("task", _metaworld_task_params())
def test_metaworld_proprio_stays_within_the_bounds_its_backend_declares(task, random_actions):
    env = make(task, pixels=False)
    space = env.unwrapped.observation_space["proprio"]
    assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
    observations = [env.reset(seed=0)[0]]
    observations += [env.step(action)[0] for action in random_actions(200, seed=2)]
    env.close()
    native = [o["proprio"][: space.shape[0]] for o in observations]
    outside = [i for i, proprio in enumerate(native) if not space.contains(proprio)]
    assert not outside, f"steps {outside[:5]} left {space}"


@pytest.mark.parametrize("task", ALL_TASKS)
def test_unified_spaces(task):
    env = make(task)
    spec = cortexmt.get_task(task)
    assert env.action_space == gym.spaces.Box(-1, 1, (30,), np.float32)
    assert env.observation_space["pixels"].shape == (3, TEST_IMAGE_SIZE, TEST_IMAGE_SIZE, 3)
    assert env.observation_space["proprio"].shape == (30,)
    assert env.unwrapped.task is spec
    assert env.get_wrapper_attr("action_mask").tolist() == list(spec.action_mask)
    observation, info = env.reset(seed=3)
    assert set(info) >= {"success", "reward"}
    assert not observation["proprio"][spec.proprio_dim :].any()
    env.close()


@pytest.mark.parametrize("task", ALL_TASKS)
def test_same_seed_same_rollout(task, random_actions):
    actions = random_actions(20, seed=1)
    first, second = (rollout(make(task), seed=7, actions=actions) for _ in range(2))
    for key in ("pixels", "proprio", "reward", "success"):
        np.testing.assert_array_equal(np.array(first[key]), np.array(second[key]), err_msg=key)
    # ...and the episode is not static: frames change under random actions.
    assert not np.array_equal(first["pixels"][0], first["pixels"][-1])


@pytest.mark.parametrize("task", ALL_TASKS)
def test_unused_action_components_change_nothing(task, random_actions):
    spec = cortexmt.get_task(task)
    if spec.action_dim == cortexmt.ACTION_SIZE:
        pytest.skip("every component is used")
    actions = random_actions(5, seed=2)
    garbage = actions.copy()
    garbage[:, spec.action_dim :] = np.random.default_rng(9).normal(
        0, 1e3, garbage[:, spec.action_dim :].shape
    )
    garbage[0, -1] = np.nan
    clean, noisy = rollout(make(task), 0, actions), rollout(make(task), 0, garbage)
    for key in ("pixels", "proprio", "reward"):
        np.testing.assert_array_equal(np.array(clean[key]), np.array(noisy[key]), err_msg=key)


@pytest.mark.parametrize("task", ONE_PER_BENCHMARK)
def test_out_of_range_actions_are_clipped(task):
    spec = cortexmt.get_task(task)
    big = np.zeros(30)
    big[: spec.action_dim] = 5.0
    unit = np.clip(big, -1, 1)
    clipped, reference = rollout(make(task), 0, [big] * 3), rollout(make(task), 0, [unit] * 3)
    np.testing.assert_array_equal(np.array(clipped["proprio"]), np.array(reference["proprio"]))


@pytest.mark.parametrize("task", ONE_PER_BENCHMARK)
def test_bad_actions_raise_clear_errors(task):
    env = make(task)
    spec = cortexmt.get_task(task)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(30))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"shape \(30,\).*first {spec.action_dim} components"):
        env.step(np.zeros(spec.action_dim))
    nan = np.zeros(30)
    nan[spec.action_dim - 1] = np.nan
    with pytest.raises(
        ValueError, match=rf"non-finite values in components \[{spec.action_dim - 1}\]"
    ):
        env.step(nan)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.where(np.arange(30) == 0, np.inf, 0.0))
    env.close()


def test_native_backend_checks_its_own_shape():
    backend = make("metaworld-hammer").unwrapped
    backend.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(native\) expects an action of shape \(4,\)"):
        backend.step(np.zeros(30))


@pytest.mark.parametrize("task", ONE_PER_BENCHMARK)
def test_stable_baselines3_check_env(task):
    # stable-baselines3 comes with the test extra: a broken install fails here, not skips
    from stable_baselines3.common import env_checker as sb3_env_checker

    with pytest.warns(UserWarning) as caught:  # SB3 notes that (3, H, W, 3) is not a CNN image
        sb3_env_checker.check_env(make(task), warn=True)
    assert all("Error" not in str(w.message) for w in caught)


@pytest.mark.parametrize("task", ONE_PER_BENCHMARK)
def test_episode_ends_at_the_horizon(task):
    spec = cortexmt.get_task(task)
    env = make(task, pixels=False)
    env.reset(seed=0)
    for step in range(1, spec.horizon + 1):
        _, _, terminated, truncated, _ = env.step(np.zeros(30))
        assert not terminated
        assert truncated == (step == spec.horizon)


def test_pixels_off_gives_proprio_only():
    env = make("metaworld-assembly", pixels=False)
    observation, _ = env.reset(seed=0)
    assert set(observation) == {"proprio"}
    assert env.unwrapped._renderer is None


def test_render_mode_returns_the_latest_frame():
    env = make("dmc-walker-walk", render_mode="rgb_array")
    observation, _ = env.reset(seed=0)
    np.testing.assert_array_equal(env.render(), observation["pixels"][-1])
    observation, *_ = env.step(np.ones(30))
    np.testing.assert_array_equal(env.render(), observation["pixels"][-1])


def test_paper_scale_renders_256_and_crops_224():
    env = make("adroit-relocate", image_size=224, render_size=256)
    observation, _ = env.reset(seed=0)
    assert observation["pixels"].shape == (3, 224, 224, 3)
    wide = make("adroit-relocate", image_size=256).reset(seed=0)[0]["pixels"][-1]
    np.testing.assert_array_equal(observation["pixels"][-1], wide[16:240, 16:240])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"image_size": 4}, "image_size must be an int >= 8"),
        ({"image_size": 64, "render_size": 32}, "must be >= image_size"),
        ({"render_mode": "human"}, "render_mode must be None or 'rgb_array'"),
    ],
)
def test_bad_make_options(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make("dmc-reacher-easy", **kwargs)


def test_metaworld_goals_vary_between_resets():
    env = make("metaworld-push-back", pixels=False)
    env.reset(seed=0)
    goals = [env.unwrapped.simulator._target_pos.copy()]
    for _ in range(3):
        env.reset()
        goals.append(env.unwrapped.simulator._target_pos.copy())
    assert len({tuple(np.round(goal, 6)) for goal in goals}) == 4


@pytest.mark.parametrize("task", ["adroit-pen", "dmc-cheetah-run", "metaworld-door-open"])
def test_different_seeds_give_different_episodes(task):
    first = make(task).reset(seed=0)[0]["pixels"]
    second = make(task).reset(seed=1)[0]["pixels"]
    assert not np.array_equal(first, second)
