"""Headless rendering whatever was imported before ``cortexmt``.

Each order runs in a fresh interpreter with ``MUJOCO_GL`` and ``PYOPENGL_PLATFORM`` removed
from the environment, as a user has it: MuJoCo reads ``MUJOCO_GL`` once, at its first
import, so a simulator imported before ``cortexmt`` made MuJoCo load its windowed backend,
and the first reset died for want of a display.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

#: The cheapest task to reset (DMC reacher), at a tiny size: the order, not the task, is
#: what these tests vary (every simulator renders through the same MuJoCo renderer).
TASK = "CortexMT/dmc-reacher-easy-v0"

RESET = (
    "import hashlib, cortexmt, gymnasium as gym\n"
    f"env = gym.make({TASK!r}, image_size=16)\n"
    "pixels = env.reset(seed=0)[0]['pixels']\n"
    "print(pixels.shape, int(pixels.max()), hashlib.sha256(pixels.tobytes()).hexdigest())\n"
)


def _user_environment() -> dict[str, str]:
    removed = {"MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY"}
    return {key: value for key, value in os.environ.items() if key not in removed}


def _reset_after(imports: list[str]) -> subprocess.CompletedProcess:
    first = "".join(f"import {name}\n" for name in imports)
    return subprocess.run(
        [sys.executable, "-c", first + RESET],
        capture_output=True,
        text=True,
        env=_user_environment(),
        timeout=300,
    )


@pytest.fixture(scope="module")
def frame_of_cortexmt_first() -> str:
    """The reset's frame when ``cortexmt`` is imported first (the order that always worked)."""
    result = _reset_after([])
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


@pytest.mark.parametrize(
    "imports",
    [
        ["mujoco"],
        ["gymnasium_robotics"],  # the issue's own example
        # ~3 s each (a fresh interpreter that imports the simulators): the rest are slow
        pytest.param(["dm_control.suite"], marks=pytest.mark.slow),
        pytest.param(["metaworld"], marks=pytest.mark.slow),
        pytest.param(["mujoco", "dm_control.suite", "metaworld"], marks=pytest.mark.slow),
    ],
    ids=lambda imports: "+".join(imports),
)
def test_simulators_imported_first_still_render_headless(imports, frame_of_cortexmt_first):
    result = _reset_after(imports)
    assert result.returncode == 0, result.stderr.strip().splitlines()[-1:]
    printed = result.stdout.strip()
    assert printed.startswith("(3, 16, 16, 3) ") and int(printed.split()[-2]) > 0  # not blank
    assert printed == frame_of_cortexmt_first  # the same pixels, bit for bit
    assert "imported before cortexmt" not in result.stderr  # no warning left to heed


def test_a_gl_setting_that_cannot_work_is_one_line_saying_what_to_set():
    # PyOpenGL loaded for the windowed platform (GLX) before anything: no headless backend
    # can be loaded into this process any more.
    result = _reset_after(["OpenGL.GL", "mujoco"])
    assert result.returncode != 0
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("cortexmt.rendering.GLBackendError: cannot render headless")
    assert "set MUJOCO_GL=osmesa (and PYOPENGL_PLATFORM=osmesa)" in last
