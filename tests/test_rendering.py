import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import cortexmt
from cortexmt.catalogue import METAWORLD_CAMERA, Camera, RenderSettings
from cortexmt.rendering import FrameRenderer, centre_crop, check_image_sizes, free_camera


def _backend(task: str):
    env = gym.make(cortexmt.get_task(task).env_id, pixels=False)
    env.reset(seed=0)
    return env.unwrapped


def test_free_camera_sits_at_the_requested_position():
    backend = _backend("metaworld-assembly")
    model, data = backend._mujoco()
    camera = free_camera(model, data, METAWORLD_CAMERA)
    azimuth, elevation = math.radians(camera.azimuth), math.radians(camera.elevation)
    forward = np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    np.testing.assert_allclose(
        camera.lookat - camera.distance * forward, (0.0, 0.9, 0.6), atol=1e-9
    )
    np.testing.assert_allclose(camera.lookat, data.body("tablelink").xpos)


def test_fast_settings_change_the_picture_little():
    """Shadows, reflections and MSAA off: the same scene, nearly the same pixels."""
    frames = {}
    for label, settings in (("fast", RenderSettings()), ("stock", RenderSettings.stock())):
        backend = _backend("dmc-walker-walk")
        model, data = backend._mujoco()
        renderer = FrameRenderer(model, Camera(index=0), settings, image_size=64)
        frames[label] = renderer.render(data).astype(np.int16)
        renderer.close()
    difference = np.abs(frames["fast"] - frames["stock"])
    assert 0 < difference.mean() < 12  # differs (the settings apply) but mostly by shading


def test_msaa_setting_is_written_to_the_model():
    backend = _backend("adroit-pen")
    model, data = backend._mujoco()
    FrameRenderer(model, Camera(name="vil_camera"), RenderSettings(msaa_samples=0), 16).render(data)
    assert model.vis.quality.offsamples == 0


def test_render_size_beyond_the_offscreen_buffer_is_rejected():
    backend = _backend("dmc-reacher-easy")
    model, _ = backend._mujoco()
    with pytest.raises(ValueError, match="off-screen buffer"):
        FrameRenderer(model, Camera(index=0), RenderSettings(), image_size=64, render_size=4096)


def test_centre_crop_and_size_checks():
    frame = np.arange(6 * 6 * 3).reshape(6, 6, 3)
    np.testing.assert_array_equal(centre_crop(frame, 4), frame[1:5, 1:5])
    assert centre_crop(frame, 6) is frame
    assert check_image_sizes(224, 256) == 256
    assert check_image_sizes(96, None) == 96
    with pytest.raises(ValueError, match="int or None"):
        check_image_sizes(96, 96.0)


def test_mujoco_renders_headless():
    assert mujoco.__version__ == "3.3.0"  # the pinned renderer defines the images
