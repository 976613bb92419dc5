"""Registers every catalogue task with gymnasium as ``CortexMT/<name>-v0``.

The entry point is this module's :func:`make_task_env`, which imports the task's
simulator backend only when the task is made.
"""

from __future__ import annotations

import importlib

import gymnasium as gym

from cortexmt.catalogue import CATALOGUE, DEFAULT_IMAGE_SIZE, TaskSpec
from cortexmt.wrappers import PadAction, PadProprio, StackFrames


def load_backend(spec: TaskSpec) -> type[gym.Env]:
    module_name, _, attr = spec.backend.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def make_task_env(
    task: str,
    image_size: int = DEFAULT_IMAGE_SIZE,
    render_size: int | None = None,
    pixels: bool = True,
    render_mode: str | None = None,
) -> gym.Env:
    """Builds the unified env of ``task`` (without the time limit, which gymnasium adds).

    ``image_size``: side of the frames agents see; ``render_size``: side rendered before
    the centre crop (paper scale: 256 -> 224). ``pixels=False`` skips rendering and
    returns proprio only, for privileged agents that read the simulator state.
    """
    spec = CATALOGUE.get(task)
    env = load_backend(spec)(
        spec,
        image_size=image_size,
        render_size=render_size,
        pixels=pixels,
        render_mode=render_mode,
    )
    env = PadProprio(env)
    if pixels:
        env = StackFrames(env)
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
