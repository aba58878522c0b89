"""Free loopback ports: fresh for every run and test (docs/reference/conventions.md,
"Network hygiene"); the one home of port picking in uavlink and its tests."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterable

__all__ = ["free_tcp_port", "free_udp_base", "free_udp_port"]


def _free_port(kind: socket.SocketKind) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_STREAM)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_DGRAM)


def free_udp_base(offsets: Iterable[int], *, start: int = 20000, stop: int = 60000) -> int:
    """A base B such that every UDP port B + offset is free on 127.0.0.1 (randomised start)."""
    offsets = list(offsets)
    span = max(offsets) + 1
    first = start + (os.getpid() * 97 + time.monotonic_ns() // 1000) % (stop - start - span)
    for base in range(first, stop - span, span):
        socks = []
        try:
            for off in offsets:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(sock)
                sock.bind(("127.0.0.1", base + off))
            return base
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
    raise RuntimeError("no free UDP port range on 127.0.0.1")
