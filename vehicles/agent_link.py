"""The agent's MAVLink link to its vehicle: a UDP socket and a 1 Hz heartbeat around the
sans-IO :class:`~uavlink.mavlink.client.VehicleClient`, and the waits of the agent's setup
and tick (docs/reference/mavlink.md, "The formation agent"). One thread
(:class:`LinkReader`) reads the sockets of all the agents of a process and sends their
heartbeats; once the process's tick loop starts it takes the reading over
(:meth:`LinkReader.hand_over`): a wait for telemetry reads the link's socket itself, so a
datagram is not handed from one thread to another, and the thread only sends heartbeats.

One lock (a :class:`threading.Condition`) guards the client and the socket: a frame is
packed and sent under it, so the frames leave in sequence-number order whichever thread
sends (the tick loop, the heartbeat thread, Zenoh callbacks); the reader parses under it
and wakes the waiters. After :meth:`VehicleLink.close` sends are no-ops, so a late sender
never writes to a closed socket.
"""

from __future__ import annotations

import logging
import math
import select
import selectors
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from uavlink.core.airframe import Airframe
from uavlink.errors import UserError
from uavlink.mavlink.client import Position, VehicleClient
from uavlink.mavlink.params import AIRFRAME_PARAM_IDS
from uavlink.mavlink.states import Mode
from uavlink.process.addresses import local_address_towards
from uavlink.process.datagrams import MAX_DATAGRAM

__all__ = ["LinkReader", "VehicleLink"]

_log = logging.getLogger("uavlink.agent")
_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_ASK_AGAIN_S = 0.5  # wall seconds between requests for a late LOCAL_POSITION_NED
HEARTBEAT_PERIOD_S = 1.0


