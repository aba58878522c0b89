"""SIGINT and SIGTERM as a stop request: the one helper every uavlink process uses.

Every process stops cleanly on either signal (Ctrl-C, a launcher's stop,
:mod:`uavlink.process.lifeline`): the handler only passes the signal to a small thread of its
own, which sets a :class:`threading.Event` (and calls an optional callback), and the
process's own loop notices and closes what it opened.

The handler itself takes no lock. Python runs a handler in the main thread between two
bytecodes, wherever that thread is, so a handler that set an Event could interrupt a frame
holding that Event's lock (the main thread inside ``Event.set`` or ``Event.wait``, or
another handler's ``set``: a second signal during the first) and then wait for it forever.
A ground station on a host whose launcher was killed got SIGTERM twice that way and hung
in its handlers. The handler writes the signal's number to a pipe instead (no lock, never
blocking), and the thread does the rest.
:class:`StopRequest` is that pair for a process that builds what stops (a recorder, a clock)
after the handlers are in place; :func:`uavlink.bus.session.process_session` installs it
around a process's Zenoh session.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

__all__ = ["STOP_SIGNALS", "StopRequest", "install_stop_signals"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def install_stop_signals(
    stop: threading.Event | None = None, on_stop: Callable[[str], None] | None = None
) -> Callable[[], None]:
    """Make SIGINT and SIGTERM call ``on_stop(signal name)`` and then set ``stop``, from a
    thread of their own, moments after the signal (module docstring).

    Python runs signal handlers in the main thread only, so from any other thread (a test,
    a library caller) this installs nothing. Returns ``restore()``, which puts back the
    handlers that were there before (a no-op when nothing was installed): a library
    function restores them when it returns, a process ``main`` need not.
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)

    def deliver() -> None:
        with os.fdopen(read_fd, "rb", buffering=0) as pipe:
            while signums := pipe.read(64):  # b"": restore() closed the other end
                for signum in signums:
                    if on_stop is not None:
                        on_stop(signal.Signals(signum).name)
                    if stop is not None:
                        stop.set()

    threading.Thread(target=deliver, name="uavlink-stop-signals", daemon=True).start()

    def handler(signum: int, frame: FrameType | None) -> None:
        with contextlib.suppress(OSError):  # closed (restored), or 64 KiB of signals pending
            os.write(write_fd, bytes([signum]))

    previous: dict[signal.Signals, Any] = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}

    def restore() -> None:
        if not previous:
            return
        while previous:
            sig, old = previous.popitem()
            signal.signal(sig, signal.SIG_DFL if old is None else old)  # None: not from Python
        os.close(write_fd)  # the thread reads what is left, then ends

    return restore


class StopRequest:
    """One process's stop request: ``event``, set by SIGINT/SIGTERM (or by the process).

    Install it with ``install_stop_signals(request.event, request)``. :meth:`then` adds a
    callback that is given the signal's name when one comes, or at once if one came
    already: a process can install the handlers first and hand over to what it builds
    afterwards (the recorder's or the clock's own ``stop``) without losing a signal that
    arrived in between. A signal arriving while :meth:`then` runs may call that callback
    twice, so callbacks must be idempotent (a stop is).
    """

    def __init__(self, event: threading.Event | None = None) -> None:
        self.event = event if event is not None else threading.Event()
        self.signal: str | None = None  # the name of the signal that asked, if one did
        self._callbacks: list[Callable[[str], None]] = []

    def then(self, callback: Callable[[str], None]) -> None:
        """Call ``callback(signal name)`` on a stop signal (now, if one came already)."""
        self._callbacks.append(callback)
        if self.signal is not None:
            callback(self.signal)

    def __call__(self, name: str) -> None:
        """The handler's part: remember the signal and pass it to the callbacks."""
        self.signal = name
        for callback in list(self._callbacks):
            callback(name)
