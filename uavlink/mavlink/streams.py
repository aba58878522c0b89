"""The vehicle's streamed messages, as one table (docs/vehicle.md, "Streams").

Each :class:`Stream` is one message: its pymavlink id, the parameter that sets its rate
(``SR_*_HZ``), its default rate and the function that builds it; a telemetry message also
the function of its constructor's arguments, from which the endpoint packs it every tick
without making the message (:func:`uavlink.mavlink.wire.pack_args`). The parameter table
(:mod:`uavlink.mavlink.params`), the scheduler, SET_MESSAGE_INTERVAL /
GET_MESSAGE_INTERVAL and REQUEST_MESSAGE (:mod:`uavlink.mavlink.endpoint`,
:mod:`uavlink.mavlink.commands`) all read it, so streaming one more message is one entry.
The order is the order in which messages due on the same tick are sent.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from uavlink.mavlink import telemetry as tm

__all__ = ["STREAMS", "STREAMS_BY_ID", "STREAMS_BY_NAME", "Stream", "StreamSource"]


class StreamSource(Protocol):
    """What a builder reads: the newest telemetry snapshot (``None`` before the first tick)
    and the endpoint's own state for HEARTBEAT, SYS_STATUS and MISSION_CURRENT."""

    @property
    def telemetry(self) -> tm.Telemetry | None: ...
    @property
    def unix_epoch_s(self) -> float: ...
    def heartbeat(self) -> mavlink.MAVLink_message: ...
    def sys_status(self) -> mavlink.MAVLink_message: ...
    def mission_current(self) -> mavlink.MAVLink_message: ...


Builder = Callable[[StreamSource], "mavlink.MAVLink_message | None"]
ArgsBuilder = Callable[[tm.Telemetry, float], tm.Args]


@dataclass(frozen=True, slots=True)
class Stream:
    name: str  # pymavlink's message name
    message_id: int
    param_id: str  # its rate parameter (16 characters at most)
    default_hz: float  # 0 = off until a client asks for it
    build: Builder
    # a telemetry message: its class and constructor's arguments (snapshot, Unix time of
    # t = 0), which `build` makes it from and the endpoint's tick packs directly
    cls: type[mavlink.MAVLink_message] | None = None
    args: ArgsBuilder | None = None


def _of(args: ArgsBuilder, cls: type[mavlink.MAVLink_message]) -> Builder:
    def from_source(source: StreamSource) -> mavlink.MAVLink_message | None:
        tel = source.telemetry
        return None if tel is None else cls(*args(tel, source.unix_epoch_s))

    return from_source


def _stream(name: str, param_id: str, default_hz: float, build: Builder) -> Stream:
    return Stream(name, getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), param_id, default_hz, build)


def _telemetry(name: str, param_id: str, default_hz: float, args: ArgsBuilder) -> Stream:
    message_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    cls = mavlink.mavlink_map[message_id]
    return Stream(name, message_id, param_id, default_hz, _of(args, cls), cls, args)


STREAMS: tuple[Stream, ...] = (
    _stream("HEARTBEAT", "SR_HEARTBEAT_HZ", 1.0, lambda s: s.heartbeat()),
    _stream("SYS_STATUS", "SR_SYS_STATUS_HZ", 1.0, lambda s: s.sys_status()),
    _telemetry("SYSTEM_TIME", "SR_SYS_TIME_HZ", 1.0, tm.system_time_args),
    _telemetry("ATTITUDE", "SR_ATTITUDE_HZ", 10.0, tm.attitude_args),
    _telemetry("ATTITUDE_QUATERNION", "SR_ATT_QUAT_HZ", 10.0, tm.attitude_quaternion_args),
    _telemetry("LOCAL_POSITION_NED", "SR_LOCAL_POS_HZ", 10.0, tm.local_position_args),
    _telemetry("GLOBAL_POSITION_INT", "SR_GLOBAL_POS_HZ", 5.0, tm.global_position_args),
    _telemetry("VFR_HUD", "SR_VFR_HUD_HZ", 4.0, tm.vfr_hud_args),
    _telemetry("ATTITUDE_TARGET", "SR_ATT_TARGET_HZ", 10.0, tm.attitude_target_args),
    _telemetry("HOME_POSITION", "SR_HOME_POS_HZ", 0.0, tm.home_position_args),
    _telemetry("EXTENDED_SYS_STATE", "SR_EXT_STATE_HZ", 0.0, tm.extended_sys_state_args),
    _telemetry("GPS_RAW_INT", "SR_GPS_RAW_HZ", 5.0, tm.gps_raw_args),
    _telemetry("BATTERY_STATUS", "SR_BATTERY_HZ", 1.0, tm.battery_status_args),
    _stream("MISSION_CURRENT", "SR_MIS_CUR_HZ", 1.0, lambda s: s.mission_current()),
)
STREAMS_BY_NAME: dict[str, Stream] = {s.name: s for s in STREAMS}
STREAMS_BY_ID: dict[int, Stream] = {s.message_id: s for s in STREAMS}
assert all(len(s.param_id) <= 16 for s in STREAMS)
