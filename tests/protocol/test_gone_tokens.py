"""Who is not waited for in lockstep, over a real Zenoh router: a neighbour whose agent's
or vehicle's liveliness token went away (:class:`uavlink.bus.lockstep.GoneTokens`), and
a vehicle's own agent once its token is gone. A vehicle killed mid-run used to cost each
neighbouring agent three tick timeouts (6 s) before it stopped waiting for the samples
that its agent, left without telemetry, never publishes; a killed agent cost its vehicle
as much. docs/swarm.md, "Faults"."""

from __future__ import annotations

import threading
import time
from typing import Any

from wait_helpers import WAIT_S, until

from uavlink.bus.lockstep import GoneTokens, participant_key
from uavlink.scenario import load_scenario
from vehicles.agent_inputs import PeerInputs
from vehicles.lockstep_clock import LockstepVehicleClock


def test_gone_tokens_follow_a_role_and_only_that_role(sessions: tuple[Any, Any, str]) -> None:
    observer, peer, swarm = sessions
    changes = threading.Semaphore(0)
    vehicles = GoneTokens(observer, swarm, "vehicle", changes.release)
    try:
        vehicle_3 = peer.liveliness().declare_token(participant_key(swarm, "vehicle", 3))
        agent_3 = peer.liveliness().declare_token(participant_key(swarm, "agent", 3))
        assert changes.acquire(timeout=WAIT_S)  # it came: nothing is gone
        assert 3 not in vehicles
        agent_3.undeclare()  # another role's token: not this one's business
        vehicle_3.undeclare()
        assert changes.acquire(timeout=WAIT_S)
        assert vehicles.ids == {3}
        vehicle_3 = peer.liveliness().declare_token(participant_key(swarm, "vehicle", 3))
        assert changes.acquire(timeout=WAIT_S)
        assert vehicles.ids == set()  # back: waited for again
        vehicle_3.undeclare()
    finally:
        vehicles.undeclare()


class _Core:
    """What PeerInputs asks of an agent core here: every sample asked for is missing."""

    def missing(self, needed: list[tuple[int, int]]) -> list[tuple[int, int]]:
        return list(needed)


def test_an_agent_stops_waiting_for_a_neighbour_once_its_vehicle_or_agent_is_gone(
    sessions: tuple[Any, Any, str],
) -> None:
    """Agent 1 waits for samples of 2 and 3. Vehicle 2's token goes: a wait in progress
    ends (it is woken), and 2 is no longer waited for though its agent lives; agent 3's
    token goes: neither is 3. Vehicle 2 back: 2 is waited for again.

    A token that goes within milliseconds of a liveliness subscriber's declaration on
    another session may never reach it as gone (eclipse-zenoh 1.x, over a router: 2 of
    200 tries with 0–8 ms between them, none of 300 with 50 ms; this test once waited its
    whole timeout so): the inputs' subscriptions are first seen to take a probe's going."""
    observer, peer, swarm = sessions
    inputs = PeerInputs(observer, swarm, 1, load_scenario("paper-fig3"), lambda _frame: None)
    core: Any = _Core()
    needed = [(2, 10), (3, 10)]
    tokens = {
        (role, j): peer.liveliness().declare_token(participant_key(swarm, role, j))
        for role in ("agent", "vehicle")
        for j in (2, 3)
    }
    try:
        _until_gone_is_seen(peer, swarm, inputs)
        with inputs.lock:
            assert inputs.waited_for(core, needed) == needed
        woken = threading.Event()

        def wait_for_two() -> None:
            with inputs.lock:
                while (2, 10) in inputs.waited_for(core, needed):
                    inputs.wait(WAIT_S)
            woken.set()

        waiter = threading.Thread(target=wait_for_two, daemon=True)
        waiter.start()
        tokens.pop(("vehicle", 2)).undeclare()
        assert woken.wait(WAIT_S), "the wait for vehicle 2's agent's sample did not end"
        waiter.join(WAIT_S)
        with inputs.lock:
            assert inputs.waited_for(core, needed) == [(3, 10)]
        tokens.pop(("agent", 3)).undeclare()
        until(lambda: 3 in inputs.gone, "agent 3's token to go")
        with inputs.lock:
            assert inputs.waited_for(core, needed) == []
        tokens[("vehicle", 2)] = peer.liveliness().declare_token(
            participant_key(swarm, "vehicle", 2)
        )
        until(lambda: 2 not in inputs.vehicles_gone, "vehicle 2's token to come back")
        with inputs.lock:
            assert inputs.waited_for(core, needed) == [(2, 10)]
    finally:
        for token in tokens.values():
            token.undeclare()
        inputs.close()


def _until_gone_is_seen(peer: Any, swarm: str, inputs: PeerInputs) -> None:
    """Until both of ``inputs``' liveliness subscriptions take a token's going: a probe
    token of an id the test does not use comes and goes, a new one each try."""
    for role, gone in (("agent", inputs.gone), ("vehicle", inputs.vehicles_gone)):
        for probe in range(100, 150):
            token = peer.liveliness().declare_token(participant_key(swarm, role, probe))
            token.undeclare()
            deadline = time.monotonic() + 1.0
            while probe not in gone and time.monotonic() < deadline:
                time.sleep(0.01)
            if probe in gone:
                break
        else:
            raise AssertionError(f"the {role} tokens' going was never seen")


class _Granted:
    """A participant whose every tick is granted; it records the ticks reported."""

    def __init__(self) -> None:
        self.tick = 0
        self.reported: list[int] = []

    def next_tick(self, timeout_s: float | None = None) -> Any:
        self.tick += 1
        return type("Tick", (), {"tick": self.tick, "final": False})()

    def done(self, tick: int, deadline_misses: int = 0) -> None:
        self.reported.append(tick)


def test_a_vehicle_does_not_wait_for_the_setpoints_of_its_gone_agent() -> None:
    gone = False
    clock = LockstepVehicleClock(
        _Granted(),  # type: ignore[arg-type]
        20,
        setpoint_wait_s=3600.0,  # never over while the agent lives
        agent_gone=lambda: gone,
    )
    clock.bind(lambda _ms: False)  # no setpoint ever comes
    assert clock.time_until(0.04) > 0.0  # the agent lives: wait for its setpoint
    gone = True
    assert clock.time_until(0.04) == 0.0  # gone: fly on (its failsafe will act)
    assert clock.deadline_misses == 0  # not a late agent: a gone one
