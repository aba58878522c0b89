"""The swarm engine end to end: separate processes over MAVLink/UDP and Zenoh.

Every test launches real vehicles, agents, a ground station and a recorder through
``uavlink.engines.swarm.run_swarm`` (ports and swarm names allocated per run) and checks the MCAP
log the recorder wrote.
"""

from __future__ import annotations

import json
import shutil
import signal
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from log_helpers import state_control_payloads
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from paper_criteria import assert_meets_fig3, assert_meets_fig6
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from uavlink.analysis.report import compute_report, load_run
from uavlink.bus.keys import parse_key
from uavlink.engines.swarm import (
    SwarmHandles,
    SwarmOptions,
    lockstep_window,
    run_swarm,
    vehicles_per_process,
)
from uavlink.log.reader import read_messages
from uavlink.mavlink.states import CUSTOM_MODE, Mode
from uavlink.scenario import load_scenario

pytestmark = pytest.mark.slow


def _fly(
    tmp_path: Path,
    name: str,
    duration: float | None = None,
    hook=None,
    scenario: str = "paper-fig3",
    **options,
) -> tuple[Path, object]:
    sc = load_scenario(scenario)
    if duration is not None:
        sc = sc.replace(duration_s=duration)
    path = tmp_path / f"{name}.mcap"
    result = run_swarm(sc, path, SwarmOptions(scenario_ref=scenario, **options), hook=hook)
    if result.process_logs is not None:  # kept after a fault; the tests read the log only
        shutil.rmtree(result.process_logs, ignore_errors=True)
    return path, result


def _by_kind(path: Path) -> dict[tuple[int | None, str], list]:
    out: dict[tuple[int | None, str], list] = defaultdict(list)
    for msg in read_messages(path):
        parsed = parse_key(msg.topic)
        if parsed is not None:
            out[(parsed.sysid, parsed.kind)].append(msg)
    return out


