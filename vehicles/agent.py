"""``uavlink agent``: one formation agent, the "companion computer" of one vehicle.

It talks MAVLink 2 over UDP to its vehicle (:mod:`vehicles.agent_link`: reads its
parameters, makes sure it is in OFFBOARD, reads its state from LOCAL_POSITION_NED
telemetry), exchanges states with the other agents over Zenoh
(:mod:`vehicles.agent_inputs`), runs the control law
(:mod:`uavlink.control.agent_tick`) every clock tick and sends the result as
SET_ATTITUDE_TARGET. The vehicle itself tees the MAVLink it exchanges with the agent onto
Zenoh (``mavlink/down``, ``mavlink/up``: it stays in the log when its agent dies); frames
published on its ``mavlink/up`` by someone else (a ground-station bridge) are forwarded to
the vehicle. Whatever a peer sends over Zenoh is validated at the edge, dropped and
counted per kind in the ``status`` payload (``bad_input``). See docs/swarm.md.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
from pymavlink.dialects.v20 import common as mavlink

from uavlink.bus.keys import vehicle_key
from uavlink.bus.lockstep import Member, Participant
from uavlink.bus.messages import Clock, LinkChange, State, Status, decode, encode
from uavlink.bus.records import CONTROL, LINK, Records
from uavlink.bus.session import (
    add_zenoh_arguments,
    declare_publisher,
    options_from_args,
    process_session,
    sim_time_attachment,
)
from uavlink.cli import SCENARIO_HELP, SCENARIO_METAVAR, add_clock_argument
from uavlink.control.agent_tick import AgentCore, IntArray
from uavlink.control.payloads import AgentStep
from uavlink.errors import UserError
from uavlink.mavlink.client import COMPANION_COMPONENT
from uavlink.mavlink.wire import frame_source, new_codec, verify_signed_frame
from uavlink.process.addresses import IDS_METAVAR, parse_host, parse_ids, parse_udp, resolve_udp
from uavlink.process.signing import add_signing_key_argument, signing_key_from_args
from uavlink.scenario import Scenario, load_scenario
from vehicles.agent_inputs import PeerInputs, StateHub, vehicle_command
from vehicles.agent_link import LinkReader, VehicleLink
from vehicles.agent_loop import fly_ticks

__all__ = ["AgentConfig", "configure", "run", "run_agents"]

_log = logging.getLogger("uavlink.agent")
DEFAULT_PORT_BASE = 14560


@dataclass
class AgentConfig:
    sysid: int
    scenario: Scenario
    vehicle: tuple[str, int]
    zenoh: Any
    tick_timeout_s: float = 2.0
    setup_timeout_s: float = 60.0
    realtime: bool = False  # real-time swarm: never wait for a neighbour sample
    link_changes: bool = False  # answer LinkChange queries (uavlink.testing's swarms only)
    bind: str | None = None  # the MAVLink socket's host; None: the route's to the vehicle
    # MAVLink 2 signing: what the agent sends its vehicle is signed, what it takes (from the
    # vehicle, and from mavlink/up for it) must be (docs/vehicle.md, "Signing"). Never shown.
    signing_key: bytes | None = field(default=None, repr=False)


class Agent:
    """The running agent: owns the core, the vehicle link, the Zenoh entities.

    ``participant``: its side of the clock, when the process hosts several agents (one
    :class:`Participant` for them all), ``hub`` their one state subscription, ``reader``
    the one thread that reads their vehicles' sockets and ``records`` the one put of their
    ``control`` and ``link`` payloads per tick; by default its own."""

    def __init__(
        self,
        config: AgentConfig,
        session: Any,
        participant: Participant | Member | None = None,
        hub: StateHub | None = None,
        reader: LinkReader | None = None,
        records: Records | None = None,
    ) -> None:
        self.config = config
        self.session = session
        sc = config.scenario
        self.swarm = config.zenoh.swarm
        self.sysid = config.sysid
        self.link = VehicleLink(
            config.sysid, config.vehicle, signing_key=config.signing_key, bind=config.bind,
            reader=reader,
        )  # fmt: skip
        # With a key, frames from mavlink/up are checked here, at the edge, before they are
        # forwarded: signed with the key, and no replay (this codec's stream timestamps).
        self._up_check = (
            None
            if config.signing_key is None
            else new_codec(
                config.sysid, COMPANION_COMPONENT, signing_key=config.signing_key,
                signing_unix_s=time.time(),
            )
        )  # fmt: skip
        self._up_lock = threading.Lock()
        self.bad_up_signatures = 0
        self.commands_forwarded = 0  # arming and mode commands from the bus (vehicle_command)
        self.deadline_misses = 0
        self.errors: list[str] = []
        self.formation_id = 0  # of the newest tick's command
        self.vehicle_lost = False  # no telemetry for the newest tick
        # state and status on their own keys; control and link in the process's records
        self._publishers = {
            kind: declare_publisher(session, vehicle_key(self.swarm, self.sysid, kind))
            for kind in ("state", "status")
        }
        self.records = records or Records(session, self.swarm, "agent", self.sysid)
        self.inputs = PeerInputs(session, self.swarm, self.sysid, sc, self._forward_up, hub)
        # Ticks in order from 0 at the scenario's period; the Participant refuses and counts
        # anything else (a forged or corrupt clock message).
        self.participant = participant or Participant(
            session, self.swarm, "agent", self.sysid, period_s=sc.period_ms / 1000.0
        )
        self.status_seq = 0
        self._last_status: tuple[Any, ...] | None = None
        self._state: tuple[State, float] | None = None  # taken, not yet published
        self.bad_link_changes = 0
        self._link_queryable = (
            session.declare_queryable(
                vehicle_key(self.swarm, self.sysid, "link/set"), self._on_link_change
            )
            if config.link_changes
            else None
        )

    def _forward_up(self, frame: bytes) -> None:
        """A frame from our ``mavlink/up`` (a GCS's, through a bridge): to the vehicle, if
        it is signed with the key when there is one (else dropped and counted as bad
        ``mavlink/up`` input: the vehicle would refuse it too)."""
        check = self._up_check
        if check is not None:
            with self._up_lock:
                if not verify_signed_frame(check, frame):
                    self.bad_up_signatures += 1
                    n = self.bad_up_signatures
                    if n == 1 or n % 1000 == 0:  # once, then every thousandth (as PeerInputs)
                        _log.warning(
                            "agent %d: dropped %d unsigned, badly signed or replayed frames"
                            " from mavlink/up", self.sysid, n,
                        )  # fmt: skip
                    return
        command = vehicle_command(frame)
        if command is not None:  # a peer arms, disarms or switches the vehicle: say who
            self.commands_forwarded += 1
            n = self.commands_forwarded
            if n <= 10 or n % 100 == 0:
                source = frame_source(frame) or (0, 0)
                _log.warning(
                    "agent %d: forwarding %s from %d:%d on the bus to vehicle %d (%d so far)",
                    self.sysid, command, source[0], source[1], self.sysid, n,
                )  # fmt: skip
        self.link.forward(frame)

    def _on_link_change(self, query: Any) -> None:
        """A LinkChange query (``--link-changes``): applied from the next tick, answered with
        that tick; a malformed or refused one is answered with the reason, and counted."""
        try:
            change = decode(query.payload.to_bytes() if query.payload else b"", LinkChange)
        except msgspec.MsgspecError as exc:
            self.bad_link_changes += 1
            query.reply_err(f"not a LinkChange: {exc}".encode())
            return
        with self.inputs.lock:
            core = self.inputs.core
            reason = (
                "the agent is not flying yet"
                if core is None
                else core.set_link(change.sender, change.delay_s, change.loss)
            )
            from_tick = None if core is None else core.next_tick
        if reason is not None:
            self.bad_link_changes += 1
            query.reply_err(reason.encode())
            return
        _log.info(
            "agent %d: link from %d: τ = %g s, loss %g from tick %s",
            self.sysid, change.sender, change.delay_s, change.loss, from_tick,
        )  # fmt: skip
        applied = LinkChange(
            sender=change.sender, delay_s=change.delay_s, loss=change.loss, from_tick=from_tick
        )
        query.reply(query.key_expr, encode(applied))

    def bad_input_counts(self) -> dict[str, int]:
        """Per kind, the inputs dropped so far; ``clock`` includes the Participant's count
        of undecodable or rejected clock messages, ``vehicle`` the vehicle's bad frames."""
        counts = self.inputs.bad_counts()
        clock = counts.get("clock", 0) + self.participant.bad_clock_messages
        if clock:
            counts["clock"] = clock
        if self.link.client.bad_frames:
            counts["vehicle"] = self.link.client.bad_frames
        if self.bad_link_changes:
            counts["link/set"] = self.bad_link_changes
        if self.bad_up_signatures:
            counts["mavlink/up"] = counts.get("mavlink/up", 0) + self.bad_up_signatures
        return dict(sorted(counts.items()))

    @property
    def bad_payloads(self) -> int:
        return sum(self.bad_input_counts().values())

    # -- setup ----------------------------------------------------------------------------

    def setup(self, stop: threading.Event) -> None:
        cfg = self.config
        link = self.link
        address = f"udp:{cfg.vehicle[0]}:{cfg.vehicle[1]}"
        link.wait_heartbeat(stop, cfg.setup_timeout_s, address)
        link.start_heartbeat(stop)
        airframe = link.read_airframe(cfg.setup_timeout_s)
        period_us = cfg.scenario.period_ms * 1000
        result = link.command(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            period_us,
        )
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise UserError(
                f"vehicle {self.sysid} refused a LOCAL_POSITION_NED interval of {period_us} µs ({result})"
            )
        # The start state: a vehicle waiting for tick 0 streams nothing, so ask for it.
        link.wait_start_position(stop, cfg.setup_timeout_s)
        core = AgentCore(cfg.scenario, self.sysid, airframe, store=self.inputs.store)
        inputs = self.inputs
        inputs.attach(core)
        inputs.query_ground()
        with inputs.lock:
            while not core.commands:
                if stop.is_set():
                    return
                if not inputs.wait(5.0):
                    _log.info(
                        "agent %d: waiting for the ground station's first formation command",
                        self.sysid,
                    )
                    inputs.query_ground()
        _log.info(
            "agent %d ready: vehicle %s, %d neighbours",
            self.sysid,
            "OFFBOARD" if link.client.offboard else "not OFFBOARD",
            len(core.senders),
        )

    # -- the tick loop --------------------------------------------------------------------

    def _publish(self, kind: str, payload: msgspec.Struct, t: float) -> None:
        self._publishers[kind].put(encode(payload), attachment=sim_time_attachment(t))

    def _publish_status(self, tick: int, t: float, formation_id: int, force: bool = False) -> None:
        client = self.link.client
        mode = (
            "OFFBOARD"
            if client.offboard
            else ("CRUISE" if client.custom_mode is not None else "UNKNOWN")
        )
        bad_input = self.bad_input_counts()
        now = (formation_id, mode, len(self.errors), tuple(bad_input.items()))
        if not force and now == self._last_status and tick % 50:
            return  # unchanged: once a second at the default period
        self._last_status = now
        status = Status(sysid=self.sysid, seq=self.status_seq, t=t, formation_id=formation_id, mode=mode,
                        errors=list(self.errors[-5:]), deadline_misses=self.deadline_misses,
                        bad_input=bad_input)  # fmt: skip
        self.status_seq += 1
        self._publish("status", status, t)

    def _vehicle_gone(self) -> bool:
        """Its vehicle's liveliness token went away: no telemetry will come."""
        return self.sysid in self.inputs.vehicles_gone

    def own_state(
        self, tick: Clock, stop: threading.Event
    ) -> tuple[list[float], list[float]] | None:
        """The vehicle's state at ``tick``, published as this agent's ``state``; None if the
        vehicle is lost (the tick is planned, counted as a deadline miss and reported done:
        nothing more to do in it) or ``stop`` is set."""
        core = self.inputs.core
        assert core is not None
        cfg, link = self.config, self.link
        k, t = tick.tick, tick.t
        if self.vehicle_lost:  # a lost vehicle that is silent is not waited for at all
            wait_s = 0.05 if link.heard_within(1.0) else 0.0
        elif cfg.realtime:
            wait_s = cfg.tick_timeout_s
        else:  # lockstep: as long as the vehicle lives (its token; docs/swarm.md)
            wait_s = math.inf
        own = link.wait_position(
            round(t * 1000), wait_s, gone=lambda: stop.is_set() or self._vehicle_gone()
        )
        if stop.is_set():
            return None
        t_state = t
        if own is None and cfg.realtime:
            # Real time: a late sample is not a lost link; one older than 1 s of
            # simulation time is. (Not by wall time: before the first ticks a vehicle
            # has sent nothing since the agent's set-up, however long the start took.)
            newest = link.newest_position_at(round(t * 1000))
            if newest is not None:
                t_state, own = newest[0] / 1000.0, (newest[1], newest[2])
        if own is None:
            if not self.vehicle_lost:
                self.vehicle_lost = True
                self.errors.append(f"vehicle link lost at t={t:.2f} s")
                _log.warning(
                    "agent %d: no telemetry from vehicle %d for t = %.2f s: link lost",
                    self.sysid, self.sysid, t,
                )  # fmt: skip
            with self.inputs.lock:
                core.plan(k)
            self.deadline_misses += 1
            self._publish_status(k, t, self.formation_id, force=True)
            self.participant.done(k, self.deadline_misses)
            return None
        if self.vehicle_lost:
            self.vehicle_lost = False
            self.errors.append(f"vehicle link back at t={t:.2f} s")
        p, v = own
        self._state = (State(sysid=self.sysid, seq=k, t=t_state, p=p, v=v), t)
        return p, v

    def publish_state(self) -> None:
        """Publish the state :meth:`own_state` took, if not yet published. The tick loop
        does it after the setpoints are sent, or before any wait for neighbour samples (a
        process never waits with a state of its own unpublished, so no two wait on each
        other)."""
        if self._state is not None:
            state, t = self._state
            self._state = None
            self._publish("state", state, t)
            self.inputs.published(state)  # (for this process's agents: not back through Zenoh)

    def send_setpoint(self, tick: Clock, result: AgentStep | None) -> None:
        """Send the tick's setpoint (and OFFBOARD, if the vehicle is not in it)."""
        if result is not None:
            self.link.set_attitude_target(
                round(tick.t * 1000), [float(x) for x in result.q], result.thrust
            )
            self.link.request_offboard_if_not()

    def finish_tick(self, tick: Clock, result: AgentStep | None) -> None:
        """After :meth:`send_setpoint`: the tick's ``control`` and ``link`` into the
        process's records (the loop flushes them, then reports the tick done), its
        ``status`` if it changed."""
        k, t = tick.tick, tick.t
        if result is not None:
            self.formation_id = result.formation_id
            t_ns, records = round(t * 1e9), self.records
            records.add(self.sysid, CONTROL, t_ns, encode(result.control))
            records.add(self.sysid, LINK, t_ns, encode(result.link))
        self._publish_status(k, t, self.formation_id)

    def wait_samples(
        self,
        needed: IntArray,
        stop: threading.Event,
        before_waiting: Callable[[], None] | None = None,
    ) -> None:
        """Wait (inputs' lock held) for the neighbour samples ``needed``, except from
        neighbours whose agent or vehicle is gone: lockstep waits as long as they live
        (docs/swarm.md "Determinism"), saying so every tick timeout. ``before_waiting()``
        is called once, if a sample is missing, before the first wait."""
        inputs = self.inputs
        core = inputs.core
        assert core is not None
        started = time.monotonic()
        next_note = started + self.config.tick_timeout_s
        while not stop.is_set():
            missing = inputs.waited_for(core, needed)
            if not missing:
                return
            if before_waiting is not None:
                before_waiting()
                before_waiting = None
            now = time.monotonic()
            if now >= next_note:
                next_note = now + self.config.tick_timeout_s
                _log.warning("agent %d: still waiting for the samples %s after %.0f s",
                             self.sysid, missing[:4], now - started)  # fmt: skip
            inputs.wait(min(0.5, max(0.01, next_note - now)))

    def close(self) -> None:
        """Stop the Zenoh callbacks and the clock, then the link (reader and heartbeat)."""
        if self._link_queryable is not None:
            self._link_queryable.undeclare()
        self.inputs.close()
        self.inputs.store.leave(self.sysid)  # (the process's other agents read on)
        self.participant.close()
        self.link.close()


def run_agents(configs: list[AgentConfig], stop: threading.Event | None = None) -> int:
    """Fly the agents of one process (one Zenoh session, one clock subscription, one state
    subscription): their set-ups side by side, then one loop that steps them all each tick
    (:func:`vehicles.agent_loop.fly_ticks`), until their final tick or a stop; a UserError
    of one (its vehicle refused it) stops them all and is raised."""
    zenoh = configs[0].zenoh
    period_s = configs[0].scenario.period_ms / 1000.0
    with process_session(zenoh, stop) as (session, request):
        participant = Participant(
            session, zenoh.swarm, "agent", [c.sysid for c in configs], period_s=period_s
        )
        hub = StateHub(session, zenoh.swarm, configs[0].scenario)
        reader = LinkReader()
        records = Records(session, zenoh.swarm, "agent", min(c.sysid for c in configs))
        agents = [
            Agent(c, session, participant.member(c.sysid), hub, reader, records) for c in configs
        ]
        failures: list[BaseException] = []

        def set_up(agent: Agent) -> None:
            try:
                agent.setup(request.event)
            except BaseException as exc:  # reported by the main thread
                failures.append(exc)
                request.event.set()

        try:
            if len(agents) == 1:
                set_up(agents[0])
            else:
                threads = [
                    threading.Thread(target=set_up, args=(a,), name=f"setup-{a.sysid}", daemon=True)
                    for a in agents
                ]
                for thread in threads:
                    thread.start()
                for thread in threads:
                    while thread.is_alive():
                        thread.join(0.5)
            if not failures and not request.event.is_set():
                reader.hand_over()  # the tick loop reads its vehicles' sockets itself
                fly_ticks(agents, request.event)
        except BaseException as exc:  # reported below, after every agent is closed
            failures.append(exc)
            request.event.set()
        finally:
            for agent in agents:
                _log.info(
                    "agent %d: %d deadline misses, bad input %s",
                    agent.sysid, agent.deadline_misses, agent.bad_input_counts() or "none",
                )  # fmt: skip
                agent.close()
            reader.stop()
            hub.undeclare()
            participant.close()
        if failures:
            raise failures[0]
        return 0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--sysid",
        required=True,
        metavar=IDS_METAVAR,
        help="vehicle id (MAVLink system id 1-255); several (1-4, or 1-4,7) are flown by"
        " one process, one agent each",
    )
    parser.add_argument(
        "--scenario",
        required=True,
        metavar=SCENARIO_METAVAR,
        help=f"{SCENARIO_HELP}: gains, topology, delay, period (required)",
    )
    parser.add_argument(
        "--vehicle",
        metavar="udp:HOST:PORT",
        help="the vehicle's MAVLink address (default udp:VEHICLE_HOST:PORT_BASE+N)",
    )
    parser.add_argument(
        "--vehicle-host", metavar="HOST", default="127.0.0.1",
        help="where the vehicles of --sysid listen, each on PORT_BASE+N (default %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--bind", metavar="HOST",
        help="the host of each agent's MAVLink socket (a free port; default: the local address"
        " the kernel routes to its vehicle from: 127.0.0.1 for a vehicle on loopback)",
    )  # fmt: skip
    parser.add_argument(
        "--port-base",
        type=int,
        default=DEFAULT_PORT_BASE,
        help="vehicle port base (default %(default)s)",
    )
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument(
        "--tick-timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="wall seconds to wait for telemetry or a neighbour sample (default 2)",
    )
    add_clock_argument(
        parser,
        ("lockstep", "realtime"),
        "lockstep",
        {
            "realtime": "follow the swarm clock of a real-time swarm: use the neighbour samples"
            " that have arrived, never wait for one"
        },
    )
    parser.add_argument(  # the old spelling of --clock realtime
        "--realtime", dest="clock", action="store_const", const="realtime", help=argparse.SUPPRESS
    )
    parser.add_argument(
        "--link-changes",
        action="store_true",
        help="answer LinkChange queries on vehicle/<id>/link/set: anyone on the swarm's"
        " router may then change this agent's link delays and losses (uavlink.testing's"
        " swarms; docs/testing.md)",
    )
    add_signing_key_argument(
        parser,
        "signs what the agent sends its vehicle; frames from the vehicle, and from"
        " mavlink/up for it, must be signed with it",
    )
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("--quiet", "-q", action="store_true", help="warnings and errors only")
    verbosity.add_argument("--verbose", "-v", action="store_true", help="debug output")
    add_zenoh_arguments(parser)


