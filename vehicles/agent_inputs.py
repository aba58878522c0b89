"""What an agent takes from its Zenoh peers: neighbour states, formation commands,
obstacles, the liveliness of the other agents, and MAVLink frames for its vehicle
(docs/swarm.md).

Whatever a peer sends is validated at the edge (:mod:`uavlink.control.agent_tick`'s
checks), dropped if bad and counted per kind (the ``bad_input`` of the agent's ``status``
payload); a callback never raises. Until the agent's core exists (it needs the vehicle's
airframe) samples and commands are held, at most :data:`MAX_PENDING` of each.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import msgspec

from uavlink.bus.keys import key, parse_key, vehicle_key
from uavlink.bus.lockstep import GoneTokens
from uavlink.bus.messages import FormationCommand, Obstacles, State, decode
from uavlink.control.agent_tick import AgentCore, SampleStore
from uavlink.control.checks import check_command, check_obstacles, check_state
from uavlink.mavlink.client import COMPANION_COMPONENT
from uavlink.mavlink.wire import MAX_FRAME_BYTES, frame_message_id, frame_source
from uavlink.scenario import Scenario

__all__ = ["MAX_PENDING", "PeerInputs", "StateHub", "vehicle_command"]

_log = logging.getLogger("uavlink.agent")
MAX_PENDING = 4096  # samples/commands held before the agent's core exists
_Payload = TypeVar("_Payload", State, FormationCommand, Obstacles)


# MAV_CMD values of COMMAND_LONG/INT that arm, disarm, end or redirect a flight.
_VEHICLE_COMMANDS = {
    400: "COMPONENT_ARM_DISARM",
    176: "DO_SET_MODE",
    185: "DO_FLIGHTTERMINATION",
    20: "NAV_RETURN_TO_LAUNCH",
    21: "NAV_LAND",
}
_SET_MODE, _COMMAND_INT, _COMMAND_LONG = 11, 75, 76


def vehicle_command(frame: bytes) -> str | None:
    """``"COMMAND_LONG COMPONENT_ARM_DISARM"``, ``"SET_MODE"``, … for a MAVLink 2 frame that
    arms, disarms or changes the mode of a vehicle (the agent logs those it forwards from
    the bus, docs/security.md); None for any other frame."""
    msgid = frame_message_id(frame)
    if msgid == _SET_MODE:
        return "SET_MODE"
    if msgid not in (_COMMAND_INT, _COMMAND_LONG):
        return None
    # Both carry `command` (uint16) at payload offset 28; MAVLink 2 trims trailing zeros.
    payload = frame[10 : 10 + frame[1]].ljust(30, b"\0")
    name = _VEHICLE_COMMANDS.get(int.from_bytes(payload[28:30], "little"))
    if name is None:
        return None
    return f"{'COMMAND_LONG' if msgid == _COMMAND_LONG else 'COMMAND_INT'} {name}"


class PeerInputs:
    """The agent's subscriptions, and what they have brought, under :attr:`lock` (a
    :class:`threading.Condition` notified on every accepted input).

    ``forward`` passes a frame from ``mavlink/up`` to the vehicle. ``hub``: the process's
    one subscription to the swarm's states, when it hosts several agents (by default the
    agent subscribes itself). Agents on one session must share its one hub: a hub hears
    only other sessions' states, and its own agents' by :meth:`published`.
    """

    def __init__(
        self,
        session: Any,
        swarm: str,
        sysid: int,
        scenario: Scenario,
        forward: Callable[[bytes], None],
        hub: StateHub | None = None,
    ) -> None:
        import zenoh

        self.session = session
        self.swarm = swarm
        self.sysid = sysid
        self.scenario = scenario
        self._forward = forward
        self.lock = threading.Condition()
        self._waiting = 0  # threads in wait(): an input wakes them, and only when there are
        self.core: AgentCore | None = None
        # A peer's bad input, dropped and counted per kind (reported in the status payload).
        self.bad_input: dict[str, int] = {}
        self._count_lock = threading.Lock()
        self._pending_commands: list[FormationCommand] = []
        self._obstacles: Obstacles | None = None
        # Neighbours whose agent's token is gone, or whose vehicle's (its agent has no state
        # to publish), are not waited for: self.gone, self.vehicles_gone.
        if hub is None:
            hub = StateHub(session, swarm, scenario)
            self._entities: list[Any] = [hub]
        else:
            self._entities = []
        self._hub = hub
        self.store = hub.store  # the neighbour samples (the core reads them from here)
        # the process's: its one subscription to each (the hub passes what comes to each agent)
        self.gone, self.vehicles_gone = hub.gone, hub.vehicles_gone
        hub.add(self)
        self._entities.append(
            session.declare_subscriber(
                vehicle_key(swarm, sysid, "mavlink/up"),
                self._on_mavlink_up,
                allowed_origin=zenoh.Locality.REMOTE,
            )
        )

    # -- bad input ------------------------------------------------------------------------

    def bad(self, kind: str, why: str) -> None:
        """Count one dropped input of ``kind`` (a Zenoh key's kind, or ``clock``)."""
        with self._count_lock:
            n = self.bad_input.get(kind, 0) + 1
            self.bad_input[kind] = n
        if n == 1 or n % 1000 == 0:  # say it once, then every thousandth
            _log.warning("agent %d: dropped bad %s input (%d so far): %s", self.sysid, kind, n, why)

    def bad_counts(self) -> dict[str, int]:
        with self._count_lock:
            return dict(self.bad_input)

    def wait(self, timeout_s: float) -> bool:
        """Wait (lock held) until an input is taken or ``timeout_s`` has passed."""
        self._waiting += 1
        try:
            return self.lock.wait(timeout_s)
        finally:
            self._waiting -= 1

    def _wake(self) -> None:
        if self._waiting:
            self.lock.notify_all()

    # -- the core -------------------------------------------------------------------------

    def attach(self, core: AgentCore) -> None:
        """Hand the core what came before it existed; from now on inputs go to it."""
        with self.lock:
            self.core = core
            for cmd in self._pending_commands:
                refused = core.add_command(cmd)
                if refused is not None:
                    self.bad("formation", refused)
            self._pending_commands.clear()
            if self._obstacles is not None:
                core.set_obstacles(self._obstacles)

    def waited_for(self, core: AgentCore, needed: Any) -> list[tuple[int, int]]:
        """The samples of ``needed`` (:meth:`AgentCore.missing`'s argument) still missing
        from neighbours worth waiting for (lock held)."""
        return [
            (j, s)
            for j, s in core.missing(needed)
            if j not in self.gone and j not in self.vehicles_gone
        ]

    def query_ground(self) -> None:
        """Ask the ground station for its formation commands and obstacles (a late joiner
        missed their publication)."""
        import zenoh

        for kind, handler in (
            ("ground/formation", self.on_formation),
            ("obstacles", self.on_obstacles),
        ):
            try:
                # Every reply to ground/formation has the same key: no consolidation, or
                # Zenoh would keep only one of them.
                replies = self.session.get(
                    key(self.swarm, kind), timeout=2.0, consolidation=zenoh.ConsolidationMode.NONE
                )
                for reply in replies:
                    if reply.ok is not None:
                        handler(reply.ok)
            except Exception:  # no queryable yet: the subscription will catch the publication
                _log.debug("query %s failed", kind, exc_info=True)

    def close(self) -> None:
        self._hub.remove(self)
        for entity in self._entities:
            try:
                entity.undeclare()
            except Exception:
                _log.debug("undeclare failed", exc_info=True)

    # -- Zenoh callbacks (never raise: a peer's bad payload is dropped and counted) -------

    def _guarded(self, kind: str, handler: Callable[[Any], None], sample: Any) -> None:
        try:
            handler(sample)
        except Exception as exc:  # a payload that got past validation: still never fatal
            _log.debug("agent %d: %s handler failed", self.sysid, kind, exc_info=True)
            self.bad(kind, f"{type(exc).__name__}: {exc}")

    def _decoded(
        self,
        kind: str,
        sample: Any,
        type_: type[_Payload],
        check: Callable[[_Payload], str | None],
    ) -> _Payload | None:
        """The sample's payload as ``type_`` if it decodes and passes ``check``; else
        counted as bad ``kind`` input."""
        try:
            payload = decode(sample.payload.to_bytes(), type_)
        except msgspec.MsgspecError as exc:
            self.bad(kind, str(exc))
            return None
        problem = check(payload)
        if problem is not None:
            self.bad(kind, problem)
            return None
        return payload

    def published(self, state: State) -> None:
        """The agent published ``state``: into the process's store (:meth:`StateHub.local`)."""
        self._hub.local(state)

    def heard(self, sender: int) -> None:
        """A sample of ``sender`` is in the store (:class:`StateHub`): a wait for it may be
        over."""
        if self._waiting:
            with self.lock:
                self._wake()

    def woken(self) -> None:
        """A neighbour's agent or vehicle came or went: a wait for it may be over."""
        with self.lock:
            self._wake()

    def on_formation(self, sample: Any) -> None:
        self._guarded("formation", self._take_formation, sample)

    def _take_formation(self, sample: Any) -> None:
        command = self._decoded(
            "formation", sample, FormationCommand, lambda c: check_command(c, self.scenario)
        )
        if command is None:
            return
        with self.lock:
            if self.core is None:
                if len(self._pending_commands) >= MAX_PENDING:
                    self.bad("formation", "too many commands before the agent is ready")
                    return
                self._pending_commands.append(command)
            else:
                refused = self.core.add_command(command)
                if refused is not None:
                    self.bad("formation", refused)
            self._wake()

    def on_obstacles(self, sample: Any) -> None:
        self._guarded("obstacles", self._take_obstacles, sample)

    def _take_obstacles(self, sample: Any) -> None:
        obstacles = self._decoded("obstacles", sample, Obstacles, check_obstacles)
        if obstacles is None:
            return
        with self.lock:
            self._obstacles = obstacles
            if self.core is not None:
                self.core.set_obstacles(obstacles)

    def _on_mavlink_up(self, sample: Any) -> None:
        self._guarded("mavlink/up", self._take_mavlink_up, sample)

    def _take_mavlink_up(self, sample: Any) -> None:
        frame = sample.payload.to_bytes()
        source = frame_source(frame)
        if source is None or not 0 < len(frame) <= MAX_FRAME_BYTES:
            self.bad("mavlink/up", f"not a MAVLink frame ({len(frame)} bytes)")
            return
        if source == (self.sysid, COMPANION_COMPONENT):
            return  # our own frame, teed back by the vehicle: never sent twice
        self._forward(frame)


class StateHub:
    """The subscriptions the agents of a process share: one to ``vehicle/*/state``, one to
    the ground station's formation commands and obstacles, one to the liveliness of the
    agents and one to that of the vehicles (:attr:`gone`, :attr:`vehicles_gone`).

    Each state sample is decoded, checked and stored once (:attr:`store`, which their cores
    read), then every agent hears of it (:meth:`PeerInputs.heard`); a bad one is counted by
    every agent, as if each had subscribed itself. The states of the process's own agents
    are stored as they publish them (:meth:`local`): the subscription takes only other
    sessions' (``Locality.REMOTE``). A sender's states must come in ``seq``
    order: a repeat or an older one is refused (the first sample stays). A command or an
    obstacle set is passed to every agent, which checks and counts it as its own; a token
    that comes or goes wakes every agent."""

    def __init__(self, session: Any, swarm: str, scenario: Scenario) -> None:
        self.scenario = scenario
        self.store = SampleStore(max_pending=MAX_PENDING)
        self._agents: list[PeerInputs] = []
        self._lock = threading.Lock()
        self._newest_seq: dict[int, int] = {}
        import zenoh

        # The states of this process's own agents go in by local(), not through Zenoh.
        self._sub = session.declare_subscriber(
            key(swarm, "vehicle/*/state"), self._on_state, allowed_origin=zenoh.Locality.REMOTE
        )
        self._subs = [
            session.declare_subscriber(key(swarm, "ground/formation"), self._on_formation),
            session.declare_subscriber(key(swarm, "obstacles"), self._on_obstacles),
        ]
        self.gone = GoneTokens(session, swarm, "agent", self._woken)
        self.vehicles_gone = GoneTokens(session, swarm, "vehicle", self._woken)

    def add(self, inputs: PeerInputs) -> None:
        with self._lock:
            self._agents = [*self._agents, inputs]  # (a new list: callbacks iterate the old)

    def remove(self, inputs: PeerInputs) -> None:
        with self._lock:
            self._agents = [a for a in self._agents if a is not inputs]

    def _woken(self) -> None:
        for inputs in self._agents:
            inputs.woken()

    def _on_formation(self, sample: Any) -> None:
        for inputs in self._agents:
            inputs.on_formation(sample)

    def _on_obstacles(self, sample: Any) -> None:
        for inputs in self._agents:
            inputs.on_obstacles(sample)

    def _bad(self, why: str) -> None:
        for inputs in self._agents:
            inputs.bad("state", why)

    def local(self, state: State) -> None:
        """A state an agent of this process has just published (its session's own puts do
        not come back to the subscription): stored as a peer's would be, checked the same
        way, without the round trip through Zenoh and the decoding."""
        problem = check_state(state, self.scenario)
        if problem is not None:
            self._bad(problem)
            return
        self._take(state)

    def _on_state(self, sample: Any) -> None:
        try:
            state = self._checked(sample)
            if state is None:
                return
            self._take(state)
        except Exception as exc:  # a payload that got past validation: still never fatal
            _log.debug("state handler failed", exc_info=True)
            self._bad(f"{type(exc).__name__}: {exc}")

    def _take(self, state: State) -> None:
        """Store a checked state if it is its sender's newest by ``seq``; tell the agents."""
        sender, seq = state.sysid, state.seq
        with self._lock:
            newest = self._newest_seq.get(sender, -1)
            if seq <= newest:
                refused: str | None = f"seq {seq} of {sender} after seq {newest}"
            else:
                self._newest_seq[sender] = seq
                refused = None
                if not self.store.add(sender, seq, state.p, state.v) and self.store.full():
                    refused = "too many samples before the agent is ready"
        if refused is not None:
            self._bad(refused)
            return
        for inputs in self._agents:
            inputs.heard(sender)

    def _checked(self, sample: Any) -> State | None:
        try:
            state = decode(sample.payload.to_bytes(), State)
        except msgspec.MsgspecError as exc:
            self._bad(str(exc))
            return None
        parsed = parse_key(str(sample.key_expr))
        if parsed is None or parsed.sysid != state.sysid:
            problem: str | None = f"sysid {state.sysid} on key {str(sample.key_expr)[:80]}"
        else:
            problem = check_state(state, self.scenario)
        if problem is not None:
            self._bad(problem)
            return None
        return state

    def undeclare(self) -> None:
        for entity in (self._sub, *self._subs, self.gone, self.vehicles_gone):
            try:
                entity.undeclare()
            except Exception:  # the session may already be closed
                _log.debug("undeclare failed", exc_info=True)
