"""The client side of a vehicle's MAVLink link, sans-IO: what a companion computer (the
formation agent's :mod:`vehicles.agent_link`) or a benchmark client
(bench/vehicle.py) speaks to one vehicle.

Feed it every datagram from the vehicle with the time it arrived
(:meth:`VehicleClient.receive`): it parses the frames, each datagram on its own, and keeps
what the vehicle said — the custom mode of its HEARTBEATs, its PARAM_VALUEs, the result of
each command's COMMAND_ACK, its recent LOCAL_POSITION_NED samples by ``time_boot_ms``, and
when it last spoke. Ask it for the frames to send (:meth:`~VehicleClient.heartbeat`,
:meth:`~VehicleClient.command_long`, :meth:`~VehicleClient.set_attitude_target`, …): each
is packed with the next sequence number, and signed when the client has a key.

No socket, no thread, no clock: times are the caller's (any monotonic seconds), and the
caller does the waiting and the retrying. Not thread-safe: a caller with threads
serialises its calls.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from uavlink.core.airframe import Airframe
from uavlink.core.frames import model_from_ned
from uavlink.mavlink.params import AIRFRAME_PARAM_IDS
from uavlink.mavlink.states import CUSTOM_MODE, Mode
from uavlink.mavlink.wire import (
    frame_message_id,
    frame_payload,
    new_codec,
    pack_args,
    pack_next,
    parse_datagram,
    single_frame,
    split_frames,
    verify_signed_frame,
)

__all__ = [
    "ATTITUDE_TYPE_MASK",
    "COMPANION_COMPONENT",
    "COMPANION_LINK_ID",
    "READ_MESSAGES",
    "Position",
    "VehicleClient",
]

COMPANION_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
COMPANION_LINK_ID = 1  # the signing link id of a companion's frames (the vehicle signs with 0)
VEHICLE_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
ATTITUDE_TYPE_MASK = 0b0000_0111  # ignore body roll/pitch/yaw rates: attitude + thrust
# The messages the client reads (the rest of what a vehicle streams is not decoded).
READ_MESSAGES = frozenset({
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    mavlink.MAVLINK_MSG_ID_PARAM_VALUE, mavlink.MAVLINK_MSG_ID_COMMAND_ACK,
    mavlink.MAVLINK_MSG_ID_STATUSTEXT,
})  # fmt: skip
_POSITION = mavlink.MAVLink_local_position_ned_message
POSITIONS_KEPT = 128  # LOCAL_POSITION_NED samples kept (pruned to this above twice as many)

# (p, v) in the model frame (x north, y east, z up): LOCAL_POSITION_NED with z and vz negated
Position = tuple[list[float], list[float]]


class VehicleClient:
    """One vehicle seen from its client: what it said, and the frames to send it.

    ``vehicle_sysid`` is the vehicle's system id; the client sends as ``sysid`` (by default
    the vehicle's, as its companion computer does) and ``compid``, and its HEARTBEATs say
    ``mav_type``. Only messages from the vehicle's system are taken. With ``signing_key``
    it signs what it sends (link id ``signing_link_id``, timestamps from ``signing_unix_s``)
    and takes only frames signed with the key, the ones it does not decode too.
    """

    def __init__(
        self,
        vehicle_sysid: int,
        *,
        sysid: int | None = None,
        compid: int = COMPANION_COMPONENT,
        mav_type: int = mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
        signing_key: bytes | None = None,
        signing_link_id: int = COMPANION_LINK_ID,
        signing_unix_s: float = 0.0,
    ) -> None:
        self.vehicle_sysid = vehicle_sysid
        self.mav_type = mav_type
        self.signed = signing_key is not None
        self.codec = new_codec(
            vehicle_sysid if sysid is None else sysid,
            compid,
            signing_key=signing_key,
            signing_link_id=signing_link_id,
            signing_unix_s=signing_unix_s,
        )
        self.positions: dict[int, Position] = {}  # time_boot_ms → sample, in arrival order
        self.newest_ms = -1  # the latest time_boot_ms of a sample (the newest is always kept)
        self.params: dict[str, float] = {}
        self.param_count: int | None = None
        self.custom_mode: int | None = None  # of the last HEARTBEAT
        self.heartbeats = 0
        self.acks: dict[int, int] = {}  # command → MAV_RESULT of its last COMMAND_ACK
        self.last_heard: float | None = None  # when the last datagram came (caller's time)
        self.bad_frames = 0

    # -- receiving ------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> list[mavlink.MAVLink_message]:
        """Take one datagram from the vehicle, received at ``now``; return its messages from
        the vehicle's system (bad frames are counted in :attr:`bad_frames`, never raised).

        A datagram may hold several frames (a vehicle sends a tick's frames together,
        docs/vehicle.md "Datagrams"); each is read on its own. A frame of a message the
        client does not read (:data:`READ_MESSAGES`: the vehicle streams ATTITUDE, VFR_HUD
        … to every peer) is not decoded: it only counts as the vehicle being heard.
        Decoding is most of what a pymavlink client costs. With a key its signature is
        still checked (a frame that fails is a bad frame, and does not count as heard). The
        LOCAL_POSITION_NED of every tick is read from its message's struct layout, as the
        parser reads it, without the parser's byte-by-byte walk. A datagram that is not a
        whole sequence of frames goes to the parser whole."""
        taken: list[mavlink.MAVLink_message] = []
        heard = False
        for frame in split_frames(data) or [data]:
            msgid = frame_message_id(frame) if single_frame(frame) else -1
            if msgid == _POSITION.id:  # (every tick's: read without the parser)
                position = self._position_frame(frame)
                if position is not None:
                    taken += position
                    heard = heard or bool(position) or not self.signed
                    continue
            elif msgid >= 0 and msgid not in READ_MESSAGES:
                if self.signed and not verify_signed_frame(self.codec, frame):
                    self.bad_frames += 1
                    continue
                heard = True
                continue
            try:
                messages, _ = parse_datagram(self.codec, frame)
            except Exception:  # a peer's bad bytes never escape (counted)
                self.bad_frames += 1
                continue
            took = [msg for msg in messages if self._take(msg)]
            taken += took
            # (signed: only a frame with the key is the vehicle's)
            heard = heard or bool(took) or not self.signed
        if heard:
            self.last_heard = now
        return taken

    def _position_frame(self, frame: bytes) -> list[mavlink.MAVLink_message] | None:
        """A LOCAL_POSITION_NED frame read from its message's own struct layout, as the
        parser would read it: ``[msg]`` if taken, ``[]`` if refused (a bad signature,
        counted) or not the vehicle's, None to leave it to the parser (a bad CRC, odd flags
        or length: the parser counts what it refuses)."""
        payload = frame_payload(frame, _POSITION.crc_extra, _POSITION.unpacker.size)
        if payload is None:
            return None
        if self.signed and not verify_signed_frame(self.codec, frame):
            self.bad_frames += 1
            return []
        if frame[5] != self.vehicle_sysid:
            return []
        msg = _POSITION(*_POSITION.unpacker.unpack(payload))
        msg._header = mavlink.MAVLink_header(
            _POSITION.id, frame[2], frame[3], frame[1], frame[4], frame[5], frame[6]
        )
        self._take_position(msg)
        return [msg]

    def _take(self, msg: mavlink.MAVLink_message) -> bool:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.bad_frames += 1
            return False
        if msg.get_srcSystem() != self.vehicle_sysid:
            return False
        if kind == "LOCAL_POSITION_NED":
            self._take_position(msg)
        elif kind == "HEARTBEAT":
            self.custom_mode = msg.custom_mode
            self.heartbeats += 1
        elif kind == "PARAM_VALUE":
            self.params[msg.param_id] = float(msg.param_value)
            self.param_count = msg.param_count
        elif kind == "COMMAND_ACK":
            self.acks[msg.command] = msg.result
        return True

    def _take_position(self, msg: mavlink.MAVLink_message) -> None:
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if not all(math.isfinite(x) for x in values):
            return
        p = model_from_ned((msg.x, msg.y, msg.z))
        v = model_from_ned((msg.vx, msg.vy, msg.vz))
        self.positions[msg.time_boot_ms] = (list(p), list(v))
        self.newest_ms = max(self.newest_ms, msg.time_boot_ms)
        if len(self.positions) > 2 * POSITIONS_KEPT:
            for old in sorted(self.positions)[:-POSITIONS_KEPT]:
                del self.positions[old]

    # -- what the vehicle said ------------------------------------------------------------

    def position_at(self, time_ms: int) -> Position | None:
        """The LOCAL_POSITION_NED sample stamped ``time_ms``, if it came."""
        return self.positions.get(time_ms)

    def moved_past(self, time_ms: int) -> bool:
        """Has a sample later than ``time_ms`` come (so that one will not)?"""
        return self.newest_ms > time_ms

    def first_position(self) -> Position | None:
        """The earliest sample still kept, in arrival order."""
        return next(iter(self.positions.values()), None)

    def newest_position_at(
        self, time_ms: int, max_age_ms: int
    ) -> tuple[int, list[float], list[float]] | None:
        """The newest sample (time_boot_ms, p, v) if it is at most ``max_age_ms`` of
        simulation time older than ``time_ms``, however long ago it came: a vehicle waiting
        for a swarm's start sends nothing for a while, and is not lost for that."""
        if not self.positions or time_ms - self.newest_ms > max_age_ms:
            return None
        p, v = self.positions[self.newest_ms]
        return self.newest_ms, p, v

    def heard_within(self, now: float, max_age_s: float) -> bool:
        return self.last_heard is not None and now - self.last_heard < max_age_s

    @property
    def offboard(self) -> bool:
        """Did the vehicle's last HEARTBEAT say OFFBOARD?"""
        return self.custom_mode == CUSTOM_MODE[Mode.OFFBOARD]

    def missing_params(self, param_ids: Iterable[str]) -> set[str]:
        return set(param_ids) - set(self.params)

    def airframe(self) -> Airframe | None:
        """The vehicle's airframe from its ``AF_*`` parameters, once they have all come."""
        if self.missing_params(AIRFRAME_PARAM_IDS.values()):
            return None
        values = {name: self.params[pid] for name, pid in AIRFRAME_PARAM_IDS.items()}
        return Airframe(**values)  # type: ignore[arg-type]  # every field but `description` is a float

    # -- frames to send -------------------------------------------------------------------

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """The frame of any message, with the next sequence number."""
        return pack_next(self.codec, msg)

    def heartbeat(self, system_status: int = mavlink.MAV_STATE_ACTIVE) -> bytes:
        return self.pack(
            mavlink.MAVLink_heartbeat_message(
                self.mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, system_status, 3
            )
        )

    def command_long(self, command: int, *params: float) -> bytes:
        """COMMAND_LONG to the vehicle's autopilot; missing parameters are 0."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        return self.pack(
            mavlink.MAVLink_command_long_message(
                self.vehicle_sysid, VEHICLE_COMPONENT, command, 0, *p
            )
        )

    def request_message(self, message_id: int) -> bytes:
        """MAV_CMD_REQUEST_MESSAGE: send ``message_id`` once, now."""
        return self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, message_id)

    def set_mode(self, mode: Mode) -> bytes:
        """MAV_CMD_DO_SET_MODE to ``mode`` (its PX4 custom mode)."""
        return self.command_long(
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            CUSTOM_MODE[mode],
        )

    def param_request_list(self) -> bytes:
        return self.pack(
            mavlink.MAVLink_param_request_list_message(self.vehicle_sysid, VEHICLE_COMPONENT)
        )

    def param_request_read(self, param_id: str) -> bytes:
        return self.pack(
            mavlink.MAVLink_param_request_read_message(
                self.vehicle_sysid, VEHICLE_COMPONENT, param_id.encode(), -1
            )
        )

    def set_attitude_target(
        self,
        time_boot_ms: int,
        q: Sequence[float],
        thrust: float,
        type_mask: int = ATTITUDE_TYPE_MASK,
    ) -> bytes:
        """SET_ATTITUDE_TARGET: body quaternion ``q`` (w, x, y, z) and thrust in [0, 1],
        stamped ``time_boot_ms`` (body rates ignored by the default mask). Packed from its
        values, without the message object (every agent sends one a tick)."""
        return pack_args(
            self.codec,
            mavlink.MAVLink_set_attitude_target_message,
            (time_boot_ms, self.vehicle_sysid, VEHICLE_COMPONENT, type_mask,
             [float(c) for c in q], 0.0, 0.0, 0.0, thrust),
        )  # fmt: skip
