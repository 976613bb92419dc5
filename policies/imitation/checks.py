"""Checks every training configuration makes of its numbers, so that a bad value is refused
with its name when the run is configured, not found as a NaN loss or an empty epoch later."""

from __future__ import annotations

import math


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
