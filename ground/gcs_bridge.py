"""The GCS bridge's I/O around :class:`ground.bridge.Bridge` (docs/bridge.md).

One UDP socket for every ground station (GCS): the swarm's MAVLink from Zenoh
``vehicle/<id>/mavlink/down`` goes out on it, and what the GCS peers send is routed to
``vehicle/<id>/mavlink/up``. It runs inside the station (``uavlink ground --gcs ...``) or
alone (``uavlink ground --bridge-only``, :func:`run_bridge`). With a signing key, what a GCS
sends must be signed with it (:class:`~ground.bridge.Bridge` drops and counts the
rest: the bridge is the swarm's edge for GCS input).
"""

from __future__ import annotations

import argparse
import logging
import socket
import sys
import threading
import time
from collections.abc import Callable, Hashable, Iterable
from typing import Any

import msgspec

from ground.bridge import Bridge
from uavlink.bus import records
from uavlink.bus.keys import key, parse_key, vehicle_key
from uavlink.bus.messages import Clock, decode
from uavlink.bus.session import (
    ZenohOptions,
    declare_publisher,
    process_session,
    sim_time_attachment,
)
from uavlink.errors import UserError
from uavlink.process.addresses import parse_udp
from uavlink.process.datagrams import start_receiver
from uavlink.process.signing import signing_key_from_args
from uavlink.scenario import load_scenario

__all__ = ["GcsBridge", "announce_bridge", "bridge_addresses", "run_bridge", "run_bridge_only"]

_log = logging.getLogger("ground")


