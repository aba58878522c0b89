"""pymavlink helpers for tests: a connection that has heard the vehicle, and waiting for a
message within a budget of simulation time (docs/testing.md)."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

__all__ = [
    "MessageTimeoutError",
    "Watcher",
    "connect",
    "use_mavlink2",
    "wait_for_message",
    "watch",
]

_HEARTBEAT_EVERY_S = 1.0  # wall seconds: a client that goes quiet stops getting telemetry


def use_mavlink2() -> None:
    """Make pymavlink's ``mavutil`` speak MAVLink 2 from now on (this process): signing is
    MAVLink 2 only, and a ``mavutil`` connection starts as MAVLink 1 unless ``MAVLINK20`` is
    set. It switches by itself once it hears a MAVLink 2 frame; a signed vehicle says nothing
    to a client it cannot verify, so a signing client must switch first. This is what
    ``mavutil`` does when it switches: the variable, then its dialect again."""
    import os

    from pymavlink import mavutil

    if "MAVLINK20" not in os.environ or not mavutil.mavlink.WIRE_PROTOCOL_VERSION.startswith("2"):
        os.environ["MAVLINK20"] = "1"
        mavutil.set_dialect(mavutil.current_dialect)


class MessageTimeoutError(TimeoutError):
    """No message matched within the budget; says what was seen meanwhile."""


def _address(target: Any) -> str:
    return str(getattr(target, "connection", target))


def connect(
    target: Any,
    *,
    source_system: int = 255,
    source_component: int = 190,
    signing_key: bytes | None = None,
    timeout_s: float = 10.0,
) -> Any:
    """A ``pymavlink.mavutil`` connection to ``target`` (a :class:`SitlVehicle`, or a
    pymavlink address) that has received a HEARTBEAT from it.

    It sends HEARTBEATs (as a GCS, 255/190 by default) until the vehicle answers: a uavlink
    vehicle streams to the addresses it hears from. ``signing_key`` signs what it sends
    (the vehicle's key, for a vehicle started with one)."""
    from pymavlink import mavutil

    key = signing_key if signing_key is not None else getattr(target, "signing_key", None)
    if key is not None:
        use_mavlink2()
    conn = mavutil.mavlink_connection(
        _address(target), source_system=source_system, source_component=source_component
    )
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        _send_heartbeat(conn)
        if conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) is not None:
            return conn
    conn.close()
    raise MessageTimeoutError(f"no HEARTBEAT from {_address(target)} within {timeout_s} s")


def wait_for_message(
    conn: Any,
    type: str | Sequence[str],  # pymavlink's own name for it
    condition: Callable[[Any], bool] | None = None,
    *,
    within_s: float,
    speed: float = 1.0,
    wall_timeout_s: float | None = None,
    heartbeat: bool = True,
) -> Any:
    """The first message of ``type`` (a name or names, as pymavlink's ``recv_match``) for
    which ``condition(msg)`` holds, within ``within_s`` seconds of **simulation** time.

    Simulation time is the vehicle's: ``time_boot_ms`` of the messages received meanwhile
    (any type that carries it), counted from the first one, so a budget means the same at
    ``--speed 1`` and ``--speed 50``. A wall-clock bound keeps a stalled vehicle from
    hanging the test: ``wall_timeout_s``, by default ``3 × within_s / speed + 10`` s. With
    ``heartbeat`` the connection sends a GCS HEARTBEAT each wall second meanwhile, so the
    vehicle keeps streaming to it. Raises :class:`MessageTimeoutError` if none matched.
    """
    names = [type] if isinstance(type, str) else list(type)
    wall = wall_timeout_s if wall_timeout_s is not None else 3.0 * within_s / speed + 10.0
    deadline = time.monotonic() + wall
    first_ms: int | None = None
    last_ms: int | None = None
    seen = 0
    next_heartbeat = time.monotonic()
    while True:
        now = time.monotonic()
        if now >= deadline:
            break
        if heartbeat and now >= next_heartbeat:
            _send_heartbeat(conn)
            next_heartbeat = now + _HEARTBEAT_EVERY_S
        msg = conn.recv_match(blocking=True, timeout=min(0.2, max(deadline - now, 0.001)))
        if msg is None or msg.get_type() == "BAD_DATA":
            continue
        stamp = getattr(msg, "time_boot_ms", None)
        if isinstance(stamp, int):
            first_ms = stamp if first_ms is None else first_ms
            last_ms = stamp
        if msg.get_type() in names:
            seen += 1
            if condition is None or condition(msg):
                return msg
        if first_ms is not None and last_ms is not None and last_ms - first_ms > within_s * 1000:
            break
    span = (
        "no simulation time seen"
        if first_ms is None or last_ms is None
        else f"simulation time {first_ms / 1000:.3f}–{last_ms / 1000:.3f} s"
    )
    what = "/".join(names) + ("" if condition is None else " matching the condition")
    raise MessageTimeoutError(
        f"no {what} within {within_s} s of simulation time ({span}; {seen} {'/'.join(names)} seen)"
    )


def _send_heartbeat(conn: Any) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


class Watcher:
    """A pymavlink connection read by a thread of its own, keeping the newest messages of
    each type, and sending a GCS HEARTBEAT every wall second so the vehicle keeps streaming.

    For a vehicle that flies while the test does something else (a held swarm's vehicle
    during ``advance``): a socket that is not read keeps only its first few hundred
    datagrams, and the newest are the ones a test wants. Use :func:`watch`."""

    def __init__(self, conn: Any, *, keep: int = 1000) -> None:
        self.conn = conn
        self._keep = keep
        self._lock = threading.Lock()
        self._by_type: dict[str, deque[Any]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="uavlink-watch", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        next_heartbeat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_heartbeat:
                _send_heartbeat(self.conn)
                next_heartbeat = now + _HEARTBEAT_EVERY_S
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except OSError:  # the connection was closed under it
                return
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            with self._lock:
                kept = self._by_type.get(msg.get_type())
                if kept is None:
                    kept = self._by_type[msg.get_type()] = deque(maxlen=self._keep)
                kept.append(msg)

    def messages(self, type: str) -> list[Any]:  # pymavlink's own name for it
        """The messages of ``type`` received so far, oldest first (the newest ``keep``)."""
        with self._lock:
            return list(self._by_type.get(type, ()))

    def latest(self, type: str) -> Any | None:  # pymavlink's own name for it
        with self._lock:
            kept = self._by_type.get(type)
            return kept[-1] if kept else None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()

    def __enter__(self) -> Watcher:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def watch(target: Any, *, source_system: int = 255, keep: int = 1000) -> Watcher:
    """A :class:`Watcher` on ``target`` (a vehicle of a swarm or a :class:`SitlVehicle`, or a
    pymavlink address). It does not wait for the vehicle: a held swarm's vehicles send
    nothing until the swarm advances."""
    from pymavlink import mavutil

    key = getattr(target, "signing_key", None)
    if key is not None:
        use_mavlink2()
    conn = mavutil.mavlink_connection(
        _address(target), source_system=source_system, source_component=190
    )
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return Watcher(conn, keep=keep)
