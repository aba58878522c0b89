"""A process's one subscription to the swarm's states, over a real Zenoh router
(:class:`vehicles.agent_inputs.StateHub`, docs/swarm.md "Packing"): other sessions' states
through it, the process's own agents' states straight into its store."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from wait_helpers import until

from uavlink.bus.keys import vehicle_key
from uavlink.bus.messages import State, encode
from uavlink.scenario import load_scenario
from vehicles.agent_inputs import StateHub


def test_a_process_stores_its_own_agents_states_and_hears_only_other_sessions(
    sessions: tuple[Any, Any, str],
) -> None:
    """The hub's subscription takes only other sessions' states (Zenoh would deliver a
    session's own puts to its own subscribers, each state decoded a second time and refused
    as a repeat); what the process's agents publish goes in by ``local``, checked as a
    peer's would be."""
    here, other, swarm = sessions
    hub = StateHub(here, swarm, load_scenario("paper-fig3"))
    refused: list[str] = []
    hub._bad = refused.append  # type: ignore[method-assign]  # (what every agent would count)
    try:
        own = State(sysid=1, seq=4, t=0.08, p=[0.0, 0.0, 3000.0], v=[160.0, 0.0, 0.0])
        here.put(vehicle_key(swarm, 1, "state"), encode(own))  # (as the agent publishes it)
        hub.local(own)
        peer = State(sysid=2, seq=4, t=0.08, p=[0.0, 50.0, 3000.0], v=[160.0, 0.0, 0.0])
        other.put(vehicle_key(swarm, 2, "state"), encode(peer))
        tick = np.array([4])
        until(lambda: bool(hub.store.held(hub.store.rows([2]), tick).all()), "the peer's state")
        here.put(vehicle_key(swarm, 1, "state"), encode(own))  # (once more: still not heard)
        other.put(vehicle_key(swarm, 2, "state"), encode(peer))  # a repeat from a peer is
        until(lambda: bool(refused), "the peer's repeat refused")
        assert refused == ["seq 4 of 2 after seq 4"]  # refused; our own puts never came back
        assert hub.store.held(hub.store.rows([1]), tick).all()
        bad = State(sysid=1, seq=5, t=0.1, p=[math.nan, 0.0, 3000.0], v=[160.0, 0.0, 0.0])
        hub.local(bad)
        assert len(refused) == 2 and hub._newest_seq[1] == 4  # checked as a peer's is
    finally:
        hub.undeclare()
