"""SIGINT and SIGTERM as a stop request: the one helper every uavlink process uses.

Every process stops cleanly on either signal (Ctrl-C, a launcher's stop,
:mod:`uavlink.process.lifeline`): the handler only sets a :class:`threading.Event` (and calls an
optional callback), and the process's own loop notices and closes what it opened.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

__all__ = ["STOP_SIGNALS", "install_stop_signals"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def install_stop_signals(
    stop: threading.Event | None = None, on_stop: Callable[[str], None] | None = None
) -> Callable[[], None]:
    """Make SIGINT and SIGTERM call ``on_stop(signal name)`` and then set ``stop``.

    Python runs signal handlers in the main thread only, so from any other thread (a test,
    a library caller) this installs nothing. Returns ``restore()``, which puts back the
    handlers that were there before (a no-op when nothing was installed): a library
    function restores them when it returns, a process ``main`` need not.
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum: int, frame: FrameType | None) -> None:
        if on_stop is not None:
            on_stop(signal.Signals(signum).name)
        if stop is not None:
            stop.set()

    previous: dict[signal.Signals, Any] = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}

    def restore() -> None:
        while previous:
            sig, old = previous.popitem()
            signal.signal(sig, signal.SIG_DFL if old is None else old)  # None: not from Python

    return restore
