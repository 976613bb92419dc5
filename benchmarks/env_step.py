"""Pixel env-steps per second: CortexMT's render path against each simulator's stock one.

Per benchmark (one task each by default), in one run on the same machine:

- ``cortexmt``: ``gym.make(id)`` at the cpu scale, the full unified env (3-frame stack).
- ``same camera, stock settings``: the native simulator step plus one frame of the same
  camera with the model's own settings (shadows, reflections, MSAA on).
- ``simulator's render()``: the native step plus the simulator's own render call
  (MetaWorld: gymnasium's MujocoRenderer on camera ``corner``, since v3 has no
  ``top_cap2``; dm-control: ``physics.render``; Adroit: gymnasium-robotics on ``vil_camera``).
- ``physics only``: the unified env without pixels, the floor that rendering adds to.

Absolute numbers on shared machines are noise; the ratios are the result.

    python benchmarks/env_step.py [--steps 200] [--size 96] [--tasks a b c]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from importlib.metadata import version

import gymnasium as gym
import numpy as np

import cortexmt
from cortexmt.catalogue import ObservationConfig, RenderSettings, TaskSpec
from cortexmt.registration import load_backend
from cortexmt.rendering import FrameRenderer

DEFAULT_TASKS = ("metaworld-assembly", "dmc-walker-walk", "adroit-relocate")


def steps_per_second(step: Callable[[np.ndarray], object], actions: np.ndarray) -> float:
    for action in actions[:5]:  # warm-up: first frames allocate GL buffers
        step(action)
    start = time.perf_counter()
    for action in actions:
        step(action)
    return len(actions) / (time.perf_counter() - start)


def unified(spec: TaskSpec, size: int, pixels: bool) -> Callable[[np.ndarray], object]:
    env = gym.make(spec.env_id, image_size=size, pixels=pixels)
    env.reset(seed=0)

    def step(action: np.ndarray) -> object:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()

    return step


def stock_settings(spec: TaskSpec, size: int) -> Callable[[np.ndarray], object]:
    """The native step and the same camera, rendered with the model's own settings."""
    backend = load_backend(spec)(spec, pixels=False)
    backend.reset(seed=0)
    model, data = backend._mujoco()
    renderer = FrameRenderer(model, spec.camera, RenderSettings.stock(), ObservationConfig(size))

    def step(action: np.ndarray) -> object:
        backend._simulate(np.clip(action[: spec.action_dim], -1, 1))
        return renderer.render(data)

    return step


def simulator_render(spec: TaskSpec, size: int) -> Callable[[np.ndarray], object]:
    """The native step and the simulator's own render call."""
    if spec.benchmark == "dmc":
        from dm_control import suite

        env = suite.load(*spec.native_task.split("/"), task_kwargs={"random": 0})
        env.reset()

        def step(action: np.ndarray) -> object:
            for _ in range(spec.action_repeat):
                env.step(action[: spec.action_dim])
            return env.physics.render(size, size, camera_id=0)

        return step
    if spec.benchmark == "metaworld":
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS

        env = ALL_V3_ENVIRONMENTS[spec.native_task](
            render_mode="rgb_array", width=size, height=size, camera_name="corner"
        )
        env._freeze_rand_vec, env._set_task_called, env.max_path_length = False, True, 10**9
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gym.make(
                spec.native_task,
                render_mode="rgb_array",
                width=size,
                height=size,
                camera_name=spec.camera.name,
                max_episode_steps=10**9,
            )
    env.reset(seed=0)

    def step(action: np.ndarray) -> object:
        env.step(action[: spec.action_dim].astype(np.float32))
        return env.render()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="timed steps per path")
    parser.add_argument("--size", type=int, default=96, help="frame side in pixels")
    parser.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS)
    args = parser.parse_args()

    actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, cortexmt.ACTION_SIZE))
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    print(f"# env steps/s at {args.size} px, {args.steps} steps per path")
    print(
        f"command: `python {' '.join(sys.argv)}`; commit {commit or 'unknown'}; "
        f"{platform.machine()}, {len(os.sched_getaffinity(0))} cores, "
        f"python {platform.python_version()}, mujoco {version('mujoco')}\n"
    )
    print(
        "| task | cortexmt | same camera, stock settings | simulator's render() | "
        "physics only | cortexmt / stock settings | cortexmt / simulator's render() |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in args.tasks:
        spec = cortexmt.get_task(name)
        rates = {
            "cortexmt": steps_per_second(unified(spec, args.size, pixels=True), actions),
            "stock": steps_per_second(stock_settings(spec, args.size), actions),
            "render": steps_per_second(simulator_render(spec, args.size), actions),
            "physics": steps_per_second(unified(spec, args.size, pixels=False), actions),
        }
        print(
            f"| {name} | {rates['cortexmt']:.0f} | {rates['stock']:.0f} | {rates['render']:.0f} "
            f"| {rates['physics']:.0f} | {rates['cortexmt'] / rates['stock']:.1f}x "
            f"| {rates['cortexmt'] / rates['render']:.1f}x |",
            flush=True,
        )


if __name__ == "__main__":
    main()
