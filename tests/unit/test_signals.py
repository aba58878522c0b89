"""``uavlink.process.signals.install_stop_signals``: SIGINT/SIGTERM → a stop event, in every process.

Real signals to the own process (``signal.raise_signal``), the handlers put back after
each test; the processes that use it are checked by their own tests (a vehicle, a router,
a recorder stopped with SIGTERM).
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from uavlink.process.signals import STOP_SIGNALS, StopRequest, install_stop_signals


def eventually(check: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """The callbacks run on the signals' own thread, moments after the signal."""
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


@pytest.fixture(autouse=True)
def _keep_handlers() -> Iterator[None]:
    saved = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


@pytest.mark.parametrize("sig", STOP_SIGNALS)
def test_a_stop_signal_sets_the_event_and_says_which(sig: signal.Signals) -> None:
    stop = threading.Event()
    names: list[str] = []
    install_stop_signals(stop, names.append)
    signal.raise_signal(sig)
    assert stop.wait(10.0)
    assert names == [sig.name]


def test_restore_puts_back_the_previous_handlers() -> None:
    seen: list[int] = []

    def before(signum: int, frame: object) -> None:
        seen.append(signum)

    for sig in STOP_SIGNALS:
        signal.signal(sig, before)
    stop = threading.Event()
    restore = install_stop_signals(stop)
    assert all(signal.getsignal(sig) is not before for sig in STOP_SIGNALS)
    restore()
    assert all(signal.getsignal(sig) is before for sig in STOP_SIGNALS)
    signal.raise_signal(signal.SIGTERM)
    assert seen == [signal.SIGTERM]
    assert not stop.is_set()
    restore()  # twice: nothing more to put back
    assert signal.getsignal(signal.SIGTERM) is before


def test_only_a_callback() -> None:
    """The clock and the recorder stop through their own method, with no event."""
    names: list[str] = []
    install_stop_signals(on_stop=names.append)
    signal.raise_signal(signal.SIGINT)
    assert eventually(lambda: names == ["SIGINT"]), names


def test_outside_the_main_thread_nothing_is_installed() -> None:
    before = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    results: list[object] = []

    def worker() -> None:
        restore = install_stop_signals(threading.Event())
        restore()  # a no-op, not an error, from this thread
        results.append(restore)

    thread = threading.Thread(target=worker)
    thread.start()
    thread.join(10.0)
    assert len(results) == 1
    assert {sig: signal.getsignal(sig) for sig in STOP_SIGNALS} == before


def test_a_stop_request_hands_a_signal_to_callbacks_added_later() -> None:
    """A process installs the handlers first and builds what stops afterwards."""
    request = StopRequest()
    install_stop_signals(request.event, request)
    signal.raise_signal(signal.SIGTERM)
    assert request.event.wait(10.0)
    assert request.signal == "SIGTERM"
    names: list[str] = []
    request.then(names.append)  # added after the signal: called at once
    assert names == ["SIGTERM"]
    signal.raise_signal(signal.SIGINT)
    assert eventually(lambda: names == ["SIGTERM", "SIGINT"]), names


def test_signals_during_a_signal_and_during_the_events_own_lock_never_hang() -> None:
    """The handler takes no lock: a signal that comes while the main thread holds the
    stop event's lock (inside ``Event.set``/``wait``), or while another signal is being
    handled, is still delivered, and the main thread goes on."""
    stop = threading.Event()
    names: list[str] = []
    restore = install_stop_signals(stop, names.append)
    with stop._cond:  # what Event.set and Event.wait hold  # type: ignore[attr-defined]
        signal.raise_signal(signal.SIGTERM)  # the handler runs here, in this frame
        signal.raise_signal(signal.SIGINT)
    assert stop.wait(10.0)
    assert eventually(lambda: names == ["SIGTERM", "SIGINT"]), names
    restore()
