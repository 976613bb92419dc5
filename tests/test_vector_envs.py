"""Vector envs after the parent process has rendered (fork after a GL context exists).

The async checks run in a subprocess of their own, in a new session, so that a hang (the
failure they guard against) is killed with its workers and fails the test.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np

import cortexmt
from conftest import TEST_IMAGE_SIZE

REACHER = cortexmt.get_task("dmc-reacher-easy").env_id
DRAWER = cortexmt.get_task("metaworld-drawer-open").env_id

# Renders one frame in this (the parent) process, as an evaluation script would have.
PARENT_RENDERS = f"""
import os, sys
import gymnasium as gym
import numpy as np
import cortexmt

env = gym.make({REACHER!r}, image_size={TEST_IMAGE_SIZE})
env.reset(seed=0)
env.close()
"""


def child_env(**variables: str) -> dict[str, str]:
    """This environment without ``LP_NUM_THREADS`` (so the child's cortexmt picks it)."""
    env = {name: value for name, value in os.environ.items() if name != "LP_NUM_THREADS"}
    return {**env, **variables}


def run_python(code: str, timeout: float = 240, env: dict[str, str] | None = None):
    """Runs ``code`` in a fresh interpreter; kills its whole process group on a hang."""
    process = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env=child_env() if env is None else env,
    )
    try:
        stdout, stderr = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        stdout, stderr = process.communicate()
        raise AssertionError(
            f"hung for {timeout} s (killed)\nstdout:\n{stdout}\nstderr:\n{stderr[-3000:]}"
        ) from None
    assert process.returncode == 0, f"exit {process.returncode}\n{stderr[-3000:]}"
    return stdout, stderr


def test_sync_make_vec_after_the_parent_rendered():
    env = gym.make(REACHER, image_size=TEST_IMAGE_SIZE)
    single, _ = env.reset(seed=0)
    env.close()
    vector = gym.make_vec(REACHER, 2, vectorization_mode="sync", image_size=TEST_IMAGE_SIZE)
    observation, _ = vector.reset(seed=0)
    assert observation["pixels"].shape == (2, *single["pixels"].shape)
    np.testing.assert_array_equal(observation["pixels"][0], single["pixels"])
    observation, *_ = vector.step(vector.action_space.sample())
    assert observation["pixels"].shape == (2, *single["pixels"].shape)
    vector.close()


def test_async_make_vec_after_the_parent_rendered_matches_sync():
    stdout, _ = run_python(
        PARENT_RENDERS
        + f"""
actions = np.random.default_rng(0).uniform(-1, 1, (3, 2, cortexmt.ACTION_SIZE))
traces = {{}}
for mode in ("sync", "async"):  # async: fork, the Linux default
    vector = gym.make_vec({REACHER!r}, 2, vectorization_mode=mode, image_size={TEST_IMAGE_SIZE})
    observation, _ = vector.reset(seed=0)
    trace = [observation["pixels"]]
    for action in actions:
        trace.append(vector.step(action)[0]["pixels"])
    vector.close()
    traces[mode] = np.stack(trace)
assert traces["async"].shape == (4, 2, 3, {TEST_IMAGE_SIZE}, {TEST_IMAGE_SIZE}, 3)
assert traces["async"].any()
np.testing.assert_array_equal(traces["async"], traces["sync"])
print("ok")
"""
    )
    assert stdout.strip().endswith("ok")


def test_async_vector_env_of_two_benchmarks_after_the_parent_rendered():
    stdout, _ = run_python(
        PARENT_RENDERS
        + f"""
from gymnasium.vector import AsyncVectorEnv

ids = [{REACHER!r}, {DRAWER!r}]
vector = AsyncVectorEnv([lambda i=i: gym.make(i, image_size={TEST_IMAGE_SIZE}) for i in ids])
first, _ = vector.reset(seed=0)
for _ in range(3):
    observation, reward, terminated, truncated, info = vector.step(vector.action_space.sample())
vector.close()
assert observation["pixels"].shape == (2, 3, {TEST_IMAGE_SIZE}, {TEST_IMAGE_SIZE}, 3)
for index, env_id in enumerate(ids):
    single = gym.make(env_id, image_size={TEST_IMAGE_SIZE})
    expected, _ = single.reset(seed=index)  # the vector env seeds env i with seed + i
    single.close()
    for key in ("pixels", "proprio"):
        np.testing.assert_array_equal(first[key][index], expected[key])
print("ok")
"""
    )
    assert stdout.strip().endswith("ok")


def test_forked_child_of_a_threaded_renderer_raises_instead_of_hanging():
    """With ``LP_NUM_THREADS`` set to a thread count, forking after rendering cannot work."""
    stdout, _ = run_python(
        PARENT_RENDERS
        + f"""
pid = os.fork()
if pid == 0:
    try:
        gym.make({REACHER!r}, image_size={TEST_IMAGE_SIZE}).reset(seed=0)
    except RuntimeError as error:
        os._exit(0 if "spawn" in str(error) else 2)
    os._exit(1)
_, status = os.waitpid(pid, 0)
print("child exit", os.waitstatus_to_exitcode(status))
""",
        timeout=120,
        env=child_env(LP_NUM_THREADS="2"),
    )
    assert stdout.strip().endswith("child exit 0")


def test_single_threaded_rasteriser_gives_the_same_frames():
    """``LP_NUM_THREADS=0`` (cortexmt's default with osmesa) changes no pixel."""
    code = f"""
import sys
import gymnasium as gym
import cortexmt

env = gym.make({DRAWER!r}, image_size=64, render_size=80)
observation, _ = env.reset(seed=3)
sys.stdout.write(observation["pixels"].tobytes().hex())
"""
    frames = {
        threads: run_python(code, env=child_env(LP_NUM_THREADS=threads))[0]
        for threads in ("0", "2")
    }
    assert frames["0"] == frames["2"]
