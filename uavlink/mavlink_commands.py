"""COMMAND_LONG / COMMAND_INT handling of the vehicle endpoint: every command is answered by
exactly one COMMAND_ACK (docs/vehicle.md); unknown commands get MAV_RESULT_UNSUPPORTED.

The command/ACK "state table" is one state deep: a command is decided when it arrives
(no IN_PROGRESS), so :data:`COMMANDS` — command id → handler — is the whole table.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from uavlink.mavlink_states import ArmEvent, mode_from_custom_mode

if TYPE_CHECKING:
    from uavlink.mavlink import VehicleEndpoint

__all__ = ["COMMAND_NAMES", "CommandHandler"]

Params = tuple[float, float, float, float, float, float, float]

COMMAND_NAMES: dict[int, str] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: "COMPONENT_ARM_DISARM",
    mavlink.MAV_CMD_DO_SET_MODE: "DO_SET_MODE",
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: "SET_MESSAGE_INTERVAL",
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: "GET_MESSAGE_INTERVAL",
    mavlink.MAV_CMD_REQUEST_MESSAGE: "REQUEST_MESSAGE",
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: "REQUEST_AUTOPILOT_CAPABILITIES",
}


def _message_id(value: float) -> int | None:
    if not math.isfinite(value) or value != int(value) or not 0 <= value < 2**24:
        return None
    return int(value)


class CommandHandler:
    """Decides commands for one endpoint and queues their ACK (and any reply message)."""

    def __init__(self, endpoint: VehicleEndpoint) -> None:
        self._ep = endpoint
        self._table: dict[int, Callable[[Params], int]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            mavlink.MAV_CMD_DO_SET_MODE: self._set_mode,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
        }
        self._after_ack: list[mavlink.MAVLink_message] = []

    def handle(self, request: mavlink.MAVLink_message, command: int, params: Params) -> None:
        handler = self._table.get(command)
        self._after_ack = []
        result = mavlink.MAV_RESULT_UNSUPPORTED if handler is None else handler(params)
        self._ep.ack(request, command, result)
        for msg in self._after_ack:
            self._ep.send_message(msg)
        self._after_ack = []

    def _arm_disarm(self, p: Params) -> int:
        event = {1.0: ArmEvent.ARM, 0.0: ArmEvent.DISARM}.get(p[0], ArmEvent.INVALID)
        return self._ep.request_arming(event)

    def _set_mode(self, p: Params) -> int:
        base_mode, custom = p[0], p[1]
        if (
            not math.isfinite(base_mode)
            or not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        ):
            return mavlink.MAV_RESULT_DENIED
        return self._ep.request_mode(mode_from_custom_mode(custom), "DO_SET_MODE")

    def _set_interval(self, p: Params) -> int:
        message_id = _message_id(p[0])
        if message_id is None:
            return mavlink.MAV_RESULT_DENIED
        return self._ep.set_stream_interval(message_id, p[1])

    def _get_interval(self, p: Params) -> int:
        message_id = _message_id(p[0])
        if message_id is None or self._ep.message_name(message_id) is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        interval = self._ep.stream_interval_us(message_id)
        self._after_ack.append(mavlink.MAVLink_message_interval_message(message_id, interval))
        return mavlink.MAV_RESULT_ACCEPTED

    def _request_message(self, p: Params) -> int:
        message_id = _message_id(p[0])
        if message_id is None:
            return mavlink.MAV_RESULT_DENIED
        if message_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._after_ack.append(self._ep.autopilot_version())
            return mavlink.MAV_RESULT_ACCEPTED
        name = self._ep.message_name(message_id)
        msg = None if name is None else self._ep.message_for(name)
        if msg is None:
            return mavlink.MAV_RESULT_UNSUPPORTED
        self._after_ack.append(msg)
        return mavlink.MAV_RESULT_ACCEPTED

    def _capabilities(self, p: Params) -> int:
        self._after_ack.append(self._ep.autopilot_version())
        return mavlink.MAV_RESULT_ACCEPTED
