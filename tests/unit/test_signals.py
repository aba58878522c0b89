"""``uavlink.process.signals.install_stop_signals``: SIGINT/SIGTERM → a stop event, in every process.

Real signals to the own process (``signal.raise_signal``), the handlers put back after
each test; the processes that use it are checked by their own tests (a vehicle, a router,
a recorder stopped with SIGTERM).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator

import pytest

from uavlink.process.signals import STOP_SIGNALS, StopRequest, install_stop_signals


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
    assert names == ["SIGINT"]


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
    assert names == ["SIGTERM", "SIGINT"]