class LinkReader:
    """One thread for the vehicle links of a process: it reads every link's socket (one
    ``select`` over them all) and passes each datagram to its link, and sends each link's
    HEARTBEAT once a second once :meth:`VehicleLink.start_heartbeat` asked for it. Started
    by its first link, stopped by :meth:`stop`. After :meth:`hand_over` it reads no more:
    each link's waits read its socket (:meth:`VehicleLink.wait_position`)."""

    def __init__(self) -> None:
        self._selector = selectors.DefaultSelector()
        self._lock = threading.Lock()  # the links, and a socket's reading against its closing
        self._links: dict[int, VehicleLink] = {}  # by socket fd
        self._beats: dict[int, tuple[VehicleLink, threading.Event, float]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = socket.socketpair()  # ends the thread's select at once
        self._wake_r.setblocking(False)
        self._selector.register(self._wake_r, selectors.EVENT_READ)
        self._handed_over = threading.Event()  # asked for: the sockets are the waiters' now
        self._parked = threading.Event()  # the thread reads no socket any more
        self.direct = False  # the links' waits read their sockets (after hand_over)

    def add(self, link: VehicleLink) -> None:
        with self._lock:
            self._links[link.sock.fileno()] = link
            self._selector.register(link.sock, selectors.EVENT_READ)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="agent-mavlink", daemon=True)
                self._thread.start()

    def beat(self, link: VehicleLink, stop: threading.Event) -> None:
        """Send ``link``'s HEARTBEAT every second from now until ``stop`` or its removal."""
        with self._lock:
            self._beats[link.sock.fileno()] = (link, stop, time.monotonic() + HEARTBEAT_PERIOD_S)

    def remove(self, link: VehicleLink) -> None:
        """Read ``link``'s socket no more (before it is closed)."""
        with self._lock:
            fd = link.sock.fileno()
            if self._links.pop(fd, None) is not None:
                self._selector.unregister(link.sock)
            self._beats.pop(fd, None)

    def hand_over(self) -> None:
        """From now on the links' waits read their sockets themselves (the tick loop's
        thread) and this thread only sends heartbeats; returns once it reads no more."""
        self._handed_over.set()
        if self._thread is not None and self._thread.is_alive():
            self._wake_w.send(b"\0")
            while not self._parked.wait(0.5) and self._thread.is_alive():
                pass
        self.direct = True

    def stop(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._wake_w.send(b"\0")
            self._thread.join(timeout=5.0)
        self._selector.close()
        self._wake_r.close()
        self._wake_w.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._handed_over.is_set():  # heartbeats only, each when it is due
                self._parked.set()
                self._stop.wait(self._until_next_beat())
            else:
                for key, _ in self._selector.select(timeout=0.2):
                    if key.fileobj is self._wake_r:
                        self._wake_r.recv(64)
                    else:
                        self._read(key.fd)
            self._heartbeats()

    def _until_next_beat(self) -> float:
        with self._lock:
            due = min((beat[2] for beat in self._beats.values()), default=math.inf)
        return min(0.2, max(0.0, due - time.monotonic()))

    def _read(self, fd: int) -> None:
        with self._lock:
            link = self._links.get(fd)
            if link is None:  # removed since select() returned
                return
            try:
                data, address = link.sock.recvfrom(MAX_DATAGRAM)
            except OSError:  # e.g. an ICMP error reported on the socket: passed over
                return
        try:
            link.on_datagram(data, address)
        except Exception:  # one link's bad moment never makes the others deaf
            _log.exception("agent %d: reading its vehicle's datagram failed", link.sysid)

    def _heartbeats(self) -> None:
        now = time.monotonic()
        with self._lock:
            due = [(fd, beat) for fd, beat in self._beats.items() if beat[2] <= now]
            for fd, (link, stop, _) in due:
                if stop.is_set():
                    del self._beats[fd]
                else:
                    self._beats[fd] = (link, stop, now + HEARTBEAT_PERIOD_S)
        for _, (link, stop, _) in due:
            if not stop.is_set():
                link.send_heartbeat()


class VehicleLink:
    """UDP to the vehicle at ``vehicle`` (an IPv4 address and port), as the companion
    computer of ``sysid``; :attr:`client` holds what the vehicle said (read it under
    :attr:`cond`). With ``signing_key`` it signs what it sends and takes only frames signed
    with it. ``reader``: the process's :class:`LinkReader` (by default one of its own).

    The socket binds ``bind`` (a free port), by default the local address the kernel routes
    to the vehicle from: 127.0.0.1 for a vehicle on loopback (Linux refuses to send from
    loopback to another host), the interface's own address for a vehicle elsewhere
    (docs/multihost.md)."""

    def __init__(
        self,
        sysid: int,
        vehicle: tuple[str, int],
        signing_key: bytes | None = None,
        bind: str | None = None,
        reader: LinkReader | None = None,
    ) -> None:
        self.sysid = sysid
        self.vehicle = vehicle
        self.client = VehicleClient(sysid, signing_key=signing_key, signing_unix_s=time.time())
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host = bind if bind is not None else local_address_towards(vehicle[0])
        try:
            self.sock.bind((host, 0))
        except OSError as exc:
            self.sock.close()
            raise UserError(f"--bind {host}: cannot bind: {exc.strerror or exc}") from None
        self.sock.settimeout(0.2)
        self.cond = threading.Condition()  # an RLock: senders may hold it already
        self.send_errors = 0
        self._closed = False
        self._own_reader = reader is None
        self._reader = LinkReader() if reader is None else reader
        self._reader.add(self)

    @property
    def codec(self) -> mavlink.MAVLink:
        """The client's codec (its ``*_encode`` methods build messages for :meth:`send`)."""
        return self.client.codec

    # -- sending --------------------------------------------------------------------------

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack ``msg`` with the next sequence number and send it (a no-op once closed)."""
        with self.cond:
            if not self._closed:
                self._sendto(self.client.pack(msg))

    def forward(self, frame: bytes) -> None:
        """A frame someone else published on our ``mavlink/up``: pass it to the vehicle."""
        with self.cond:
            if not self._closed:
                self._sendto(frame)

    def _send_built(self, build: Callable[..., bytes], *args: Any) -> None:
        """Send the frame ``build(*args)`` makes (a :class:`VehicleClient` method), packed
        under the lock (a no-op once closed)."""
        with self.cond:
            if not self._closed:
                self._sendto(build(*args))

    def _sendto(self, frame: bytes) -> None:
        try:
            self.sock.sendto(frame, self.vehicle)
        except OSError:  # e.g. ICMP port unreachable: the vehicle is gone (counted)
            self.send_errors += 1

    def request_message(self, message_id: int) -> None:
        self._send_built(self.client.request_message, message_id)

    def set_attitude_target(self, time_boot_ms: int, q: list[float], thrust: float) -> None:
        self._send_built(self.client.set_attitude_target, time_boot_ms, q, thrust)

    def request_offboard_if_not(self) -> None:
        """MAV_CMD_DO_SET_MODE to OFFBOARD, unless the last HEARTBEAT said OFFBOARD."""
        with self.cond:
            if not self.client.offboard:
                self._send_built(self.client.set_mode, Mode.OFFBOARD)

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int | None:
        """COMMAND_LONG and wait for its COMMAND_ACK (result, or None on timeout); sent
        again every 0.5 s until it is answered."""
        with self.cond:
            self.client.acks.pop(command, None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._send_built(self.client.command_long, command, *params)
            with self.cond:
                if self.cond.wait_for(lambda: command in self.client.acks, timeout=0.5):
                    return self.client.acks[command]
        return None

    def start_heartbeat(self, stop: threading.Event) -> None:
        """HEARTBEAT (MAV_STATE_ACTIVE) once a second until ``stop`` or :meth:`close`, so the
        vehicle keeps the agent as a peer (sent by the :class:`LinkReader`'s thread)."""
        self._reader.beat(self, stop)

    def send_heartbeat(self) -> None:
        self._send_built(self.client.heartbeat)

    # -- receiving ------------------------------------------------------------------------

    def read_socket(self, timeout_s: float) -> None:
        """Once the reader handed the socket over: wait up to ``timeout_s`` for a datagram,
        then take every one that has come (:meth:`on_datagram`)."""
        watched = [self.sock]
        wait_s = timeout_s
        while not self._closed:  # (the socket keeps its timeout: a select before each read)
            try:
                if not select.select(watched, [], [], wait_s)[0]:
                    return
                data, address = self.sock.recvfrom(MAX_DATAGRAM)
            except (OSError, ValueError):  # an ICMP error reported on the socket: passed
                return  # over (read again at the next wait); ValueError: closed meanwhile
            self.on_datagram(data, address)
            wait_s = 0.0

    def on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """A datagram on the socket (from :class:`LinkReader`): read if the vehicle's."""
        if addr != self.vehicle:
            return
        with self.cond:
            messages = self.client.receive(data, time.monotonic())
            for msg in messages:
                if msg.get_type() == "STATUSTEXT":
                    _log.info("vehicle %d says: %s", self.sysid, msg.text)
            if messages:  # (a frame the client does not read satisfies no wait)
                self.cond.notify_all()

    # -- the waits of setup and tick ------------------------------------------------------

    def wait_heartbeat(self, stop: threading.Event, timeout_s: float, address: str) -> None:
        """Until the vehicle's first HEARTBEAT, asking for one every 0.5 s (a lockstep
        vehicle waiting for tick 0 streams nothing yet); UserError past ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while self.client.heartbeats == 0:
                if time.monotonic() > deadline or stop.is_set():
                    raise UserError(f"no heartbeat from vehicle {self.sysid} at {address}")
                self._send_built(self.client.heartbeat, 0)
                self.request_message(mavlink.MAVLINK_MSG_ID_HEARTBEAT)
                self.cond.wait(0.5)

    def read_airframe(self, timeout_s: float) -> Airframe:
        """The vehicle's airframe from its parameters (PARAM_REQUEST_LIST, then reads of gaps)."""
        deadline = time.monotonic() + timeout_s
        self._send_built(self.client.param_request_list)
        wanted = set(AIRFRAME_PARAM_IDS.values())
        while time.monotonic() < deadline:
            with self.cond:
                self.cond.wait_for(lambda: not self.client.missing_params(wanted), timeout=1.0)
                missing = self.client.missing_params(wanted)
            if not missing:
                break
            for pid in sorted(missing):
                self._send_built(self.client.param_request_read, pid)
        else:
            raise UserError(
                f"vehicle {self.sysid} did not send its airframe parameters within {timeout_s:g} s"
            )
        with self.cond:
            airframe = self.client.airframe()
        assert airframe is not None
        return airframe

    def wait_position(
        self, time_ms: int, timeout_s: float, gone: Callable[[], bool] | None = None
    ) -> Position | None:
        """LOCAL_POSITION_NED stamped ``time_ms`` (asks for it again if it is late); None
        after ``timeout_s`` (may be ``math.inf``), or at once if ``gone()`` says the vehicle
        is gone."""
        started = time.monotonic()
        deadline = started + timeout_s  # (math.inf: until it comes or gone() says so)
        ask_at = started + 0.05
        direct = self._reader.direct  # this thread reads the socket (not the reader's)
        wait_s = 0.0
        while True:
            if direct:
                self.read_socket(wait_s)
            with self.cond:
                found = self.client.position_at(time_ms)
                if found is not None:
                    return found
                if self.client.moved_past(time_ms):
                    return None  # the vehicle has moved past t (it was not waiting for us)
                now = time.monotonic()
                remaining = deadline - now
                if remaining <= 0 or (gone is not None and gone()):
                    return None
                if now >= ask_at:  # a lost datagram, or the stream is not aligned: request
                    ask_at = now + _ASK_AGAIN_S  # one, and again while none comes
                    self.request_message(_LOCAL_POSITION_NED)
                wait_s = min(remaining, 0.05)
                if not direct:
                    self.cond.wait(wait_s)

    def wait_start_position(self, stop: threading.Event, timeout_s: float) -> Position | None:
        """The sample at t = 0, or else the first one that comes, asking for one every 0.5 s
        (a vehicle waiting for tick 0 streams nothing)."""
        start = self.wait_position(0, 0.0)
        deadline = time.monotonic() + timeout_s
        while start is None and time.monotonic() < deadline and not stop.is_set():
            self.request_message(_LOCAL_POSITION_NED)
            with self.cond:
                self.cond.wait_for(lambda: bool(self.client.positions), timeout=0.5)
                start = self.client.first_position()
        return start

    def newest_position_at(
        self, time_ms: int, max_age_ms: int = 1000
    ) -> tuple[int, list[float], list[float]] | None:
        """The newest LOCAL_POSITION_NED at most ``max_age_ms`` of simulation time older than
        ``time_ms`` (:meth:`VehicleClient.newest_position_at`)."""
        with self.cond:
            return self.client.newest_position_at(time_ms, max_age_ms)

    def heard_within(self, max_age_s: float) -> bool:
        with self.cond:
            return self.client.heard_within(time.monotonic(), max_age_s)

    def close(self) -> None:
        """Stop reading and the heartbeat, then close the socket; later sends are no-ops."""
        self._reader.remove(self)
        if self._own_reader:
            self._reader.stop()
        with self.cond:
            self._closed = True
            self.sock.close()