@pytest.fixture(scope="module")
def swarm_fig3(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """The default job: `uavlink run paper-fig3` (swarm, lockstep), the whole 200 s."""
    return _fly(tmp_path_factory.mktemp("swarm"), "paper-fig3")


def _assert_agrees_with_batch(swarm_log: Path, batch_log: Path) -> None:
    swarm_run, batch_run = load_run(swarm_log), load_run(batch_log)
    assert swarm_run.t[-1] == batch_run.t[-1]
    gap = np.linalg.norm(swarm_run.p[-1] - batch_run.p[-1], axis=1)
    assert gap.max() < 5.0  # MAVLink's float32 telemetry is the only difference (docs/swarm.md)


def test_swarm_fig3_meets_the_paper_and_agrees_with_batch(swarm_fig3, fig3_log: Path) -> None:
    path, result = swarm_fig3
    assert result.clock.deadline_misses == 0
    assert result.lost == []
    report = compute_report(load_run(path))
    assert report["engine"] == "swarm"
    assert_meets_fig3(report)
    _assert_agrees_with_batch(path, fig3_log)


@pytest.mark.long
@pytest.mark.parametrize(
    ("name", "criteria"),
    [("paper-fig3-tvd", assert_meets_fig3), ("paper-fig6-tvd", assert_meets_fig6)],
)
def test_swarm_meets_the_paper_with_time_varying_delays_and_agrees_with_batch(
    tmp_path: Path, name: str, criteria, request: pytest.FixtureRequest
) -> None:
    """The paper's scenarios with τ(t) varying in [0.1, 0.5] s (docs/delay.md), flown whole
    by the swarm engine: the criteria of their constant-delay versions, and the batch
    engine's trajectory (every agent draws its links' delays itself, from the seed). Three
    vehicles (and agents) to a process: the packing changes no result
    (test_results_do_not_depend_on_the_packing_or_the_window) and halves the run's cost."""
    path, result = _fly(tmp_path, name, scenario=name, vehicles_per_process=3)
    assert result.clean, (result.failed, result.lost)
    assert result.clock.deadline_misses == 0
    report = compute_report(load_run(path))
    assert report["engine"] == "swarm"
    criteria(report)
    batch_log = request.getfixturevalue(name.removeprefix("paper-").replace("-", "_") + "_log")
    _assert_agrees_with_batch(path, batch_log)


def test_swarm_log_holds_every_vehicle_channel_without_gaps(swarm_fig3) -> None:
    path, _ = swarm_fig3
    kinds = _by_kind(path)
    ticks = load_scenario("paper-fig3").ticks
    for sysid in (1, 2, 3):
        for kind in ("state", "control", "link", "status", "mavlink/down", "mavlink/up"):
            assert kinds[(sysid, kind)], (sysid, kind)
        seqs = [json.loads(m.data)["seq"] for m in kinds[(sysid, "state")]]
        assert seqs == list(range(ticks + 1))  # nothing published was lost
        # raw frames are MAVLink 2 of the vehicle (down) and of its agent (up)
        codec = mavlink.MAVLink(None)
        down = codec.parse_buffer(kinds[(sysid, "mavlink/down")][0].data)
        assert down and down[0].get_srcSystem() == sysid
        up = codec.parse_buffer(kinds[(sysid, "mavlink/up")][-1].data)
        assert up and up[0].get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    assert kinds[(None, "ground/formation")]
    assert kinds[(None, "obstacles")]
    acks = [json.loads(m.data) for m in kinds[(None, "ground/event")]]
    assert {(a["kind"], a["sysid"]) for a in acks} >= {("ack", 1), ("ack", 2), ("ack", 3)}


def test_results_do_not_depend_on_the_packing_or_the_window(tmp_path: Path) -> None:
    """ring12 (sinusoidal delays, 5 % loss, Eq. 21 between all pairs) four ways: a process
    per vehicle and per agent with a barrier every tick; four vehicles (and agents) per
    process, their agents stepped in one compiled call, with a barrier every tick and with
    the scenario's window; the automatic packing (one process of 12 of each) and window. The same state and control
    payloads, in the same order."""
    sc = load_scenario("ring12-v-to-line")
    assert lockstep_window(sc) == 15  # τ ≥ 0.3 s at 20 ms
    assert lockstep_window(load_scenario("paper-fig3")) == 25
    assert vehicles_per_process(sc) == 12  # one process per role
    runs = {
        "k1-w1": {"vehicles_per_process": 1, "window": 1},
        "k4-w1": {"vehicles_per_process": 4, "window": 1},
        "k4": {"vehicles_per_process": 4},
        "auto": {},
    }
    payloads = {}
    for name, options in runs.items():
        path, result = _fly(tmp_path, name, 2.0, scenario="ring12-v-to-line", **options)
        assert result.clean, (name, result.failed, result.lost)
        payloads[name] = state_control_payloads(path)
    assert sorted(payloads["k4"]) == sorted(
        (i, kind) for i in range(1, 13) for kind in ("state", "control")
    )
    a = payloads["k1-w1"]
    for name in ("k4-w1", "k4", "auto"):
        b = payloads[name]
        assert a.keys() == b.keys()
        for channel in a:
            assert len(a[channel]) == (101 if channel[1] == "state" else 100)
            assert a[channel] == b[channel], (name, channel)


def test_a_killed_process_of_several_vehicles_or_agents_takes_only_its_own(tmp_path: Path) -> None:
    """Four per process: SIGKILL of the agents of 1-4 puts vehicles 1-4 in CRUISE, SIGKILL of
    the vehicles 9-12 makes their agents report a lost link; 5-8 fly to the end."""
    seen: dict[str, int | None] = {}

    def hook(tick: int, h: SwarmHandles) -> None:
        if tick == 100:
            h.children["agents-1-4"].signal(signal.SIGKILL)
            h.children["vehicles-9-12"].signal(signal.SIGKILL)
        if tick == 250:  # 3 s later: past the vehicles' 1 s setpoint timeout
            seen["mode 2"] = _heartbeat_of(h.port_base + 2, 2)

    path, result = _fly(
        tmp_path, "kill-packs", 6.0, hook, scenario="ring12-v-to-line", vehicles_per_process=4
    )
    assert seen["mode 2"] == CUSTOM_MODE[Mode.CRUISE]
    lost = {" ".join(entry.split()[:2]) for entry in result.lost}
    assert lost == {f"agent {i}" for i in range(1, 5)} | {f"vehicle {i}" for i in range(9, 13)}
    assert result.failure is None and result.ticks == 300
    assert result.exit_codes["agents-1-4"] == -9 and result.exit_codes["vehicles-9-12"] == -9
    kinds = _by_kind(path)
    for sysid in range(5, 9):  # the others flew to the end, nothing missing
        seqs = [json.loads(m.data)["seq"] for m in kinds[(sysid, "state")]]
        assert seqs == list(range(301))
    for sysid in range(9, 13):  # their agents live on and say why they have no vehicle
        statuses = [json.loads(m.data) for m in kinds[(sysid, "status")]]
        assert any("vehicle link lost" in " ".join(s["errors"]) for s in statuses), sysid
    for sysid in range(1, 5):  # the vehicles fly on (CRUISE), teeing their telemetry
        assert kinds[(sysid, "mavlink/down")][-1].log_time_ns >= 5.5e9


def _heartbeat_of(port: int, sysid: int, timeout_s: float = 5.0) -> int | None:
    """custom_mode of a vehicle's HEARTBEAT, asked for with REQUEST_MESSAGE (pymavlink)."""
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=250, dialect="common"
    )
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            conn.mav.command_long_send(
                sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0
            )
            msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() == sysid:
                return int(msg.custom_mode)
        return None
    finally:
        conn.close()


