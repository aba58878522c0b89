"""The vehicle tees its own MAVLink onto Zenoh (``mavlink/down``, its agent's frames on
``mavlink/up``), so a killed agent does not take its vehicle out of the log: the CRUISE
fallback is there to see. A real swarm, an agent killed with SIGKILL mid-run."""

from __future__ import annotations

import itertools
import json
import shutil
import signal
from collections import defaultdict
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from uavlink.bus.keys import parse_key
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, run_swarm
from uavlink.log.reader import read_messages
from uavlink.mavlink.states import CUSTOM_MODE, Mode
from uavlink.scenario import load_scenario

pytestmark = pytest.mark.slow

KILL_TICK = 150  # t = 3 s


def _frames(path: Path) -> tuple[dict[tuple[int, str], list[tuple[float, bytes]]], float]:
    """Raw MAVLink frames per (vehicle, direction) with their simulation time."""
    out: dict[tuple[int, str], list[tuple[float, bytes]]] = defaultdict(list)
    epoch_ns = None
    messages = list(read_messages(path))
    for msg in messages:
        parsed = parse_key(msg.topic)
        if parsed is not None and parsed.kind == "state" and epoch_ns is None:
            epoch_ns = msg.log_time_ns - round(json.loads(msg.data)["t"] * 1e9)
    assert epoch_ns is not None
    end = 0.0
    for msg in messages:
        parsed = parse_key(msg.topic)
        if parsed is None or parsed.sysid is None:
            continue
        t = (msg.log_time_ns - epoch_ns) / 1e9
        end = max(end, t)
        if parsed.kind in ("mavlink/down", "mavlink/up"):
            out[(parsed.sysid, parsed.kind)].append((t, msg.data))
    return out, end


def _parse(frame: bytes) -> mavlink.MAVLink_message:
    (msg,) = mavlink.MAVLink(None).parse_buffer(frame)
    return msg


def test_a_killed_agents_vehicle_stays_in_the_log_and_shows_cruise(tmp_path: Path) -> None:
    def hook(tick: int, h: SwarmHandles) -> None:
        if tick == KILL_TICK:
            h.children["agent-2"].signal(signal.SIGKILL)

    sc = load_scenario("paper-fig3").replace(duration_s=10.0)
    path = tmp_path / "kill-agent.mcap"
    options = SwarmOptions(scenario_ref="paper-fig3", vehicles_per_process=1)  # agent 2 alone
    result = run_swarm(sc, path, options, hook=hook)
    if result.process_logs is not None:  # kept after the fault; the test reads the log only
        shutil.rmtree(result.process_logs, ignore_errors=True)
    assert any(entry.startswith("agent 2") for entry in result.lost)
    frames, end = _frames(path)
    kill_t = KILL_TICK * sc.period_ms / 1000
    heartbeats = [
        (t, msg.custom_mode)
        for t, frame in frames[(2, "mavlink/down")]
        if (msg := _parse(frame)).get_type() == "HEARTBEAT"
    ]
    before = [mode for t, mode in heartbeats if t < kill_t]
    after = [mode for t, mode in heartbeats if t > kill_t + 2.0]  # past the 1 s failsafe
    assert before and before[-1] == CUSTOM_MODE[Mode.OFFBOARD]
    assert len(after) >= 5  # one a second to the end of the run
    assert set(after) == {CUSTOM_MODE[Mode.CRUISE]}
    assert heartbeats[-1][0] > end - 1.5
    for sysid in (1, 2, 3):  # one tee per direction: no frame twice
        for direction in ("mavlink/down", "mavlink/up"):
            seqs = [_parse(frame).get_seq() for _, frame in frames[(sysid, direction)]]
            assert seqs, (sysid, direction)
            steps = [(b - a) % 256 for a, b in itertools.pairwise(seqs)]
            assert 0 not in steps, (sysid, direction)
    # the agent's frames on its vehicle's mavlink/up, as the vehicle received them
    up = [_parse(frame) for _, frame in frames[(1, "mavlink/up")]]
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in up} == {
        (1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
    }
    assert sum(m.get_type() == "SET_ATTITUDE_TARGET" for m in up) == sc.ticks
