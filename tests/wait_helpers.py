"""Waiting in a test for something another process, thread or peer does: a bound, not a
measured time (a loaded machine may take long; a test fails only past the bound)."""

from __future__ import annotations

import time
from collections.abc import Callable

WAIT_S = 30.0  # wall seconds any one expected reaction may take on a loaded machine


def until(condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
    """Return once ``condition()`` holds; AssertionError naming ``what`` past ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {what}")
        time.sleep(0.01)
