"""What a logged batch run writes beside its per-tick payloads, so that its log holds the
topics a swarm's log holds (docs/logs.md): the MAVLink each vehicle and its agent exchange,
the agents' ``status``, the ground station's ``ground/event``, and the ``clock`` with its
``clock/stats``.

The MAVLink is made by the code at both ends of a swarm's links, joined in memory instead
of by UDP: each vehicle's :class:`~uavlink.mavlink.endpoint.VehicleEndpoint`, as a SITL
vehicle of the swarm makes it (OFFBOARD, armed, the scenario's airframe), fed the batch
engine's state as its telemetry; and each agent's
:class:`~uavlink.mavlink.client.VehicleClient`, sending what a formation agent sends: its
setup (a HEARTBEAT and a request for one, the parameter list, the LOCAL_POSITION_NED
interval of the control period and a request for the start position), a HEARTBEAT a
second, and each tick's SET_ATTITUDE_TARGET from the engine's inputs (Eqs. 8-10). The
frames are real: a vehicle's answers (COMMAND_ACK, PARAM_VALUE) and streams are what its
endpoint sent. What the engine flies is the compiled tick's; the endpoint's setpoint
events are not flown (they are the same inputs).

Cost: about three frames per vehicle-tick packed, parsed and decoded to JSON, about
0.15 ms of CPU a vehicle-tick (docs/PERFORMANCE.md), which ``mavlink=False``
(``uavlink run --engine batch --no-mavlink``) leaves out; a batch run without a log
writes none of this.
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec
import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from uavlink.bus.keys import log_topic
from uavlink.bus.messages import (
    Clock,
    ClockSummary,
    FormationCommand,
    GroundEvent,
    Status,
    encode,
)
from uavlink.core.battery import battery_reading, electrical_power_w
from uavlink.core.inversion import attitude_setpoint
from uavlink.log.foxglove_log import LogLines
from uavlink.log.layout import CLOCK_METADATA, clock_metadata
from uavlink.log.mavlink_json import MavlinkJsonWriter, attach_dialect, mavlink_channel
from uavlink.log.writer import LogWriter, sim_time_ns
from uavlink.mavlink.client import VehicleClient
from uavlink.mavlink.endpoint import EndpointConfig, VehicleEndpoint
from uavlink.mavlink.params import VehicleSettings
from uavlink.mavlink.states import Mode
from uavlink.mavlink.telemetry import Telemetry
from uavlink.operator.commands import command_detail
from uavlink.scenario import Scenario

__all__ = ["CLOCK_NAME", "BatchBus"]

FloatArray = NDArray[np.float64]
CLOCK_NAME = "batch"  # clock/stats' ``clock`` of a batch run: one loop, no participants
_STATUS_EVERY = 50  # ticks between unchanged statuses, as an agent publishes them
_HEARTBEAT_S = 1.0  # an agent's HEARTBEAT interval


class _Link:
    """One vehicle's MAVLink link: its endpoint, its agent's client, their log channels."""

    def __init__(self, sysid: int, settings: VehicleSettings, unix_epoch_s: float) -> None:
        self.sysid = sysid
        self.endpoint = VehicleEndpoint(
            EndpointConfig(sysid=sysid, unix_epoch_s=unix_epoch_s),
            settings,
            mode=Mode.OFFBOARD,
            armed=True,
        )
        self.client = VehicleClient(sysid)
        self.energy_j = 0.0
        self.down = log_topic("mavlink/down", sysid)
        self.up = log_topic("mavlink/up", sysid)


class BatchBus:
    """The swarm channels of one logged batch run (see the module). Call :meth:`start` at
    tick 0, :meth:`tick` for every tick flown, :meth:`formation` when a command is sent,
    and :meth:`finish` at the end."""

    def __init__(
        self,
        scenario: Scenario,
        log: LogWriter,
        sysids: Sequence[int],
        lines: LogLines,
        *,
        mavlink: bool = True,
    ) -> None:
        self.scenario = scenario
        self.log = log
        self.lines = lines
        self.sysids = list(sysids)
        self.settings = VehicleSettings(airframe=scenario.airframe)
        self.dt = scenario.period_ms / 1000.0
        unix_epoch_s = log.epoch_ns / 1e9
        # (without MAVLink: no links; the statuses, events and clock only)
        self.links = [_Link(i, self.settings, unix_epoch_s) for i in self.sysids] if mavlink else []
        self.json = MavlinkJsonWriter(log)
        self._raw: dict[str, int] = {}
        self._clock = log.channel(log_topic("clock"), Clock)
        self._status_seq = 0
        self._status: tuple[int, int] | None = None  # (formation id, tick) of the last status
        self._next_heartbeat_s = 0.0
        self.commands: dict[int, FormationCommand] = {}

    # -- MAVLink --------------------------------------------------------------------------

    def _frames(self, topic: str, kind: str, sysid: int, frames: list[bytes], t: float) -> None:
        cid = self._raw.get(topic)
        if cid is None:
            cid = self._raw[topic] = mavlink_channel(self.log, topic, kind, sysid)
        ns = self._ns(t)
        for frame in frames:
            self.log.write_message(cid, ns, ns, frame)
            name = self.json.frame(topic, frame, ns, ns)
            fields = self.json.last_fields
            if name == "STATUSTEXT" and kind == "mavlink/down" and fields is not None:
                self.lines.statustext(ns, sysid, int(fields["severity"]), str(fields["text"]))

    def _to_vehicle(self, link: _Link, frames: list[bytes], t: float) -> None:
        """The agent's ``frames`` at ``t``: logged, received by the vehicle, its answers
        logged."""
        self._frames(link.up, "mavlink/up", link.sysid, frames, t)
        endpoint = link.endpoint
        for frame in frames:
            endpoint.receive(frame, t)
        endpoint.next_events()  # the setpoints: flown by the compiled tick
        self._frames(link.down, "mavlink/down", link.sysid, endpoint.data_to_send(), t)

    def _telemetry(self, link: _Link, t: float, state: FloatArray, inputs: FloatArray) -> None:
        """The vehicle's streams at ``t`` for ``state`` flown with ``inputs``."""
        s = self.settings
        x = tuple(float(v) for v in state)
        u = tuple(float(v) for v in inputs)
        battery = battery_reading(
            link.energy_j, electrical_power_w(u[2], x[3]), s.battery_capacity_wh,
            s.battery_voltage_v,
        )  # fmt: skip
        frames = link.endpoint.tick(t, Telemetry(t, x, u, u, s, battery))
        link.endpoint.next_events()
        self._frames(link.down, "mavlink/down", link.sysid, frames, t)

    # -- the run --------------------------------------------------------------------------

    def start(self, state: FloatArray) -> None:
        """Tick 0: the vehicles' first telemetry, the processes joining, each agent's setup."""
        zero = np.zeros(3)
        period_us = self.scenario.period_ms * 1000
        for i, link in enumerate(self.links):  # (one per vehicle, in order, with MAVLink)
            self._telemetry(link, 0.0, state[i], zero)
        for role in ("vehicle", "agent"):
            for sysid in self.sysids:
                self._event(0.0, "joined", sysid, f"{role} joined")
        for link in self.links:
            c = link.client
            position = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
            self._to_vehicle(link, [c.heartbeat(0), c.request_message(0)], 0.0)
            self._to_vehicle(link, [c.param_request_list()], 0.0)
            interval = c.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, position, period_us)
            self._to_vehicle(link, [interval], 0.0)
            self._to_vehicle(link, [c.request_message(position)], 0.0)

    def formation(self, t: float, command: FormationCommand) -> None:
        """The ground station sent ``command`` at ``t``."""
        self.commands[command.id] = command
        self._event(t, "command", None, f"{command_detail(command)} t_start {command.t_start:g}")

    def tick(
        self,
        k: int,
        t: float,
        state: FloatArray,
        inputs: FloatArray,
        stepped: FloatArray,
        formation_id: int,
    ) -> None:
        """Tick ``k`` at ``t``: the clock, each agent's setpoint from ``state`` and the
        ``inputs`` it holds (and a HEARTBEAT when one is due), the vehicles' telemetry at
        ``t + Δt`` of the ``stepped`` state, and the agents' status."""
        ns = self._ns(t)
        self.log.write_message(self._clock, ns, ns, _clock(k, t))
        heartbeat = t + 1e-9 >= self._next_heartbeat_s
        if heartbeat:
            self._next_heartbeat_s += _HEARTBEAT_S
        airframe = self.scenario.airframe
        stamp = round(t * 1000)
        for i, link in enumerate(self.links):
            x, u = state[i].tolist(), inputs[i].tolist()
            q, thrust = attitude_setpoint(x, u, airframe)
            frames = [link.client.set_attitude_target(stamp, q, thrust)]
            if heartbeat:
                frames.append(link.client.heartbeat())
            self._to_vehicle(link, frames, t)
            link.energy_j += electrical_power_w(u[2], x[3]) * self.dt
            self._telemetry(link, t + self.dt, stepped[i], inputs[i])
        self._statuses(k, t, formation_id)

    def finish(self, k: int, t: float) -> None:
        """The final tick ``k`` and the clock's statistics (``clock/stats``, and the log's
        ``uavlink.clock`` metadata, as the recorder writes them). Its ``wall_s`` is 0: a
        batch log is the same byte for byte on every run (its wall time is the run's
        summary's)."""
        ns = self._ns(t)
        self.log.write_message(self._clock, ns, ns, _clock(k, t, final=True))
        stats = ClockSummary(
            ticks_published=k + 1, deadline_misses=0, clock=CLOCK_NAME,
            deterministic=True,
        )  # fmt: skip
        self.log.write(log_topic("clock/stats"), stats, t)
        self.log.metadata(CLOCK_METADATA, clock_metadata(msgspec.structs.asdict(stats)))
        if self.links:  # the frames' dialect, at the end: a cut log loses it, not messages
            attach_dialect(self.log)

    # -- status and events ------------------------------------------------------------------

    def _statuses(self, k: int, t: float, formation_id: int) -> None:
        """Every agent's status, as an agent publishes it: on a change, else once a second;
        a new formation id is the ground station's ``ack`` of its command."""
        last = self._status
        if last is not None and last[0] == formation_id and k - last[1] < _STATUS_EVERY:
            return
        changed = last is None or last[0] != formation_id
        self._status = (formation_id, k)
        ns = self._ns(t)
        for sysid in self.sysids:
            status = Status(
                sysid=sysid, seq=self._status_seq, t=t, formation_id=formation_id,
                mode=Mode.OFFBOARD.value,
            )  # fmt: skip
            self.log.write(log_topic("status", sysid), status, t)
            self.lines.status(ns, status)
        self._status_seq += 1
        if changed and formation_id in self.commands:
            for sysid in self.sysids:
                self._event(t, "ack", sysid, command_detail(self.commands[formation_id]))

    def _event(self, t: float, kind: str, sysid: int | None, detail: str) -> None:
        event = GroundEvent(t=t, kind=kind, sysid=sysid, detail=detail)
        self.log.write(log_topic("ground/event"), event, t)
        self.lines.ground_event(self._ns(t), event)

    def _ns(self, t: float) -> int:
        """The log time of simulation time ``t``."""
        return self.log.epoch_ns + sim_time_ns(t)


def _clock(k: int, t: float, final: bool = False) -> bytes:
    return encode(Clock(tick=k, t=t, final=final))
