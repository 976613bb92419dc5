"""Registers every catalogue task with gymnasium as ``CortexMT/<name>-v0``.

The entry point is this module's :func:`make_task_env`, which imports the task's
simulator backend only when the task is made.
"""

from __future__ import annotations

import importlib

import gymnasium as gym
import numpy as np

from cortexmt.catalogue import (
    CATALOGUE,
    DEFAULT_IMAGE_SIZE,
    FRAME_STACK,
    ObservationConfig,
    TaskSpec,
)
from cortexmt.wrappers import (
    AddState,
    PadAction,
    PadProprio,
    StackChannels,
    StackFrames,
    SuccessInfo,
)


def load_backend(spec: TaskSpec) -> type[gym.Env]:
    module_name, _, attr = spec.backend.partition(":")
    return getattr(importlib.import_module(module_name), attr)


#: Values of ``pixel_layout``, each with the shape of ``pixels`` it gives.
PIXEL_LAYOUTS = {
    "frames": f"pixels ({FRAME_STACK}, H, W, 3), the default",
    "channels": f"pixels (H, W, {3 * FRAME_STACK}), one channels-last image",
    "frame": "frame (H, W, 3), the newest frame alone, as the datasets store it",
}


def check_options(pixels: bool, pixel_layout: str, state: bool) -> None:
    """Rejects make-time options that are of the wrong kind or contradict each other."""
    if not isinstance(pixel_layout, str) or pixel_layout not in PIXEL_LAYOUTS:
        expected = " or ".join(f"{name!r} ({shape})" for name, shape in PIXEL_LAYOUTS.items())
        raise ValueError(f"pixel_layout must be {expected}; got {pixel_layout!r}")
    for name, value in (("pixels", pixels), ("state", state)):
        if not isinstance(value, bool | np.bool_):
            raise ValueError(f"{name} must be True or False, got {value!r}")
    if pixel_layout != "frames" and not pixels:
        raise ValueError(f"pixel_layout={pixel_layout!r} needs pixels=True, got pixels=False")


def observation_config(
    image_size: int | None, render_size: int | None, observation: ObservationConfig | None
) -> ObservationConfig:
    """The scale asked for at make time, given either as ``image_size``/``render_size`` or
    as one ``observation`` (what the harness and collection pass), never both."""
    if observation is None:
        image_size = DEFAULT_IMAGE_SIZE if image_size is None else image_size
        return ObservationConfig(image_size, render_size)
    if not isinstance(observation, ObservationConfig):
        raise ValueError(f"observation must be an ObservationConfig, got {observation!r}")
    if image_size is not None or render_size is not None:
        raise ValueError(
            f"give observation or image_size/render_size, not both: got observation="
            f"{observation!r}, image_size={image_size!r}, render_size={render_size!r}"
        )
    return observation


def make_task_env(
    task: str,
    image_size: int | None = None,
    render_size: int | None = None,
    pixels: bool = True,
    render_mode: str | None = None,
    pixel_layout: str = "frames",
    state: bool = False,
    observation: ObservationConfig | None = None,
) -> gym.Env:
    """Builds the unified env of ``task`` (without the time limit, which gymnasium adds).

    ``image_size``: side of the frames agents see (default 96); ``render_size``: side
    rendered before the centre crop (paper scale: 256 -> 224); or both as one
    ``observation=ObservationConfig(image_size, render_size)``. ``pixels=False`` skips
    rendering and returns proprio only, for privileged agents that read the simulator state.

    ``pixel_layout``: ``"frames"`` (default) gives ``pixels`` of shape ``(3, H, W, 3)``,
    the last 3 frames oldest first; ``"channels"`` gives the same frames as one
    ``(H, W, 9)`` uint8 image, oldest frame's RGB in channels 0-2, which
    stable-baselines3 treats as an image (``NatureCNN``); ``"frame"`` gives ``frame`` of
    shape ``(H, W, 3)``, the newest frame alone (``pixels[-1]`` of the default layout): the
    observation a demonstration dataset stores per step, so ``recover_environment()`` of a
    CortexMT Minari dataset makes the env in this layout and its spaces are the dataset's.
    Each needs ``pixels=True``.

    ``state=True`` adds ``state``: the simulator's full observation as a float32 vector
    (DMC: the suite's observation dict flattened, as the SAC experts read it; MetaWorld:
    its 39-dim observation with the goal filled in; Adroit: the hand env's own
    observation). It is privileged information, for state-based baselines; with
    ``pixels=False`` nothing is rendered.

    Every env's ``info`` carries ``is_success`` beside ``success`` (the same value), the
    key stable-baselines3's callbacks read.
    """
    check_options(pixels, pixel_layout, state)
    scale = observation_config(image_size, render_size, observation)
    spec = CATALOGUE.get(task)
    if pixels:
        # Before the simulator's import, which may load PyOpenGL (dm_control does): a GL
        # setting that cannot work is then one line here, not a failure inside it.
        from cortexmt.rendering import use_requested_gl_backend

        use_requested_gl_backend()
    env = load_backend(spec)(
        spec,
        observation=scale,
        pixels=pixels,
        render_mode=render_mode,
    )
    env = SuccessInfo(env)
    if state:
        env = AddState(env)
    env = PadProprio(env)
    if pixels and pixel_layout != "frame":
        env = StackFrames(env)
        if pixel_layout == "channels":
            env = StackChannels(env)
    return PadAction(env)


def register_all() -> None:
    """Registers each task once; calling it again is harmless."""
    for spec in CATALOGUE:
        if spec.env_id in gym.registry:
            continue
        gym.register(
            id=spec.env_id,
            entry_point="cortexmt.registration:make_task_env",
            max_episode_steps=spec.horizon,
            kwargs={"task": spec.name},
        )
