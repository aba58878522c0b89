"""The pytest plugin users get with uavlink (docs/testing.md), run as a user's project runs
it: test files in a scratch directory, pytest in a subprocess that finds the plugin by its
``pytest11`` entry point (nothing in the scratch project names it)."""

from __future__ import annotations

import json
import re
import socket
from pathlib import Path

import msgspec
import pytest

pytest_plugins = ["pytester"]
pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "testing.md"


def _example(name: str) -> str:
    """The example file ``name`` of docs/testing.md (between its example markers)."""
    text = DOC.read_text(encoding="utf-8")
    found = re.search(
        rf"<!-- example: {re.escape(name)} -->\n```python\n(.*?)```\n<!-- end example -->",
        text,
        re.DOTALL,
    )
    assert found is not None, f"docs/testing.md has no example {name}"
    return found.group(1)


def _run(pytester: pytest.Pytester, *args: str) -> pytest.RunResult:
    # A user's project: no conftest, no ini naming the plugin; -p no:cacheprovider keeps
    # the scratch directory as the test wrote it.
    return pytester.runpytest_subprocess("-p", "no:cacheprovider", "-v", *args, timeout=240)


@pytest.mark.long
def test_the_documented_example_passes_in_a_scratch_project(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_against_uavlink=_example("test_against_uavlink.py"))
    result = _run(pytester)
    result.assert_outcomes(passed=6)