def test_killing_an_agent_drops_its_vehicle_to_cruise_and_the_run_goes_on(tmp_path: Path) -> None:
    seen: dict[str, int | None] = {}

    def hook(tick: int, h: SwarmHandles) -> None:
        if tick == 150:
            h.children["agent-2"].signal(signal.SIGKILL)
        if tick == 400:  # 5 s later: past the vehicle's 1 s setpoint timeout
            seen["mode"] = _heartbeat_of(h.port_base + 2, 2)

    path, result = _fly(tmp_path, "kill-agent", duration=10.0, hook=hook, vehicles_per_process=1)
    assert seen["mode"] == CUSTOM_MODE[Mode.CRUISE]
    assert any(entry.startswith("agent 2") for entry in result.lost)
    assert result.failure is None and result.ticks == 500  # the others flew to the end
    assert result.exit_codes["agent-2"] == -9 and not result.clean
    kinds = _by_kind(path)
    events = [json.loads(m.data) for m in kinds[(None, "ground/event")]]
    assert any(e["kind"] == "lost" and e["sysid"] == 2 for e in events)
    # The Log panel's lines (docs/foxglove.md): the launcher's warning, the station's event,
    # the vehicle's STATUSTEXT as it drops to CRUISE, each a WARNING or INFO as it says.
    lines = [json.loads(m.data) for m in kinds[(None, "foxglove/log")]]
    launcher = [x for x in lines if x["name"].startswith("uavlink.") and "agent 2" in x["message"]]
    assert launcher and all(x["level"] == 3 and x["file"] and x["line"] > 0 for x in launcher)
    assert any(x["name"] == "ground" and x["message"].startswith("lost UAV 2") and x["level"] == 3 for x in lines)  # fmt: skip
    assert any(x["name"] == "uav2" and x["message"].startswith("mode CRUISE") for x in lines)
    ticks = load_scenario("paper-fig3").replace(duration_s=10.0).ticks
    for sysid in (1, 3):  # the others flew to the end, nothing missing
        seqs = [json.loads(m.data)["seq"] for m in kinds[(sysid, "state")]]
        assert seqs == list(range(ticks + 1))
    report = compute_report(load_run(path))  # the log reads; vehicle 2's states stop at its agent
    assert report["duration_s"] > 0
    last = [json.loads(m.data) for m in kinds[(1, "state")]][-1]
    assert np.linalg.norm(last["v"]) > 60.0


def test_sigkill_of_the_recorder_leaves_a_readable_log(tmp_path: Path) -> None:
    killed_at_ns: list[int] = []

    def hook(tick: int, h: SwarmHandles) -> None:
        if tick == 250:
            killed_at_ns.append(time.time_ns())
            h.children["recorder"].signal(signal.SIGKILL)

    path, result = _fly(tmp_path, "kill-recorder", duration=30.0, hook=hook)
    assert result.recorder_died
    # a run nobody records ends at once (it flew on for the whole duration)
    assert result.failure is not None and result.failure.startswith("recorder exited (-9)")
    assert result.ticks < 1500
    assert result.process_logs is not None and not result.clean
    problems: list[str] = []
    messages = list(read_messages(path, problems=problems))
    states = [json.loads(m.data) for m in messages if m.topic == "vehicle/1/state"]
    assert states, "nothing readable"
    assert problems  # it says what was lost
    assert states[-1]["t"] <= 5.0 + 0.02  # killed at t = 5 s
    # publish_time is the recorder's wall clock: it lost at most about the last second
    newest_ns = max(m.publish_time_ns for m in messages)
    assert killed_at_ns[0] - newest_ns < 1.6e9
    assert [s["seq"] for s in states] == list(range(len(states)))
    # mcap's own stream reader gets exactly as far
    channels: dict[int, str] = {}
    count = 0
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif (
                    isinstance(record, Message)
                    and channels.get(record.channel_id) == "vehicle/1/state"
                ):
                    count += 1
        except Exception:  # the file ends inside a chunk: that is the point
            pass
    assert count == len(states)


def test_stopping_a_vehicle_makes_its_agent_report_a_lost_link(tmp_path: Path) -> None:
    def hook(tick: int, h: SwarmHandles) -> None:
        if tick == 100:
            h.children["vehicle-3"].signal(signal.SIGTERM)

    path, result = _fly(tmp_path, "stop-vehicle", duration=5.0, hook=hook, vehicles_per_process=1)
    assert result.exit_codes["agent-3"] == 0  # it did not crash
    statuses = [json.loads(m.data) for m in _by_kind(path)[(3, "status")]]
    assert any("vehicle link lost" in " ".join(s["errors"]) for s in statuses)
    assert any(r.startswith("vehicle 3") for r in result.lost)


def test_realtime_run_publishes_every_tick_and_loses_no_state(tmp_path: Path) -> None:
    path, result = _fly(tmp_path, "realtime", duration=4.0, realtime=True, speed=5.0)
    assert result.clock.ticks_published == 201
    for sysid in (1, 2, 3):  # real time: late ticks are counted, but no tick is skipped
        seqs = [json.loads(m.data)["seq"] for m in _by_kind(path)[(sysid, "state")]]
        assert seqs == list(range(201))
