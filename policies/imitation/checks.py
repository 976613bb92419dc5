"""Checks every training configuration makes of its numbers, so that a bad value is refused
with its name when the run is configured, not found as a NaN loss or an empty epoch later;
and the names its choices are checked against. Nothing here needs torch, so a
configuration can be built and read (the leaderboard reads their defaults) without it."""

from __future__ import annotations

import math

#: How often each task is drawn: in proportion to its samples, to their square root, or equally.
TASK_WEIGHTINGS = ("length", "sqrt", "uniform")
#: Storage types of a cached frozen prefix (its tokens are computed in fp32 either way).
PREFIX_DTYPE_NAMES = ("float32", "float16", "bfloat16")


def check_counts(config, names: tuple[str, ...], minimum: int = 1) -> None:
    """Each field in ``names`` (``None`` allowed: the field's own default meaning) is an
    integer of at least ``minimum``."""
    for name in names:
        value = getattr(config, name)
        if value is not None and (isinstance(value, bool) or value < minimum):
            raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_rates(config, names: tuple[str, ...]) -> None:
    """Each field in ``names`` (``None`` allowed) is a finite learning rate above zero."""
    for name in names:
        value = getattr(config, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
