"""Privileged experts (they read simulator state) that make CortexMT's demonstrations.

- DMC: state-based SAC actors, trained by ``cortexmt-train-expert``, shipped as safetensors
  and run with numpy alone (:mod:`cortexmt.envs.experts.dmc`).
"""
