"""Polling for tests that watch other processes: they end on their own clock, not the test's."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(condition: Callable[[], object], seconds: float, why: Callable[[], str]) -> None:
    """Return once ``condition()`` is true; fail with ``why()`` if it is not within ``seconds``.

    ``why`` is called only on failure, so it may read what the watched process printed.
    """
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, why()
        time.sleep(0.05)
