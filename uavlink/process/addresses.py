"""UDP addresses and vehicle ids on the command line: one syntax for every option.

``udp:HOST:PORT`` (docs/reference/cli.md, "UDP addresses"): HOST an IPv4 address or a host
name, PORT 1-65535, or 0 (a free port) for an option that listens. Two shorthands: the
``udp:`` may be left out (``127.0.0.1:14550``), and an empty HOST means 127.0.0.1
(``udp::14550``, ``udp:14550``). IPv6 and other schemes (``tcp:``, ``udpin:``) are refused:
every socket of uavlink is IPv4 UDP.

A bare HOST (``--bind HOST``, the host of a ``--port-base`` pack's sockets) is the HOST
part of that syntax alone (:func:`parse_host`). A socket that talks to one peer binds the
local address the kernel routes to that peer from (:func:`local_address_towards`): loopback
for a peer on loopback, the interface's own address for a peer on another host.

Vehicle ids (``--sysid`` of a process hosting several): ``3``, ``1-4`` or ``1-4,7,9``.
"""

from __future__ import annotations

import socket
import struct
import sys

from uavlink.errors import UserError

__all__ = [
    "DEFAULT_HOST",
    "IDS_METAVAR",
    "ids_text",
    "interface_towards",
    "local_address_towards",
    "parse_host",
    "parse_ids",
    "parse_udp",
    "resolve_udp",
]

DEFAULT_HOST = "127.0.0.1"


def _valid_host(host: str) -> bool:
    return not any(c in host for c in ":[]/") and not any(c.isspace() for c in host)


def parse_udp(text: str, option: str, *, listen: bool = False) -> tuple[str, int]:
    """``udp:HOST:PORT`` → ``(host, port)``; a :class:`UserError` naming ``option`` otherwise.

    ``listen``: the option binds a socket there, so port 0 (any free port) is allowed.
    The host is not resolved here: a name that does not resolve fails where it is used.
    """
    prefixed = text.startswith("udp:")
    body = text[4:] if prefixed else text
    host, sep, port_text = body.rpartition(":")
    if not sep and not prefixed:
        port_text = ""  # a bare HOST or PORT: not an address
    lowest = 0 if listen else 1
    valid_host = _valid_host(host)
    valid_port = port_text.isascii() and port_text.isdigit() and len(port_text) <= 5
    if not (valid_host and valid_port and lowest <= int(port_text) <= 65535):
        raise UserError(
            f"{option}: expected udp:HOST:PORT with PORT {lowest}-65535, e.g."
            f" udp:127.0.0.1:14550 (docs/reference/cli.md, UDP addresses), got {text!r}"
        )
    return host or DEFAULT_HOST, int(port_text)


def parse_host(text: str, option: str) -> str:
    """``HOST`` (an IPv4 address or a host name, the HOST of ``udp:HOST:PORT``) → itself;
    a :class:`UserError` naming ``option`` otherwise (a port, a scheme, IPv6)."""
    if not text or not _valid_host(text):
        raise UserError(
            f"{option}: expected a HOST (an IPv4 address or a host name, e.g. 127.0.0.1), got {text!r}"
        )
    return text


def resolve_udp(address: tuple[str, int], option: str) -> tuple[str, int]:
    """``(host, port)`` with the host resolved to its IPv4 address (a UserError naming
    ``option`` if it does not resolve): datagrams arrive from addresses, not names."""
    host, port = address
    try:
        return socket.gethostbyname(host), port
    except OSError as exc:
        raise UserError(f"{option}: cannot resolve {host!r}: {exc.strerror or exc}") from None


def local_address_towards(host: str) -> str:
    """The local IPv4 address the kernel sends from to ``host`` (an address): 127.0.0.1 for
    a peer on loopback, the outgoing interface's own for another host. A UDP ``connect``
    picks the route and sends nothing; with no route at all, 127.0.0.1 (the send fails
    later and is counted, as for a vehicle that has gone)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect((host, 9))
        except OSError:
            return DEFAULT_HOST
        return str(probe.getsockname()[0])


_SIOCGIFADDR = 0x8915  # Linux: an interface's IPv4 address


def interface_towards(host: str) -> str | None:
    """The name of the local network interface the kernel sends to ``host`` (an IPv4
    address) through (``lo`` for loopback), or None where that cannot be told (no route,
    not Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    import fcntl

    local = local_address_towards(host)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        for _, name in socket.if_nameindex():
            try:
                reply = fcntl.ioctl(
                    probe.fileno(), _SIOCGIFADDR, struct.pack("256s", name.encode()[:15])
                )
            except OSError:  # no IPv4 address on it
                continue
            if socket.inet_ntoa(reply[20:24]) == local:
                return name
    return None


IDS_METAVAR = "IDS"


def parse_ids(text: str, option: str) -> list[int]:
    """``"3"``, ``"1-4"`` or ``"1-4,7,9"`` → the MAVLink system ids (1-255), in order and
    each once; a UserError line otherwise. The ``--sysid`` of a process hosting several."""
    ids: list[int] = []
    for part in str(text).split(","):
        first, dash, last = part.strip().partition("-")
        try:
            lo = int(first)
            hi = int(last) if dash else lo
        except ValueError:
            raise UserError(
                f"{option}: expected an id, a range like 1-4 or a list like 1-4,7, got {text!r}"
            ) from None
        if not (1 <= lo <= 255 and 1 <= hi <= 255):
            raise UserError(f"{option} must be within 1..255, got {text!r}")
        if hi < lo:
            raise UserError(f"{option}: range {part.strip()!r} runs backwards")
        ids.extend(range(lo, hi + 1))
    if len(set(ids)) != len(ids):
        raise UserError(f"{option}: an id is named twice in {text!r}")
    return ids


def ids_text(ids: list[int]) -> str:
    """The spelling :func:`parse_ids` reads back: ``3``, ``1-4`` or ``1,2,5``."""
    if len(ids) > 1 and ids == list(range(ids[0], ids[-1] + 1)):
        return f"{ids[0]}-{ids[-1]}"
    return ",".join(map(str, ids))