class GcsBridge:
    """One UDP socket for every ground station; Zenoh ``mavlink/down`` in, ``mavlink/up`` out.

    Zenoh delivers vehicle frames on its own threads (:meth:`_on_down` sends them on the
    socket); a reader thread routes what the GCS peers send. ``sim_time`` stamps the
    published frames; without it the bridge follows the swarm's ``clock``. ``signing_key``:
    GCS frames must be signed with it (docs/bridge.md, "Signing").
    """

    def __init__(
        self,
        session: Any,
        swarm: str,
        listen: tuple[str, int] = ("127.0.0.1", 0),
        gcs: Iterable[tuple[str, int]] = (),
        vehicles: Iterable[int] = (),
        sim_time: Callable[[], float] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        self.session = session
        self.swarm = swarm
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(listen)
        except OSError as exc:
            self.sock.close()
            raise UserError(f"--gcs-listen udp:{listen[0]}:{listen[1]}: {exc.strerror}") from None
        self.sock.settimeout(0.2)
        self.gcs = [self._resolve(a) for a in gcs]
        self.bridge = Bridge(
            vehicles, self.gcs, signing_key=signing_key, signing_unix_s=time.time()
        )
        self._warned_unsigned = 0  # bad_signature when last warned about
        self.lock = threading.Lock()
        self._t = 0.0
        self._sim_time = sim_time or (lambda: self._t)
        self._pubs: dict[int, Any] = {}
        self._stop = threading.Event()
        self._entities: list[Any] = [
            session.declare_subscriber(key(swarm, "vehicle/*/mavlink/down"), self._on_down),
            # lockstep vehicles' frames of a tick (uavlink.bus.records): those they sent
            session.declare_subscriber(key(swarm, "records/vehicle/*"), self._on_records),
        ]
        if sim_time is None:
            self._entities.append(session.declare_subscriber(key(swarm, "clock"), self._on_clock))
        self._reader = start_receiver(self.sock, self._from_gcs, self._stop, "gcs-bridge")

    @staticmethod
    def _resolve(address: tuple[str, int]) -> tuple[str, int]:
        try:
            info = socket.getaddrinfo(address[0], address[1], socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise UserError(f"--gcs udp:{address[0]}:{address[1]}: {exc}") from None
        host, port = info[0][4][:2]
        return str(host), int(port)

    @property
    def address(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def _on_clock(self, sample: Any) -> None:
        try:
            self._t = decode(sample.payload.to_bytes(), Clock).t
        except msgspec.MsgspecError:
            return

    def _on_down(self, sample: Any) -> None:
        parsed = parse_key(str(sample.key_expr))
        if parsed is None or parsed.sysid is None:
            return
        frame = sample.payload.to_bytes()
        with self.lock:
            peers = self.bridge.from_vehicle(parsed.sysid, frame, time.monotonic())
        self._send(frame, peers)

    def _on_records(self, sample: Any) -> None:
        unpacked = records.unpack(sample.payload.to_bytes(), "vehicle")
        if unpacked is None:
            return
        for sysid, kind, _t_ns, frame in unpacked:
            if kind == records.DOWN:
                with self.lock:
                    peers = self.bridge.from_vehicle(sysid, frame, time.monotonic())
                self._send(frame, peers)

    def _send(self, frame: bytes, peers: list[Hashable] | tuple[Hashable, ...]) -> None:
        for peer in peers:
            try:
                self.sock.sendto(frame, peer)  # type: ignore[call-overload]
            except OSError:  # a GCS that went away; UDP has nothing to retry
                _log.debug("sendto %s failed", peer, exc_info=True)

    def _publisher(self, sysid: int) -> Any:
        pub = self._pubs.get(sysid)
        if pub is None:
            pub = declare_publisher(self.session, vehicle_key(self.swarm, sysid, "mavlink/up"))
            self._pubs[sysid] = pub
            self._entities.append(pub)
        return pub

    def _from_gcs(self, data: bytes, addr: tuple[str, int]) -> None:
        """A GCS peer's datagram (on the receiver thread): routed to vehicles and peers."""
        with self.lock:
            routes = self.bridge.from_gcs(addr[:2], data, time.monotonic())
            refused = self.bridge.counters.bad_signature
        if refused > self._warned_unsigned and (self._warned_unsigned == 0 or refused % 1000 == 0):
            self._warned_unsigned = refused  # once, then every thousandth
            _log.warning(
                "GCS bridge: dropped %d unsigned, badly signed or replayed frames (last from"
                " udp:%s:%d)", refused, addr[0], addr[1],
            )  # fmt: skip
        for route in routes:
            for sysid in route.vehicles:
                self._publisher(sysid).put(
                    route.frame, attachment=sim_time_attachment(self._sim_time())
                )
            self._send(route.frame, route.peers)

    def close(self) -> None:
        self._stop.set()
        self._reader.join(timeout=2.0)
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception:  # the session may be closing already
                _log.debug("undeclare failed", exc_info=True)
        self.sock.close()


def bridge_addresses(
    gcs: tuple[str, ...], listen: str | None
) -> tuple[tuple[str, int], list[tuple[str, int]]]:
    """``--gcs-listen`` (default udp:127.0.0.1:0) and the ``--gcs`` targets, parsed."""
    address = parse_udp(listen, "--gcs-listen", listen=True) if listen else ("127.0.0.1", 0)
    return address, [parse_udp(a, "--gcs") for a in gcs]


def announce_bridge(bridge: GcsBridge) -> None:
    """One line on stderr: where the bridge listens and where it sends."""
    host, port = bridge.address
    to = ", ".join(f"udp:{h}:{p}" for h, p in bridge.gcs) or "the GCS peers that send to it"
    print(f"ground: GCS bridge on udp:{host}:{port} -> {to}", file=sys.stderr, flush=True)


def run_bridge(
    zenoh: ZenohOptions,
    gcs: tuple[str, ...],
    listen: str | None = None,
    vehicles: Iterable[int] = (),
    stop: threading.Event | None = None,
    signing_key: bytes | None = None,
) -> int:
    """Only the bridge (``uavlink ground --bridge-only``): until SIGINT/SIGTERM or ``stop``."""
    address, targets = bridge_addresses(gcs, listen)
    with process_session(zenoh, stop) as (session, request):
        bridge = GcsBridge(
            session, zenoh.swarm, address, targets, vehicles, signing_key=signing_key
        )
        try:
            announce_bridge(bridge)
            while not request.event.wait(0.2):
                pass
            c = bridge.bridge.counters
            print(
                f"ground: GCS bridge: {c.frames_down} frames to the GCS, {c.frames_up} from it, "
                f"{c.bad_datagrams} bad datagrams, {c.unknown_target} for unknown systems"
                + (f", {c.bad_signature} refused signatures" if bridge.bridge.signed else ""),
                file=sys.stderr,
            )
            return 0
        finally:
            bridge.close()


def run_bridge_only(args: argparse.Namespace, zenoh: ZenohOptions) -> int:
    """``uavlink ground --bridge-only``: check its options, then :func:`run_bridge`."""
    if not args.gcs and not args.gcs_listen:
        raise UserError("--bridge-only needs --gcs udp:HOST:PORT and/or --gcs-listen udp:HOST:PORT")
    ids = load_scenario(args.scenario).vehicle_ids if args.scenario else []
    key = signing_key_from_args(getattr(args, "signing_key", None))
    logging.basicConfig(level=logging.WARNING, format="ground: %(message)s", stream=sys.stderr)
    return run_bridge(zenoh, tuple(args.gcs), args.gcs_listen, ids, signing_key=key)
