import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import cortexmt
from cortexmt.catalogue import METAWORLD_CAMERA, Camera, ObservationConfig, RenderSettings
from cortexmt.rendering import FrameRenderer, centre_crop, free_camera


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
        renderer = FrameRenderer(model, Camera(index=0), settings, ObservationConfig(64))
        frames[label] = renderer.render(data).astype(np.int16)
        renderer.close()
    difference = np.abs(frames["fast"] - frames["stock"])
    assert 0 < difference.mean() < 12  # differs (the settings apply) but mostly by shading


def test_msaa_setting_is_written_to_the_model():
    backend = _backend("adroit-pen")
    model, data = backend._mujoco()
    settings = RenderSettings(msaa_samples=0)
    FrameRenderer(model, Camera(name="vil_camera"), settings, ObservationConfig(16)).render(data)
    assert model.vis.quality.offsamples == 0


def test_render_size_beyond_the_offscreen_buffer_is_rejected():
    backend = _backend("dmc-reacher-easy")
    model, _ = backend._mujoco()
    with pytest.raises(ValueError, match="off-screen buffer"):
        FrameRenderer(model, Camera(index=0), RenderSettings(), ObservationConfig(64, 4096))


def test_centre_crop():
    frame = np.arange(6 * 6 * 3).reshape(6, 6, 3)
    np.testing.assert_array_equal(centre_crop(frame, 4), frame[1:5, 1:5])
    assert centre_crop(frame, 6) is frame


#: A red cube (half-size 0.2) 1.3 m in front of a camera with MuJoCo's default 45° fovy,
#: lit from the camera's side, on the empty (black) background.
_CUBE_XML = """
<mujoco>
  <visual><global offwidth="64" offheight="64"/></visual>
  <worldbody>
    <light pos="0 -2 0" dir="0 1 0" diffuse="1 1 1"/>
    <geom type="box" size="0.2 0.2 0.2" rgba="1 0 0 1"/>
    <camera name="front" pos="0 -1.5 0" xyaxes="1 0 0 0 0 1"/>
  </worldbody>
</mujoco>
"""


def test_mujoco_renders_headless():
    """A real off-screen render (OSMesa/EGL, no display): the lit cube shows where it should."""
    assert mujoco.__version__ == "3.3.0"  # the pinned renderer defines the images
    model = mujoco.MjModel.from_xml_string(_CUBE_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, height=32, width=48)
    try:
        renderer.update_scene(data, camera="front")
        image = renderer.render()
    finally:
        renderer.close()
    assert image.shape == (32, 48, 3) and image.dtype == np.uint8
    assert image.min() < image.max()  # not a blank or constant buffer
    for corner in (image[0, 0], image[0, -1], image[-1, 0], image[-1, -1]):
        np.testing.assert_array_equal(corner, (0, 0, 0))  # background
    red, green, blue = (int(c) for c in image[16, 24])  # the image centre is on the cube
    assert red > 150 and green < red / 2 and blue < red / 2
    # The cube's face spans 2 * 0.2 / (2 * 1.3 * tan(22.5°)) * 32 = 11.9 pixels each way.
    rows, columns = np.nonzero(image[..., 0] > 100)
    assert 11 <= np.ptp(rows) + 1 <= 13 and 11 <= np.ptp(columns) + 1 <= 13
    assert abs(rows.mean() - 15.5) <= 1 and abs(columns.mean() - 23.5) <= 1  # centred


def test_env_frames_are_rendered_pictures():
    """A CortexMT env's pixels are a real picture: they vary across the frame."""
    env = gym.make(cortexmt.get_task("dmc-reacher-easy").env_id, image_size=32)
    try:
        observation, _ = env.reset(seed=0)
    finally:
        env.close()
    pixels = observation["pixels"]
    assert pixels.shape == (3, 32, 32, 3) and pixels.dtype == np.uint8
    frame = pixels[-1].reshape(-1, 3)
    assert np.all(frame.std(axis=0) > 5)  # every channel varies: not a constant frame
    assert len(np.unique(frame, axis=0)) > 10


@pytest.mark.parametrize("named", ["glfw", "disable"])
def test_a_gl_backend_the_user_named_is_left_alone(monkeypatch, named):
    from mujoco import gl_context

    from cortexmt.rendering import use_requested_gl_backend

    loaded = gl_context.GLContext
    monkeypatch.setenv("MUJOCO_GL", named)
    use_requested_gl_backend()  # not a headless backend CortexMT chose: nothing to load
    assert gl_context.GLContext is loaded


def test_renderers_left_open_exit_quietly_with_egl():
    """With EGL, MuJoCo's exit hook terminates the display before weakref's finalizers ran
    (whenever anything had made a finalizer first: here a temporary folder), so every
    renderer left open printed an EGLError at exit; they now close before it."""
    import os
    import subprocess
    import sys

    code = (
        "import tempfile\n"
        "scratch = tempfile.TemporaryDirectory()  # a weakref.finalize before any renderer\n"
        "import cortexmt, gymnasium as gym\n"
        "env = gym.make('CortexMT/dmc-reacher-easy-v0', image_size=16)\n"
        "env.reset(seed=0)\n"
        "print('rendered')\n"
    )
    environment = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=environment, timeout=300
    )
    if result.stdout.strip() != "rendered":
        pytest.skip(f"no EGL here: {result.stderr.strip().splitlines()[-1:]}")
    assert result.returncode == 0
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr
