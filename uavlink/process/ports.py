"""Free loopback ports: fresh for every run and test (docs/reference/conventions.md,
"Network hygiene"); the one home of port picking in uavlink and its tests."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterable
from pathlib import Path

__all__ = ["ephemeral_ports", "free_tcp_port", "free_udp_base", "free_udp_port"]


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


def ephemeral_ports() -> tuple[int, int]:
    """The kernel's range for sockets bound to port 0 (Linux's
    ``ip_local_port_range``; 32768–60999 where it cannot be read)."""
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[:2]
        return int(low), int(high)
    except (OSError, ValueError):
        return 32768, 60999


def free_udp_base(offsets: Iterable[int], *, start: int = 20000, stop: int | None = None) -> int:
    """A base B such that every UDP port B + offset is free on 127.0.0.1 (randomised start).

    The range is below the kernel's ephemeral ports (:func:`ephemeral_ports`) by default:
    a port found free there stays free until it is bound on purpose, while one among the
    ephemeral ports can be handed to any socket bound to port 0 meanwhile (a swarm's agents
    bind theirs while its vehicles start: a vehicle then found its port taken)."""
    offsets = list(offsets)
    span = max(offsets) + 1
    if stop is None:
        low = ephemeral_ports()[0]
        stop = low if low - start > 4 * span else 65535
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
