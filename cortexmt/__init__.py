"""CortexMT: 27 robot tasks behind one Gymnasium interface, for multi-task visual policies.

``import cortexmt`` registers every task as ``CortexMT/<benchmark>-<task>-v0``; no
simulator is imported until a task is made.

Rendering is headless: unless ``MUJOCO_GL`` is already set, it is set to ``osmesa``
here, before any simulator imports MuJoCo (set ``MUJOCO_GL=egl`` on a GPU machine).
"""

import os
import sys
import warnings

if "MUJOCO_GL" not in os.environ:
    os.environ["MUJOCO_GL"] = "osmesa"
    if "mujoco" in sys.modules:
        warnings.warn(
            "mujoco was imported before cortexmt with MUJOCO_GL unset, so it chose its windowed "
            "GL backend; for headless rendering set MUJOCO_GL=osmesa (or egl) before importing "
            "mujoco, or import cortexmt first",
            RuntimeWarning,
            stacklevel=2,
        )
if os.environ["MUJOCO_GL"] == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    # triton (bundled with CUDA builds of torch, GPU kernels only) carries its own LLVM,
    # which clashes with the one in Mesa's software renderer: importing it once an osmesa
    # context exists segfaults. With software rendering there is no GPU for it to serve,
    # so torch is told it is absent (torch treats a failed import as "no triton").
    if "triton" not in sys.modules:
        sys.modules["triton"] = None

# The GL backend must be chosen before MuJoCo is imported, hence the late imports.
# ruff: noqa: E402

from cortexmt.catalogue import (
    ACTION_SIZE,
    CATALOGUE,
    FRAME_STACK,
    PROPRIO_SIZE,
    Metric,
    RenderSettings,
    TaskSpec,
    get_task,
    select_tasks,
)
from cortexmt.registration import register_all

__all__ = [
    "ACTION_SIZE",
    "CATALOGUE",
    "FRAME_STACK",
    "PROPRIO_SIZE",
    "Metric",
    "RenderSettings",
    "TaskSpec",
    "get_task",
    "select_tasks",
]
__version__ = "0.1.0"

register_all()
