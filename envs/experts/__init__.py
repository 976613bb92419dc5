"""Privileged experts (they read simulator state) that make CortexMT's demonstrations.

- MetaWorld: the library's scripted policies, kept successful to the last step
  (:mod:`cortexmt.envs.experts.metaworld`).
- DMC: state-based SAC actors, trained by ``cortexmt-train-expert``, shipped as safetensors
  and run with numpy alone (:mod:`cortexmt.envs.experts.dmc`).
- Adroit relocate: a phased scripted controller (reach, descend, grasp, carry) driving
  the palm by damped least squares (:mod:`cortexmt.envs.experts.adroit`).
- Adroit pen: predictive sampling on the env's own model with ``mujoco.rollout``
  (:mod:`cortexmt.envs.experts.adroit_pen`), ~20 s of CPU per episode.

Every expert has ``reset()`` and ``act(backend) -> native action``, where ``backend`` is
the task's unwrapped CortexMT env.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Expert(Protocol):
    def reset(self) -> None: ...

    def act(self, backend) -> np.ndarray: ...


def make_expert(task: str) -> Expert:
    """The shipped expert of ``task`` (a task name or env id)."""
    from cortexmt.catalogue import get_task

    spec = get_task(task)
    if spec.benchmark == "metaworld":
        from cortexmt.envs.experts.metaworld import MetaWorldExpert

        return MetaWorldExpert(spec.name)
    if spec.benchmark == "dmc":
        from cortexmt.envs.experts.dmc import DMCExpert

        return DMCExpert(spec.name)
    if spec.name == "adroit-relocate":
        from cortexmt.envs.experts.adroit import RelocateExpert

        return RelocateExpert(spec.name)
    from cortexmt.envs.experts.adroit_pen import PenExpert

    return PenExpert(spec.name)
