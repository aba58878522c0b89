"""Signed MAVLink end to end: real processes, real UDP, real Zenoh.

- pymavlink with the key talks to a signed vehicle (HEARTBEAT, a PARAM read); without it
  the vehicle does not answer and counts the frames as bad signatures.
- A signed paper-fig3 swarm (shortened, lockstep) logs the same ``state`` and ``control``
  payloads, byte for byte, as the unsigned run, while it is attacked: an outside client's
  unsigned SET_ATTITUDE_TARGET setpoints and commands straight to vehicle 2's UDP port, an
  unsigned GCS at the bridge, unsigned and wrongly signed frames published on vehicle 3's
  ``mavlink/up``; each is refused and counted where the docs say. A GCS with the key reads
  a parameter through the bridge. No child's command line holds the key, nor does the log.
- The whole signed paper-fig3, started as a user starts it (``uavlink run --signing-key
  FILE``), meets the paper's criteria.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from log_helpers import state_control_payloads
from mcap.stream_reader import StreamReader
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from wait_helpers import WAIT_S, until

from uavlink.analysis.report import compute_report, load_run
from uavlink.bus.keys import parse_key, vehicle_key
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, run_swarm
from uavlink.log.reader import read_messages
from uavlink.mavlink.states import CUSTOM_MODE, Mode
from uavlink.mavlink.wire import frame_signed, new_codec, pack_next
from uavlink.process.ports import free_udp_port
from uavlink.process.signing import SIGNING_KEY_ENV
from uavlink.scenario import load_scenario
from uavlink.testing import SitlVehicle, use_mavlink2

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.fixture(autouse=True)
def _mavlink2() -> None:
    use_mavlink2()  # signing is MAVLink 2 only; mavutil starts on 1 otherwise


def _proc_file(pid: int, name: str) -> bytes:
    """``/proc/<pid>/<name>`` once the kernel has set it up. A child's ``Popen`` returns when
    its exec has closed the close-on-exec pipe, which is before the kernel has put the new
    argument and environment areas in place: read in that window, ``cmdline`` and
    ``environ`` are empty (the ground station is started last, just before tick -1)."""
    deadline = time.monotonic() + WAIT_S
    while not (raw := Path(f"/proc/{pid}/{name}").read_bytes()) and time.monotonic() < deadline:
        time.sleep(0.01)
    return raw


def _cmdline(pid: int) -> bytes:
    return _proc_file(pid, "cmdline")


def _environ(pid: int) -> dict[str, str]:
    raw = _proc_file(pid, "environ")
    pairs = (entry.partition(b"=") for entry in raw.split(b"\0") if entry)
    return {k.decode(errors="replace"): v.decode(errors="replace") for k, _, v in pairs}


def _key_forms(key: bytes) -> list[bytes]:
    return [key, key.hex().encode(), key.hex().upper().encode()]


def _unsigned(sysid: int = 250, compid: int = 190) -> mavlink.MAVLink:
    return new_codec(sysid, compid)


# --- one vehicle, pymavlink --------------------------------------------------------------


def test_pymavlink_with_the_key_is_answered_and_without_it_is_not() -> None:
    key = secrets.token_bytes(32)
    vehicle = SitlVehicle(1, signing_key=key).start()
    try:
        assert vehicle.pid is not None
        line = _cmdline(vehicle.pid)
        assert not any(form in line for form in _key_forms(key))  # given in the environment
        assert _environ(vehicle.pid)[SIGNING_KEY_ENV] == key.hex()

        stranger = mavutil.mavlink_connection(vehicle.udpout_connection, source_system=251)
        for _ in range(4):
            stranger.mav.heartbeat_send(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            stranger.mav.param_request_read_send(1, 1, b"AF_MASS_KG", -1)
        time.sleep(2.0)  # (ample for a reply that must not come)
        assert stranger.recv_match(blocking=False) is None  # not answered, not streamed to

        gcs = mavutil.mavlink_connection(vehicle.udpout_connection, source_system=255)
        gcs.setup_signing(key, sign_outgoing=True)
        deadline = time.monotonic() + WAIT_S
        heartbeat = None
        while heartbeat is None and time.monotonic() < deadline:
            gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            heartbeat = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        assert heartbeat is not None and heartbeat._signed
        gcs.mav.param_request_read_send(1, 1, b"AF_MASS_KG", -1)
        value = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=WAIT_S)
        assert value is not None and value.param_id == "AF_MASS_KG" and value._signed
        # the stranger's 8 frames are the vehicle's bad signatures (SYS_STATUS errors_count1)
        status = gcs.recv_match(
            type="SYS_STATUS",
            condition="SYS_STATUS.errors_count1>=8",
            blocking=True,
            timeout=WAIT_S,
        )
        assert status is not None and status.errors_count1 == 8
        stranger.close()
        gcs.close()
    finally:
        assert vehicle.stop() == 0


@pytest.mark.parametrize(
    "argv",
    [
        ["agent", "--sysid", "1", "--scenario", "paper-fig3", "--signing-key", "12ab"],
        ["vehicle", "--sysid", "1", "--signing-key", "/nonexistent/key"],
        ["ground", "--scenario", "paper-fig3", "--gcs", "udp:127.0.0.1:9", "--signing-key", "x"],
        ["run", "paper-fig3", "--engine", "batch", "--signing-key", "00" * 32],
    ],
)
def test_a_bad_signing_key_is_one_line_and_exit_2(argv: list[str], tmp_path: Path) -> None:
    env = dict(os.environ, **{SIGNING_KEY_ENV: ""})
    done = subprocess.run(
        [sys.executable, "-m", "uavlink", *argv],
        capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "signing-key" in lines[0], done.stderr


# --- a signed swarm under attack, and the same swarm unsigned ----------------------------


@dataclass
class _Attack:
    """What the hook of the signed run did and saw, for the tests to check."""

    key: bytes
    gcs_port: int
    cmdlines: dict[str, bytes] = field(default_factory=dict)
    environs: dict[str, dict[str, str]] = field(default_factory=dict)
    heartbeat: Any = None  # the first HEARTBEAT the keyed GCS got through the bridge
    heartbeat_signed: bool = False
    param_value: float | None = None
    param_signed: bool = False
    stranger_answered: bool = False
    done: bool = False
    gcs: Any = None  # the GCS with the key (a mavutil connection), from tick -1 to 50


def _attack(state: _Attack, tick: int, handles: SwarmHandles) -> None:
    """At tick −1: every child's command line and environment. From tick 0, a keyed GCS
    reads what the bridge forwards until a HEARTBEAT has come; then, from tick 50 (the clock
    waits for this hook), it reads a parameter through the bridge; an unsigned
    GCS, an outside UDP client and forged ``mavlink/up`` frames try to command the swarm,
    until each has been refused where it should be."""
    if tick == -1:
        for name, child in handles.children.items():
            state.cmdlines[name] = _cmdline(child.pid)
            state.environs[name] = _environ(child.pid)
        # the GCS listens from the start (the bridge sends the vehicles' frames here)
        state.gcs = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{state.gcs_port}", source_system=255
        )
        state.gcs.setup_signing(state.key, sign_outgoing=True)
        return
    if state.done:
        return
    gcs = state.gcs
    if state.heartbeat is None:
        # Read what the bridge forwarded so far, the clock flying on meanwhile (a socket
        # left unread while the bridge forwards every vehicle's frames can overflow); from
        # tick 100 on, hold the clock and wait, however far behind a loaded bridge is.
        late = tick >= 100
        state.heartbeat = gcs.recv_match(
            type="HEARTBEAT", blocking=late, timeout=WAIT_S if late else None
        )
        assert state.heartbeat is not None or not late, "no HEARTBEAT through the bridge"
    if state.heartbeat is None or tick < 50:
        return
    children = handles.children
    try:
        state.heartbeat_signed = bool(state.heartbeat._signed)
        (bridge,) = gcs.clients  # the bridge's socket: the vehicle frames came from it
        while gcs.recv_match(blocking=True, timeout=0.5) is not None:
            pass  # what came before (the clock waits for us: no more ticks, no streams)
        gcs.mav.param_request_read_send(2, 1, b"AF_MASS_KG", -1)
        value = gcs.recv_match(
            type="PARAM_VALUE", blocking=True, timeout=WAIT_S,
            condition="PARAM_VALUE.param_id=='AF_MASS_KG' and PARAM_VALUE.get_srcSystem()==2",
        )  # fmt: skip
        assert value is not None and value.get_srcSystem() == 2, "no PARAM_VALUE of vehicle 2"
        state.param_value, state.param_signed = float(value.param_value), bool(value._signed)

        # 1. an unsigned GCS at the bridge: dropped and counted there (the station says so)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind(("127.0.0.1", 0))
        stranger.settimeout(0.1)
        codec = _unsigned(251)
        for msg in (
            codec.command_long_encode(2, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0),
            codec.param_request_read_encode(2, 1, b"AF_MASS_KG", -1),
        ):
            stranger.sendto(pack_next(codec, msg), bridge)
        ground = children["ground"]
        until(lambda: "GCS bridge: dropped" in ground.tail(50), "the bridge refusing")
        try:
            state.stranger_answered = bool(stranger.recv(4096))
        except TimeoutError:
            state.stranger_answered = False
        stranger.close()

        # 2. an outside client straight at vehicle 2: unsigned setpoints and commands
        vehicle_2 = ("127.0.0.1", handles.port_base + 2)
        outside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        codec = _unsigned(2, 191)  # even as vehicle 2's own companion computer
        bank = [0.866, 0.5, 0.0, 0.0]  # 60° of roll, full thrust
        for i in range(50):
            outside.sendto(
                pack_next(codec, codec.set_attitude_target_encode(1000 + i, 2, 1, 7, bank, 0, 0, 0, 1.0)),
                vehicle_2,
            )  # fmt: skip
        outside.sendto(pack_next(codec, codec.command_long_encode(2, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)), vehicle_2)  # fmt: skip
        outside.close()
        vehicle_log = children["vehicle-2"]
        until(lambda: "rejected unsigned" in vehicle_log.tail(50), "vehicle 2 refusing")

        # 3. forged frames on the bus for vehicle 3: dropped by its agent, the edge
        wrong = new_codec(255, 190, signing_key=bytes(32), signing_unix_s=time.time())
        codec = _unsigned(255)
        up = vehicle_key(handles.swarm, 3, "mavlink/up")
        for sender in (codec, codec, wrong):
            frame = pack_next(sender, sender.command_long_encode(3, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0))
            handles.session.put(up, frame)
        agent_log = children["agent-3"]
        until(
            lambda: "signed or replayed frames from mavlink/up" in agent_log.tail(50),
            "agent 3 refusing",
        )
        state.done = True
    finally:
        gcs.close()


def _record_bytes(path: Path) -> bytes:
    """Every record of an MCAP file, decompressed: message data, schemas, channels'
    metadata, metadata and attachments."""
    parts: list[bytes] = []
    with path.open("rb") as file:
        for record in StreamReader(file, skip_magic=False).records:
            for name in ("data", "name", "topic", "metadata", "encoding"):
                value = getattr(record, name, None)
                if isinstance(value, (bytes, bytearray, memoryview)):
                    parts.append(bytes(value))
                elif value is not None:
                    parts.append(json.dumps(value, default=str).encode())
    return b"\n".join(parts)


def _frames(path: Path, sysid: int, kind: str) -> list[tuple[mavlink.MAVLink_message, bool]]:
    """The logged MAVLink messages of a vehicle's ``kind`` channel, each with whether its
    frame was signed (read without the key: the log is not the place to check them)."""
    codec = mavlink.MAVLink(None)
    codec.robust_parsing = True
    out = []
    for msg in read_messages(path):
        parsed = parse_key(msg.topic)
        if parsed is not None and parsed.sysid == sysid and parsed.kind == kind:
            for m in codec.parse_buffer(msg.data) or []:
                if m.get_type() != "BAD_DATA":
                    out.append((m, frame_signed(bytes(m.get_msgbuf()))))
    return out


def _last_status(path: Path, sysid: int) -> dict:
    statuses = [
        json.loads(m.data)
        for m in read_messages(path)
        if (p := parse_key(m.topic)) is not None and p.sysid == sysid and p.kind == "status"
    ]
    return statuses[-1]


@pytest.fixture(scope="module")
def signed_and_unsigned(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, Path, _Attack, object]:
    use_mavlink2()  # (before the function-scoped fixture: this one comes first)
    tmp = tmp_path_factory.mktemp("signing")
    scenario = load_scenario("paper-fig3").replace(duration_s=3.0)
    state = _Attack(key=secrets.token_bytes(32), gcs_port=free_udp_port())
    signed = tmp / "signed.mcap"
    result = run_swarm(
        scenario, signed,
        SwarmOptions(scenario_ref="paper-fig3", signing_key=state.key, vehicles_per_process=1,
                     gcs=(f"udp:127.0.0.1:{state.gcs_port}",)),
        hook=lambda tick, handles: _attack(state, tick, handles),
    )  # fmt: skip
    if state.gcs is not None:
        state.gcs.close()  # (closed already, unless the run ended before tick 50)
    unsigned = tmp / "unsigned.mcap"
    reference = run_swarm(scenario, unsigned, SwarmOptions(scenario_ref="paper-fig3"))
    for run in (result, reference):
        if run.process_logs is not None:
            shutil.rmtree(run.process_logs, ignore_errors=True)
    assert reference.clean, (reference.failed, reference.tails)
    return signed, unsigned, state, result


@pytest.mark.slow
def test_a_signed_swarm_logs_what_the_unsigned_one_logs(signed_and_unsigned) -> None:
    signed, unsigned, state, result = signed_and_unsigned
    assert state.done and result.clean, (result.failed, result.tails, result.lost)
    a, b = state_control_payloads(signed), state_control_payloads(unsigned)
    assert sorted(a) == sorted((i, kind) for i in (1, 2, 3) for kind in ("state", "control"))
    for channel in a:
        assert len(a[channel]) == (151 if channel[1] == "state" else 150)
        assert a[channel] == b[channel], channel
    # and it was signed: every frame the vehicles sent, and their agents' frames
    for sysid in (1, 2, 3):
        down, up = _frames(signed, sysid, "mavlink/down"), _frames(signed, sysid, "mavlink/up")
        assert down and all(was_signed for _, was_signed in down)
        agents = [s for m, s in up if m.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER]
        assert agents and all(agents)
        assert not any(s for _, s in _frames(unsigned, sysid, "mavlink/down"))


@pytest.mark.slow
def test_outside_frames_are_refused_and_counted_and_change_nothing(signed_and_unsigned) -> None:
    signed, _, state, _ = signed_and_unsigned
    # a GCS with the key read vehicle 2's parameter through the bridge, signed both ways
    assert state.heartbeat_signed and state.param_signed
    assert state.param_value == pytest.approx(load_scenario("paper-fig3").airframe.mass_kg)
    assert not state.stranger_answered  # the unsigned GCS was not learned as a peer
    # vehicle 2 counted the outside client's 51 frames as bad signatures (SYS_STATUS)
    statuses = [m for m, _ in _frames(signed, 2, "mavlink/down") if m.get_type() == "SYS_STATUS"]
    assert statuses[-1].errors_count1 >= 51
    for sysid in (2, 3):  # nobody disarmed them, nor took them out of OFFBOARD
        heartbeat = [m for m, _ in _frames(signed, sysid, "mavlink/down") if m.get_type() == "HEARTBEAT"][-1]  # fmt: skip
        assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert heartbeat.custom_mode == CUSTOM_MODE[Mode.OFFBOARD]
    # agent 3 dropped the three forged mavlink/up frames at the edge, and says so
    assert _last_status(signed, 3)["bad_input"].get("mavlink/up") == 3
    assert "mavlink/up" not in _last_status(signed, 2)["bad_input"]  # the GCS's was signed


@pytest.mark.slow
def test_the_key_is_on_no_command_line_and_not_in_the_log(signed_and_unsigned) -> None:
    signed, _, state, _ = signed_and_unsigned
    forms = _key_forms(state.key)
    assert set(state.cmdlines) == {"recorder", "vehicle-1", "vehicle-2", "vehicle-3",
                                   "agent-1", "agent-2", "agent-3", "ground"}  # fmt: skip
    for name, line in state.cmdlines.items():
        assert line and not any(form in line for form in forms), name
    for name, environ in state.environs.items():  # how it was given: the environment
        expected = "" if name == "recorder" else state.key.hex()
        assert environ.get(SIGNING_KEY_ENV) == expected, name
    raw, records = signed.read_bytes(), _record_bytes(signed)
    assert b"vehicle/1/state" in records  # (the records were read)
    for form in forms:
        assert form not in raw and form not in records


# --- the whole signed run, as a user starts it -------------------------------------------


@pytest.mark.slow
@pytest.mark.long
@pytest.mark.timeout(300)
def test_a_signed_paper_fig3_run_meets_its_criteria(tmp_path: Path) -> None:
    key = secrets.token_bytes(32)
    key_file = tmp_path / "swarm.key"
    key_file.write_text(key.hex() + "\n")
    key_file.chmod(0o600)
    log = tmp_path / "signed.mcap"
    env = dict(os.environ, **{SIGNING_KEY_ENV: ""})
    done = subprocess.run(
        [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--signing-key", str(key_file),
         "--log", str(log), "--json", "--quiet"],
        capture_output=True, text=True, timeout=280, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["lost"] == [] and summary["problems"] == []
    report = compute_report(load_run(log))
    final = report["final"]
    for speed in final["speed_mps"].values():
        assert speed == pytest.approx(160.0, abs=0.5)
    assert final["pair_distance_m"]["1-2"] == pytest.approx(100.0, abs=1.0)
    assert final["pair_distance_m"]["1-3"] == pytest.approx(100.0, abs=1.0)
    assert final["pair_distance_m"]["2-3"] == pytest.approx(200.0, abs=1.0)
    assert final["shape_error_m"] < 1.0
    triangle, line = report["reconfigurations"]
    assert triangle["t_s"] + triangle["settle_time_s"] < line["t_s"]
    assert report["min_separation_m"] > 20.0
    assert report["deadline_misses"] == 0
    down = _frames(log, 1, "mavlink/down")
    assert down and all(was_signed for _, was_signed in down)  # it was signed
    assert all(form not in log.read_bytes() for form in _key_forms(key))
