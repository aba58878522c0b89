"""A UDP receive loop on a thread of its own: how a process reads a socket it does not poll.

The socket has a timeout (``sock.settimeout``): each timeout looks at the stop event again,
so the loop ends within one timeout of ``stop``. Closing the socket ends it too. Any other
``OSError`` (an ICMP error reported on the socket) is passed over: one bad moment on the
network does not make the process deaf.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable

__all__ = ["MAX_DATAGRAM", "receive_datagrams", "start_receiver"]

MAX_DATAGRAM = 65535  # the largest UDP payload: a datagram is never cut short

OnDatagram = Callable[[bytes, tuple[str, int]], None]


def receive_datagrams(sock: socket.socket, on_datagram: OnDatagram, stop: threading.Event) -> None:
    """Call ``on_datagram(data, address)`` for every datagram on ``sock`` until ``stop`` is
    set or the socket is closed (an error raised by ``on_datagram`` ends the loop)."""
    while not stop.is_set():
        try:
            data, address = sock.recvfrom(MAX_DATAGRAM)
        except TimeoutError:
            continue
        except OSError:
            if stop.is_set() or sock.fileno() == -1:
                return
            continue
        on_datagram(data, address)


def start_receiver(
    sock: socket.socket, on_datagram: OnDatagram, stop: threading.Event, name: str
) -> threading.Thread:
    """:func:`receive_datagrams` on a daemon thread called ``name``, started."""
    thread = threading.Thread(
        target=receive_datagrams, args=(sock, on_datagram, stop), name=name, daemon=True
    )
    thread.start()
    return thread
