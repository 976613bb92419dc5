"""Simulator backends (installed as ``cortexmt.envs``): MetaWorld v3, dm-control, Adroit.

Each module imports its simulator at import time, so the catalogue names them as lazy
``"module:attr"`` entry points and only the simulator of the task being made is loaded.
"""
