"""stable-baselines3 on CortexMT tasks: the channel layout is an image to SB3, the state
option is a vector, and both pass SB3's own env checker."""

import warnings

import numpy as np
import pytest

from conftest import make

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN  # noqa: E402
from stable_baselines3.common.vec_env import VecTransposeImage  # noqa: E402

#: NatureCNN's smallest input is 36 px; 40 keeps the test fast with a margin.
CNN_IMAGE_SIZE = 40


@pytest.mark.parametrize(
    "kwargs",
    [
        {"pixel_layout": "channels", "image_size": CNN_IMAGE_SIZE},
        {"pixels": False, "state": True},
        {"pixel_layout": "channels", "state": True, "image_size": CNN_IMAGE_SIZE},
    ],
    ids=["channels", "state", "channels+state"],
)
@pytest.mark.parametrize("task", ["dmc-reacher-easy", "metaworld-drawer-open"])
def test_sb3_check_env_passes_without_warnings(task, kwargs):
    env = make(task, **kwargs)
    with warnings.catch_warnings():
        # Any SB3 advice (unconventional shape, image bounds, ...) fails the test.
        warnings.simplefilter("error", UserWarning)
        check_env(env)
    env.close()


@pytest.mark.slow
def test_ppo_reads_the_channel_layout_with_a_cnn(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))  # SB3 makes a log folder per model
    env = make("dmc-reacher-easy", pixel_layout="channels", image_size=CNN_IMAGE_SIZE)
    model = PPO(
        "MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, device="cpu", seed=0
    )
    extractor = model.policy.features_extractor
    assert isinstance(extractor, CombinedExtractor)
    assert isinstance(extractor.extractors["pixels"], NatureCNN)
    # SB3 moved the channels first itself, as for any channels-last image.
    assert isinstance(model.get_env(), VecTransposeImage)
    assert model.observation_space["pixels"].shape == (9, CNN_IMAGE_SIZE, CNN_IMAGE_SIZE)
    model.learn(total_timesteps=192)
    assert model.num_timesteps == 192
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action.shape == (30,) and np.all(np.abs(action) <= 1)
    env.close()


def test_ppo_reads_the_state_option_with_an_mlp(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path))
    env = make("dmc-reacher-easy", pixels=False, state=True)
    model = PPO(
        "MultiInputPolicy", env, n_steps=64, batch_size=32, n_epochs=1, device="cpu", seed=0
    )
    extractor = model.policy.features_extractor
    assert set(extractor.extractors) == {"proprio", "state"}
    assert not any(isinstance(e, NatureCNN) for e in extractor.extractors.values())
    model.learn(total_timesteps=128)
    assert model.num_timesteps == 128
    env.close()
