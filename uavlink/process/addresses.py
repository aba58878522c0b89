"""UDP addresses and vehicle ids on the command line: one syntax for every option.

``udp:HOST:PORT`` (docs/reference/cli.md, "UDP addresses"): HOST an IPv4 address or a host
name, PORT 1-65535, or 0 (a free port) for an option that listens. Two shorthands: the
``udp:`` may be left out (``127.0.0.1:14550``), and an empty HOST means 127.0.0.1
(``udp::14550``, ``udp:14550``). IPv6 and other schemes (``tcp:``, ``udpin:``) are refused:
every socket of uavlink is IPv4 UDP.

Vehicle ids (``--sysid`` of a process hosting several): ``3``, ``1-4`` or ``1-4,7,9``.
"""

from __future__ import annotations

from uavlink.errors import UserError

__all__ = ["DEFAULT_HOST", "IDS_METAVAR", "ids_text", "parse_ids", "parse_udp"]

DEFAULT_HOST = "127.0.0.1"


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
    valid_host = not any(c in host for c in ":[]/") and not any(c.isspace() for c in host)
    valid_port = port_text.isascii() and port_text.isdigit() and len(port_text) <= 5
    if not (valid_host and valid_port and lowest <= int(port_text) <= 65535):
        raise UserError(
            f"{option}: expected udp:HOST:PORT with PORT {lowest}-65535, e.g."
            f" udp:127.0.0.1:14550 (docs/reference/cli.md, UDP addresses), got {text!r}"
        )
    return host or DEFAULT_HOST, int(port_text)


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
