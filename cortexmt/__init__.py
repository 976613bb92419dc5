"""CortexMT: 27 robot tasks behind one Gymnasium interface, for multi-task visual policies.

``import cortexmt`` registers every task as ``CortexMT/<benchmark>-<task>-v0``; no
simulator is imported until a task is made.

Rendering is headless: unless ``MUJOCO_GL`` is already set, it is set to ``osmesa``
here, before any simulator imports MuJoCo (set ``MUJOCO_GL=egl`` on a GPU machine).
With osmesa, ``LP_NUM_THREADS`` defaults to 0 so that forked workers (async vector envs)
can render; see :mod:`cortexmt.rendering`.

Quiet by default: gymnasium-robotics prints (a plain ``print`` to stderr, from the
``farama_notifications`` package, when it is first imported, i.e. at the first Adroit
``gym.make``) that the reward functions of its Adroit Relocate, Hammer and Door envs
changed in v1.2.1. CortexMT scores Adroit episodes by success (``info["reward"]`` is the
installed version's reward), so the notice is taken off stderr here and logged instead,
at INFO level, on the ``cortexmt.envs.adroit`` logger when the Adroit backend is loaded:
``logging.basicConfig(level=logging.INFO)`` (before the first Adroit ``gym.make``) shows
it. Only that notice is moved; any other notification gymnasium-robotics carries still
prints.
"""

import os
import sys
import warnings

#: The notice gymnasium-robotics would print, moved to logging (see the module docstring).
_ADROIT_REWARD_NOTICE = "reward functions were updated in v1.2.1"
_held_notices: list[str] = []


def _hold_adroit_reward_notice() -> None:
    """Takes the Adroit reward notice out of the notifications gymnasium-robotics prints."""
    if "gymnasium_robotics" in sys.modules:
        return  # already imported: it has printed whatever it prints
    try:
        from farama_notifications import notifications
    except ImportError:
        return
    by_version = notifications.get("gymnasium_robotics")
    if not isinstance(by_version, dict):
        return
    for version, message in list(by_version.items()):
        if isinstance(message, str) and _ADROIT_REWARD_NOTICE in message:
            del by_version[version]
            if message not in _held_notices:
                _held_notices.append(message)


_hold_adroit_reward_notice()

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
    # llvmpipe's rasteriser threads do not survive a fork, so a forked child that renders
    # (an async vector env's worker) would wait for them for ever; with 0 it rasterises on
    # the calling thread, which gives the same frames. Read when the first GL context is
    # created, so it must be set before any rendering.
    os.environ.setdefault("LP_NUM_THREADS", "0")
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
    ObservationConfig,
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
    "ObservationConfig",
    "RenderSettings",
    "TaskSpec",
    "evaluate",
    "get_task",
    "select_tasks",
]
__version__ = "0.1.0"


def evaluate(agent, tasks="known", split="test", episodes=10, out=None, **options):
    """Scores an :class:`~cortexmt.agents.Agent` object or a registered agent's name on the
    fixed episodes of ``split``; returns the results (``cortexmt-eval``'s schema) and writes
    them to ``out`` only if given. See :func:`cortexmt.evaluation.evaluate_agent`."""
    from cortexmt.evaluation import evaluate_agent

    return evaluate_agent(agent, tasks, split, episodes, out, **options)


register_all()
