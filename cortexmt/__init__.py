"""CortexMT: 27 robot tasks behind one Gymnasium interface, for multi-task visual policies.

``import cortexmt`` registers every task as ``CortexMT/<benchmark>-<task>-v0``; no
simulator is imported until a task is made.

Rendering is headless: unless ``MUJOCO_GL`` is already set, it is set to ``osmesa``
here (set ``MUJOCO_GL=egl`` on a GPU machine). Simulators may be imported before or after
``cortexmt``: if MuJoCo was imported first, and so loaded another GL backend, the renderer
loads the one named here when it is first made (see :mod:`cortexmt.rendering`).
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

os.environ.setdefault("MUJOCO_GL", "osmesa")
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

# The GL settings above are read by MuJoCo's import (and Mesa's first context), so they come
# before any import that may bring MuJoCo in, hence the late imports.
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


def evaluate(agent, tasks="known", split="test", episodes=100, out=None, **options):
    """Scores an :class:`~cortexmt.agents.Agent` object or a registered agent's name on the
    fixed episodes of ``split``; returns the results (``cortexmt-eval``'s schema) and writes
    them to ``out`` only if given. See :func:`cortexmt.evaluation.evaluate_agent`.

    The defaults are ``cortexmt-eval``'s (``EvalConfig``'s: test split, 100 episodes per
    task); written out here so that ``import cortexmt`` stays light, and held equal to
    those by a test. On a subset of an aggregate's tasks, ``results["aggregates"]`` holds
    the mean over the tasks run as ``<key>_subset`` (``tasks_avg_subset``)."""
    from cortexmt.evaluation import evaluate_agent

    return evaluate_agent(agent, tasks, split, episodes, out, **options)


register_all()