def _configs_from_args(args: argparse.Namespace) -> list[AgentConfig]:
    ids = parse_ids(args.sysid, "--sysid")
    if args.vehicle and len(ids) > 1:
        raise UserError(f"--vehicle names one vehicle; --sysid {args.sysid} is {len(ids)}")
    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = scenario.replace(seed=args.seed)
    others = [i for i in ids if i not in scenario.vehicle_ids]
    if others:
        raise UserError(
            f"--sysid {others[0]}: not a vehicle of scenario {scenario.name} (ids {scenario.vehicle_ids})"
        )
    if args.tick_timeout <= 0:
        raise UserError("--tick-timeout must be positive")
    zenoh = options_from_args(args)
    vehicle_host = parse_host(args.vehicle_host, "--vehicle-host")
    bind = None if args.bind is None else parse_host(args.bind, "--bind")
    signing_key = signing_key_from_args(args.signing_key)
    configs = []
    for sysid in ids:
        if args.vehicle:
            vehicle = resolve_udp(parse_udp(args.vehicle, "--vehicle"), "--vehicle")
        else:
            port = args.port_base + sysid
            if not args.port_base >= 0 or port > 65535:
                raise UserError(
                    f"--port-base {args.port_base} + sysid {sysid} is not a valid UDP port"
                )
            vehicle = resolve_udp((vehicle_host, port), "--vehicle-host")
        configs.append(AgentConfig(
            sysid=sysid, scenario=scenario, vehicle=vehicle, zenoh=zenoh,
            tick_timeout_s=args.tick_timeout, realtime=args.clock == "realtime",
            link_changes=args.link_changes, bind=bind, signing_key=signing_key,
        ))  # fmt: skip
    return configs


def run(args: argparse.Namespace) -> int:
    configs = _configs_from_args(args)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(
        level=level, format=f"agent[{args.sysid}] %(levelname)s %(message)s", stream=sys.stderr
    )
    return run_agents(configs)