def _gone(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "State:\tZ" in status  # exited, not yet reaped by its new parent


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def test_a_failing_test_leaves_no_process_or_port_behind(pytester: pytest.Pytester) -> None:
    record = pytester.path / "vehicles.json"
    pytester.makepyfile(
        test_fails=f"""
import json

def test_fails_with_two_vehicles(uavlink_vehicle, uavlink_vehicle_factory):
    other = uavlink_vehicle_factory(sysid=2, speed=5.0)
    vehicles = [uavlink_vehicle, other]
    assert all(v.running() for v in vehicles)
    with open({str(record)!r}, "w") as f:
        json.dump([[v.pid, v.port, v.push_port, v.pymavlink_port] for v in vehicles], f)
    assert False, "the user's test fails here"
"""
    )
    result = _run(pytester)
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*the user's test fails here*"])
    vehicles = json.loads(record.read_text())
    assert len(vehicles) == 2
    for pid, *ports in vehicles:
        assert _gone(pid), f"vehicle process {pid} is still running"
        assert all(_port_free(port) for port in ports)


# A user's file as a PX4 SITL suite has it: plain pymavlink on the fixtures' addresses,
# listening first (no HEARTBEAT sent before the vehicle is heard).
PLAIN_PYMAVLINK = """
from pymavlink import mavutil


def test_a_vehicle_is_heard_and_answers(uavlink_vehicle):
    c = mavutil.mavlink_connection(uavlink_vehicle.connection)
    assert c.wait_heartbeat(timeout=30) is not None
    assert c.target_system == uavlink_vehicle.sysid
    assert c.recv_match(type="ATTITUDE", blocking=True, timeout=30) is not None
    c.mav.param_request_read_send(c.target_system, c.target_component, b"AF_MASS_KG", -1)
    value = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=30)
    assert value.param_id == "AF_MASS_KG" and value.param_value == 500.0


def test_a_swarm_vehicle_is_heard_and_answers(uavlink_swarm):
    swarm = uavlink_swarm("paper-fig3", seed=1)
    c = mavutil.mavlink_connection(swarm.vehicle(2).connection)
    swarm.advance(1.0)  # a held vehicle sends nothing; the socket keeps what it pushed
    assert c.wait_heartbeat(timeout=30) is not None
    assert c.target_system == 2
    c.mav.param_request_read_send(2, 1, b"AF_MASS_KG", -1)
    swarm.advance(0.5)
    value = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=30)
    assert value is not None and value.param_id == "AF_MASS_KG"
    position = c.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=30)
    assert position is not None and position.time_boot_ms > 0
"""


def test_plain_pymavlink_hears_the_fixtures_vehicles(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_plain=PLAIN_PYMAVLINK)
    result = _run(pytester)
    result.assert_outcomes(passed=2)


def test_a_vehicle_that_dies_during_a_test_fails_its_teardown(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        test_dies="""
import os, signal, time

def test_kills_its_vehicle(uavlink_vehicle):
    os.kill(uavlink_vehicle.pid, signal.SIGKILL)
    while uavlink_vehicle.running():
        time.sleep(0.01)
"""
    )
    result = _run(pytester)
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*vehicle 1 exited -9*"])


def test_a_vehicle_that_cannot_start_says_why(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        test_bad="""
import pytest
from uavlink.testing import VehicleStartError

def test_bad_airframe(uavlink_vehicle_factory):
    with pytest.raises(VehicleStartError, match="airframe") as info:
        uavlink_vehicle_factory(airframe="no-such-airframe")
    print("REASON", info.value)
"""
    )
    result = _run(pytester, "-s")
    result.assert_outcomes(passed=1)
    result.stdout.fnmatch_lines(
        [
            "*REASON uavlink vehicle --sysid 1: exited with status 2: *unknown preset 'no-such-airframe'*"
        ]
    )
    result.stdout.fnmatch_lines(["plugins: *uavlink-*"])  # found by its entry point


def test_read_channel_gives_typed_records_of_one_vehicle(fig3_log: Path) -> None:
    from mcap.reader import make_reader

    from uavlink.bus.messages import State
    from uavlink.testing import read_channel

    states = read_channel(fig3_log, "state", sysid=2)
    assert states and all(isinstance(s, State) and s.sysid == 2 for s in states)
    assert [s.seq for s in states] == list(range(len(states)))  # every tick, in order
    with open(fig3_log, "rb") as f:  # as many as the log's own channel holds
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    (channel_id,) = [i for i, c in summary.channels.items() if c.topic.endswith("/2/state")]
    assert len(states) == summary.statistics.channel_message_counts[channel_id]
    assert {s.sysid for s in read_channel(fig3_log, "state")} == {1, 2, 3}
    with pytest.raises(KeyError):
        read_channel(fig3_log, "mavlink/down")


def test_a_swarm_that_a_test_killed_a_process_of_leaves_no_process_logs_behind(
    tmp_path: Path,
) -> None:
    """The launcher keeps its processes' output after a fault (/tmp/uavlink-<swarm>-*):
    a suite whose tests kill agents left one folder per such test in /tmp. A test's swarm
    whose only failed processes are those it killed removes it when stopped."""
    from uavlink.testing import Swarm

    before = set(Path("/tmp").glob("uavlink-*"))  # (other runs of the name may have kept theirs)
    with Swarm("paper-fig3", log=tmp_path / "run.mcap") as swarm:
        swarm.advance(0.5)
        swarm.kill("agent", 3)
        folders = [f for f in Path("/tmp").glob(f"uavlink-{swarm.name}-*") if f not in before]
        assert len(folders) == 1 and (folders[0] / "agent-3.log").exists()
        swarm.advance(0.5)
        result = swarm.stop()
    assert result is not None and swarm.lost == ["agent 3"]
    assert result.failed == {"agent-3": -9}
    assert result.process_logs is None and not folders[0].exists()


def test_a_held_swarm_logs_what_one_run_logs(tmp_path: Path) -> None:
    """ring12 (sinusoidal delays, 5 % loss) advanced in uneven steps that cut its lockstep
    windows (15 ticks) anywhere, packed otherwise too: the same state and control payloads,
    in the same order, as one run of the scenario — a prefix of them, since the held swarm
    stops at t = 1.02 s."""
    from log_helpers import state_control_payloads as payloads

    from uavlink.engines.swarm import SwarmOptions, run_swarm
    from uavlink.scenario import load_scenario
    from uavlink.testing import Swarm

    name = "ring12-v-to-line"
    one = run_swarm(
        load_scenario(name).replace(duration_s=2.0), tmp_path / "one.mcap",
        SwarmOptions(scenario_ref=name, vehicles_per_process=4),
    )  # fmt: skip
    assert one.clean, (one.failed, one.lost)
    with Swarm(name, log=tmp_path / "held.mcap", vehicles_per_process=6) as swarm:
        for step in (0.3, 0.02, 0.7):
            swarm.advance(step)
        assert swarm.t == pytest.approx(1.02)
    a, b = payloads(tmp_path / "one.mcap"), payloads(tmp_path / "held.mcap")
    assert sorted(b) == sorted((i, kind) for i in range(1, 13) for kind in ("state", "control"))
    for channel, held in b.items():
        assert len(held) >= 51, channel  # ticks 0-50 flown
        assert held == a[channel][: len(held)], channel


def test_an_external_agent_that_stamps_its_ticks_is_followed_deterministically(
    tmp_path: Path,
) -> None:
    """docs/testing.md's SlotKeeper flies vehicle 2 of its TRIO scenario twice, advanced in
    different steps: the same state and control payloads, in the same order."""
    import importlib.util

    from uavlink.testing import Swarm, read_channel

    module_path = tmp_path / "example_module.py"
    module_path.write_text(_example("test_against_uavlink.py"))
    spec = importlib.util.spec_from_file_location("example_module", module_path)
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    scenario = tmp_path / "trio.toml"
    scenario.write_text(example.TRIO)
    runs = []
    for name, steps in (("a", (4.0,)), ("b", (0.5, 1.02, 2.48))):
        with Swarm(scenario, external_agents=[2], log=tmp_path / f"{name}.mcap") as swarm:
            keeper = example.SlotKeeper(
                swarm.vehicle(2), [-28.868, -50.0, 0.0], [0.0, 0.0, 3000.0], [160.0, 0.0, 0.0]
            )
            keeper.start()
            for step in steps:
                swarm.advance(step)
            keeper.halt.set()
            keeper.join()
        assert swarm.result is not None and swarm.result.clock.deadline_misses == 0
        runs.append(
            {
                (i, kind): [msgspec.json.encode(r) for r in read_channel(swarm.log, kind, sysid=i)]
                for i in (1, 2, 3)
                for kind in ("state", "control")
            }
        )
    a, b = runs
    assert len(a[(2, "state")]) == 200 and a[(2, "control")] == []  # no uavlink agent for 2
    assert len(a[(1, "control")]) == 200
    assert a == b


def test_mavsdk_finds_a_swarm_vehicle_while_the_swarm_advances() -> None:
    pytest.importorskip("mavsdk.asyncio", reason="needs the native mavsdk >= 4 binding")
    import asyncio
    import threading

    from uavlink.testing import Swarm

    async def system_id(address: str) -> int | None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(address)
            system = await sdk.first_autopilot(timeout_s=60.0)
            return None if system is None else int(await system.get_system_id())

    found: list[int | None] = []
    swarm = Swarm("paper-fig3")
    with swarm:
        address = swarm.vehicle(2).mavsdk_address
        finder = threading.Thread(target=lambda: found.append(asyncio.run(system_id(address))))
        finder.start()
        while finder.is_alive() and swarm.t < 60.0:  # a held vehicle sends nothing
            swarm.advance(1.0)
        finder.join()
    swarm.close()  # (its log was in a directory of its own)
    assert not swarm.log.exists()
    assert found == [2]
