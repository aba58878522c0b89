"""The vehicle process over real UDP, with pymavlink's mavutil as the outside client."""

from __future__ import annotations

import contextlib
import itertools
import math
import random
import re
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from maths_helpers import fit_slope
from oracles.dynamics import G
from oracles.inversion import bank_and_aoa, lift_from_aoa
from pymavlink.dialects.v20 import common as mavlink
from vehicle_helpers import (
    REPO,
    Client,
    ack_for,
    bank_setpoint,
    connect,
    free_port_base,
    mangled_datagram,
    running_vehicle,
    state_from_position,
    wait_for,
)

from uavlink.core.airframe import load_airframe
from uavlink.mavlink.wire import MAX_COALESCED_BYTES, split_frames
from uavlink.process.ports import free_udp_port

pytestmark = pytest.mark.timeout(120)

CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
OFFBOARD = 6 << 16
CRUISE = 3 << 16
KEY_HEX = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"


def send_setpoint(conn, q, thrust) -> None:  # type: ignore[no-untyped-def]
    conn.mav.set_attitude_target_send(0, 1, 1, 7, q, 0.0, 0.0, 0.0, thrust)


def set_mode(conn, custom: int) -> int | None:  # type: ignore[no-untyped-def]
    conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, CUSTOM, custom, 0, 0, 0, 0, 0)
    ack = ack_for(conn, mavlink.MAV_CMD_DO_SET_MODE)
    return None if ack is None else ack.result


@pytest.mark.parametrize(
    "args",
    [
        ["--sysid", "0"],
        ["--sysid", "1", "--init", "1,2,3"],
        ["--sysid", "1", "--signing-key", "abcd"],
        ["--sysid", "1", "--listen", "nowhere"],
        ["--sysid", "1", "--airframe", "zeppelin"],
        ["--sysid", "1", "--speed", "-3"],
        ["--sysid", "1", "--home", "95,0,0"],
        ["--sysid", "1-3", "--init", "0,0,3000,120,0,0"],  # one state for three vehicles
        ["--sysid", "1-3", "--listen", "udp:127.0.0.1:0"],
        ["--sysid", "3-1"],
        ["--sysid", "1,2,2"],
        ["--sysid", "1-300"],
        ["--sysid", "1", "--seed", "4"],  # a seed without a scenario
    ],
)
def test_bad_arguments_give_one_line_and_status_2(args: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "uavlink", "vehicle", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "error" in lines[0]


def test_one_process_of_three_vehicles_is_three_mavlink_endpoints() -> None:
    """``--sysid 1-3``: each vehicle on its own port with its own system id and parameters;
    a PARAM_SET reaches only the vehicle it was sent to."""
    base = free_port_base(3)
    with running_vehicle("--sysid", "1-3", "--port-base", str(base), "--speed", "2"):
        conns = {i: connect(base + i) for i in (1, 2, 3)}
        try:
            for i, conn in conns.items():
                hb = wait_for(conn, "HEARTBEAT", condition=lambda m, i=i: m.get_srcSystem() == i)
                assert hb is not None and hb.custom_mode == CRUISE, i
            two = conns[2]
            two.mav.param_set_send(2, 1, b"SP_TIMEOUT_S", 4.5, mavlink.MAV_PARAM_TYPE_REAL32)
            echo = wait_for(two, "PARAM_VALUE", condition=lambda m: m.param_id == "SP_TIMEOUT_S")
            assert echo is not None and echo.param_value == pytest.approx(4.5)
            for i, conn in conns.items():
                conn.mav.param_request_read_send(i, 1, b"SP_TIMEOUT_S", -1)
                value = wait_for(
                    conn, "PARAM_VALUE", condition=lambda m: m.param_id == "SP_TIMEOUT_S"
                )
                assert value is not None and value.get_srcSystem() == i
                assert (value.param_value == pytest.approx(4.5)) == (i == 2), i
        finally:
            for conn in conns.values():
                conn.close()


@pytest.fixture(scope="module")
def vehicle_port():  # type: ignore[no-untyped-def]
    port = free_udp_port()
    with running_vehicle("--sysid", "1", "--listen", f"udp:127.0.0.1:{port}", "--speed", "2"):
        yield port


def test_heartbeat_params_and_commands(vehicle_port: int) -> None:
    conn = connect(vehicle_port)
    hb = wait_for(conn, "HEARTBEAT")
    assert hb.type == mavlink.MAV_TYPE_FIXED_WING
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == CRUISE
    assert hb.get_srcSystem() == 1

    # Full parameter list with a correct count and every index once.
    conn.mav.param_request_list_send(1, 1)
    values: dict[int, mavlink.MAVLink_param_value_message] = {}
    count = None
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and (count is None or len(values) < count):
        msg = wait_for(conn, "PARAM_VALUE", 2.0)
        if msg is None:
            break
        count = msg.param_count
        values[msg.param_index] = msg
    assert count is not None
    assert count >= 25
    assert sorted(values) == list(range(count))
    by_id = {m.param_id: m.param_value for m in values.values()}
    assert by_id["AF_MASS_KG"] == 500.0
    assert by_id["AF_THRUST_MAX_N"] == 5000.0

    # REQUEST_MESSAGE AUTOPILOT_VERSION; unknown command -> UNSUPPORTED.
    conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    assert ack_for(conn, mavlink.MAV_CMD_REQUEST_MESSAGE).result == mavlink.MAV_RESULT_ACCEPTED
    assert wait_for(conn, "AUTOPILOT_VERSION") is not None
    conn.mav.command_long_send(1, 1, 42424, 0, 0, 0, 0, 0, 0, 0, 0)
    assert ack_for(conn, 42424).result == mavlink.MAV_RESULT_UNSUPPORTED

    # Arm / disarm / mode ACKs.
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    conn.mav.command_long_send(1, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0)
    assert ack_for(conn, arm).result == mavlink.MAV_RESULT_ACCEPTED
    assert wait_for(
        conn, "HEARTBEAT", 5, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    )
    conn.mav.command_long_send(1, 1, arm, 0, 1, 0, 0, 0, 0, 0, 0)
    assert ack_for(conn, arm).result == mavlink.MAV_RESULT_ACCEPTED
    assert set_mode(conn, OFFBOARD) == mavlink.MAV_RESULT_DENIED  # no setpoint yet
    assert set_mode(conn, CRUISE) == mavlink.MAV_RESULT_ACCEPTED
    assert set_mode(conn, 5 << 16) == mavlink.MAV_RESULT_DENIED  # ACRO: not a mode we fly

    # Empty mission.
    conn.mav.mission_request_list_send(1, 1)
    assert wait_for(conn, "MISSION_COUNT").count == 0
    conn.close()


def test_vehicle_frames_carry_incrementing_sequence_numbers(vehicle_port: int) -> None:
    conn = connect(vehicle_port)
    try:  # a buffer for ~20 s of telemetry: a slow reader here is no loss on the wire
        conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        conn.mav_loss, conn.mav_count, conn.last_seq = 0, 0, {}
        deadline = time.monotonic() + 30
        while conn.mav_count < 600 and time.monotonic() < deadline:
            conn.recv_match(blocking=True, timeout=1.0)
        assert conn.mav_count >= 600  # past two wraps of the 8-bit sequence
        assert conn.mav_loss == 0  # pymavlink's own count of jumps in seq
    finally:
        conn.close()


def test_a_ticks_frames_share_a_datagram(vehicle_port: int) -> None:
    """docs/vehicle.md "Datagrams": what the vehicle sends at once comes in as few
    datagrams as fit 1,472 bytes, each a whole sequence of frames, none lost (the seq
    numbers run on across datagrams)."""
    client = Client()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # (a slow reader loses none)
    sock.settimeout(0.5)
    try:
        datagrams: list[bytes] = []
        deadline = time.monotonic() + 60
        while len(datagrams) < 100 and time.monotonic() < deadline:
            if not datagrams:  # a heartbeat until the vehicle (still starting?) answers
                sock.sendto(client.pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)),
                            ("127.0.0.1", vehicle_port))  # fmt: skip
            with contextlib.suppress(TimeoutError):
                datagrams.append(sock.recvfrom(65535)[0])
    finally:
        sock.close()
    frames = [split_frames(d) for d in datagrams]
    assert len(datagrams) == 100 and all(f for f in frames), frames
    assert all(len(d) <= MAX_COALESCED_BYTES for d in datagrams)
    assert max(len(f or []) for f in frames) >= 2  # a tick's telemetry together
    seqs = [frame[4] for f in frames for frame in f or []]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    kinds = {m.get_type() for m in client.decode([fr for f in frames for fr in f or []])}
    assert {"LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT"} <= kinds


def test_param_set_echo_and_effect(vehicle_port: int) -> None:
    """Doubling C_D0 makes the CRUISE autopilot hold speed with more thrust (VFR_HUD throttle)."""
    conn = connect(vehicle_port)
    before = wait_for(conn, "VFR_HUD").throttle
    conn.mav.param_set_send(1, 1, b"AF_CD0", 0.05, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = wait_for(conn, "PARAM_VALUE", 5, lambda m: m.param_id == "AF_CD0")
    assert echo.param_value == pytest.approx(0.05)
    after = wait_for(conn, "VFR_HUD", 5, lambda m: m.throttle > before + 5)
    assert after is not None, f"throttle stayed at {before}%"
    conn.mav.param_set_send(1, 1, b"AF_CD0", 0.025, mavlink.MAV_PARAM_TYPE_REAL32)
    assert wait_for(
        conn, "PARAM_VALUE", 5, lambda m: m.param_id == "AF_CD0"
    ).param_value == pytest.approx(0.025)
    conn.close()


def test_set_message_interval_changes_rate(vehicle_port: int) -> None:
    conn = connect(vehicle_port)

    def period_ms(n: int = 12) -> float:
        times: list[int] = []
        while len(times) < n:
            msg = wait_for(conn, "LOCAL_POSITION_NED", 5)
            assert msg is not None
            times.append(msg.time_boot_ms)
        return float(np.median(np.diff(times)))

    interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    conn.mav.command_long_send(
        1, 1, interval, 0, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 200_000, 0, 0, 0, 0, 0
    )
    assert ack_for(conn, interval).result == mavlink.MAV_RESULT_ACCEPTED
    wait_for(conn, "LOCAL_POSITION_NED")
    assert period_ms(6) == 200
    conn.mav.command_long_send(
        1, 1, interval, 0, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 40_000, 0, 0, 0, 0, 0
    )
    assert ack_for(conn, interval).result == mavlink.MAV_RESULT_ACCEPTED
    wait_for(conn, "LOCAL_POSITION_NED")
    assert period_ms() == 40
    conn.mav.command_long_send(
        1, 1, interval, 0, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0, 0, 0, 0, 0, 0
    )
    assert ack_for(conn, interval).result == mavlink.MAV_RESULT_ACCEPTED
    conn.close()


def test_offboard_turn_thrust_and_failsafe() -> None:
    """A 30° bank gives the turn rate of Eq. 5 (χ̇ = L sin φ / (m V cos γ)) evaluated from
    telemetry, and the coordinated-turn rate g tan φ / V; full thrust accelerates; silence
    falls back to CRUISE."""
    airframe = load_airframe()
    port = free_udp_port()
    with (
        running_vehicle("--sysid", "1", "--listen", f"udp:127.0.0.1:{port}", "--speed", "2"),
        contextlib.closing(connect(port)) as conn,  # (closed if an assertion fails, too)
    ):
        interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        for msg_id in (
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
        ):
            conn.mav.command_long_send(1, 1, interval, 0, msg_id, 50_000, 0, 0, 0, 0, 0)
            ack_for(conn, interval)
        bank = math.radians(30)
        state = state_from_position(wait_for(conn, "LOCAL_POSITION_NED"))
        send_setpoint(conn, *bank_setpoint(state, bank))
        assert set_mode(conn, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED

        samples: list[tuple[float, list[float]]] = []
        predicted: list[float] = []
        t_start = None
        while True:
            msg = wait_for(conn, ["LOCAL_POSITION_NED", "ATTITUDE_TARGET"], 5)
            assert msg is not None
            if msg.get_type() == "LOCAL_POSITION_NED":
                state = state_from_position(msg)
                send_setpoint(
                    conn, *bank_setpoint(state, bank)
                )  # re-aimed each sample, as an agent does
                t = msg.time_boot_ms / 1000.0
                t_start = t if t_start is None else t_start
                if t - t_start > 1.0:  # past the roll-in
                    samples.append((t, state))
                if t - t_start > 7.0:
                    break
            elif samples:
                s = np.array([samples[-1][1]])
                phi, alpha = bank_and_aoa(np.array([msg.q]), s[:, 4], s[:, 5])
                lift = lift_from_aoa(alpha, s[:, 2], s[:, 3], airframe)
                eq5 = lift * np.sin(phi) / (airframe.mass_kg * s[:, 3] * np.cos(s[:, 5]))  # Eq. 5
                predicted.append(float(eq5[0]))
        times = np.array([t for t, _ in samples])
        chi = np.unwrap([s[4] for _, s in samples])
        measured = float(np.polyfit(times, chi, 1)[0])
        speed = float(np.mean([s[3] for _, s in samples]))
        coordinated = G * math.tan(bank) / speed
        print(
            f"turn rate: measured {measured:.5f} rad/s, Eq. 5 {np.mean(predicted):.5f},"
            f" g tanφ/V {coordinated:.5f}"
        )
        assert measured > 0  # positive bank turns right (χ grows)
        assert measured == pytest.approx(np.mean(predicted), rel=0.02)
        # The level turn's rate holds less tightly: this client re-aims its setpoint at the
        # wall clock's pace from the newest sample, and the vehicle reads the attitude
        # against its wind axes when the setpoint arrives; on a loaded machine the sample is
        # older by then, so the lift flown is a little off m g / cos φ (3.1 % seen with a
        # third of the CPU taken by the host). Eq. 5 above is the physics, from what flew.
        assert measured == pytest.approx(coordinated, rel=0.06)
        assert abs(samples[-1][1][5]) < math.radians(1)  # lift balances weight: level turn

        # Full thrust, wings level: accelerates.
        v0 = samples[-1][1][3]
        t0 = samples[-1][0]
        while True:
            msg = wait_for(conn, "LOCAL_POSITION_NED", 5)
            state = state_from_position(msg)
            send_setpoint(conn, bank_setpoint(state, 0.0)[0], 1.0)
            if msg.time_boot_ms / 1000.0 - t0 > 3.0:
                break
        assert state[3] > v0 + 10.0, (v0, state[3])

        # Silence: back to CRUISE after the setpoint timeout, with a STATUSTEXT.
        text = wait_for(conn, "STATUSTEXT", 10, lambda m: "setpoint" in m.text)
        assert text is not None
        assert wait_for(conn, "HEARTBEAT", 5, lambda m: m.custom_mode == CRUISE) is not None


def test_three_vehicles_and_two_clients() -> None:
    base = free_port_base(3)
    procs = [
        running_vehicle("--sysid", str(i), "--port-base", str(base), "--speed", "1")
        for i in (1, 2, 3)
    ]
    for p in procs:
        p.__enter__()
    try:
        conns = {i: connect(base + i) for i in (1, 2, 3)}
        for i, conn in conns.items():
            for _ in range(20):
                msg = wait_for(conn, ["HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED"], 5)
                assert msg.get_srcSystem() == i
        # A second client (a GCS next to the agent) on vehicle 1: both are served.
        gcs = connect(base + 1, sysid=254)
        conns[1].mav.param_set_send(1, 1, b"SP_TIMEOUT_S", 2.5, mavlink.MAV_PARAM_TYPE_REAL32)
        for c in (conns[1], gcs):
            echo = wait_for(c, "PARAM_VALUE", 5, lambda m: m.param_id == "SP_TIMEOUT_S")
            assert echo.param_value == pytest.approx(2.5)
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
        ack = ack_for(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE)
        assert ack.target_system == 254
        for c in (*conns.values(), gcs):
            c.close()
    finally:
        for p in procs:
            p.__exit__(None, None, None)


def _hostile_datagram(rng: random.Random, client: Client, valid: bytes) -> bytes:
    """Broken bytes (half the time), or well-formed frames a vehicle must refuse."""
    kind = rng.randrange(8)
    if kind < 4:
        return mangled_datagram(rng, valid)
    if kind == 4:
        nan = rng.choice([math.nan, math.inf, -math.inf])
        return client.pack(
            mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, [nan, 0, 0, 0], 0, 0, 0, 0.5)
        )
    if kind == 5:
        return client.pack(
            mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, [3.0, 1, 0, 0], 0, 0, 0, 0.5)
        )
    if kind == 6:
        return client.pack(
            mavlink.MAVLink_command_long_message(9, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
        )  # wrong target
    return client.pack(
        mavlink.MAVLink_command_long_message(1, 1, 511, 0, math.nan, math.nan, 0, 0, 0, 0, 0)
    )


def test_hostile_input() -> None:
    """>= 10,000 bad datagrams interleaved with valid setpoints: the vehicle keeps streaming
    at rate, counts the errors and still flies the valid setpoints."""
    rng = random.Random(7)
    port = free_udp_port()
    args = ("--sysid", "1", "--listen", f"udp:127.0.0.1:{port}", "--setpoint-timeout", "5")
    with running_vehicle(*args) as vehicle:
        conn = connect(port)
        bank = math.radians(20)
        state = state_from_position(wait_for(conn, "LOCAL_POSITION_NED"))
        send_setpoint(conn, *bank_setpoint(state, bank))
        assert set_mode(conn, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
        attacker = Client(sysid=66)
        q, thrust = bank_setpoint(state, bank)
        valid = attacker.pack(
            mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 7, q, 0, 0, 0, thrust)
        )
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        attitude_times: list[int] = []
        sent = 0
        while sent < 10_500:
            for _ in range(50):
                sock.sendto(_hostile_datagram(rng, attacker, valid), ("127.0.0.1", port))
                sent += 1
            time.sleep(0.01)
            while (msg := conn.recv_match(blocking=False)) is not None:
                if msg.get_type() == "LOCAL_POSITION_NED":
                    send_setpoint(conn, *bank_setpoint(state_from_position(msg), bank))
                elif msg.get_type() == "ATTITUDE":
                    attitude_times.append(msg.time_boot_ms)
        sock.close()
        status = wait_for(conn, "SYS_STATUS", 5)
        att = wait_for(conn, "ATTITUDE", 5)
        hb = wait_for(conn, "HEARTBEAT", 5)
        print(
            f"hostile: sent {sent}, errors_comm {status.errors_comm},"
            f" drop_rate {status.drop_rate_comm} c%, "
            f"bad fields {status.errors_count2}, wrong target {status.errors_count3}"
        )
        assert vehicle.proc.poll() is None
        assert status.errors_comm > 5000
        assert status.drop_rate_comm > 1000
        span_s = (attitude_times[-1] - attitude_times[0]) / 1000.0
        rate = (len(attitude_times) - 1) / span_s
        assert rate == pytest.approx(10.0, rel=0.2)  # ATTITUDE kept its 10 Hz
        assert hb.custom_mode == OFFBOARD
        assert att.roll == pytest.approx(bank, abs=math.radians(2))
        conn.close()


def test_signing() -> None:
    port = free_udp_port()
    key = bytes.fromhex(KEY_HEX)
    with running_vehicle(
        "--sysid", "1", "--listen", f"udp:127.0.0.1:{port}", "--signing-key", KEY_HEX
    ):
        signed = connect(port, key=key)
        msg = wait_for(signed, "ATTITUDE")
        assert msg._signed  # outgoing frames are signed

        from pymavlink import mavutil

        unsigned = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250)
        wrong = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=251)
        wrong.setup_signing(bytes(32), sign_outgoing=True)
        arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        for bad in (unsigned, wrong):
            bad.mav.command_long_send(1, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0)
            bad.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)
        time.sleep(0.5)
        status = wait_for(signed, "SYS_STATUS", 5, lambda m: m.errors_count1 >= 4)
        assert status is not None  # 2 unsigned + 2 wrongly signed frames rejected
        hb = wait_for(signed, "HEARTBEAT")
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # the disarm was not obeyed
        assert (
            set_mode(signed, OFFBOARD) == mavlink.MAV_RESULT_DENIED
        )  # their setpoint did not count

        state = state_from_position(wait_for(signed, "LOCAL_POSITION_NED"))
        send_setpoint(signed, *bank_setpoint(state, math.radians(15)))
        assert set_mode(signed, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
        signed.mav.command_long_send(1, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0)
        assert ack_for(signed, arm).result == mavlink.MAV_RESULT_ACCEPTED
        for c in (signed, unsigned, wrong):
            c.close()


def _reported_overruns(stderr: str) -> int:
    """The clock overruns a vehicle reported in its exit line (``N clock overruns``)."""
    found = re.search(r"(\d+) clock overruns", stderr)
    assert found is not None, stderr[-2000:]
    return int(found.group(1))


@pytest.mark.slow
def test_pacing_1x_and_20x() -> None:
    """Simulation time (ATTITUDE.time_boot_ms) against this test's wall clock over 30 s:
    --speed 1 tracks the wall clock within 1 % throughout, --speed 20 runs 20 times faster
    (both vehicles run at once, so the test takes ~35 s).

    A vehicle never runs faster than asked. It can run slower only when the machine does not
    give it the CPU for 20× (seen at 19.1× under a load of 8 on two cores), and then it must
    say so: its clock re-anchors each time it falls more than 1 s of simulation time behind
    and counts it as an overrun, which it reports on exit."""

    speeds = (1.0, 20.0)
    ports = [free_udp_port() for _ in speeds]
    vehicles = [
        running_vehicle(
            *("--sysid", "1", "--listen", f"udp:127.0.0.1:{port}", "--speed", f"{speed:g}"),
            *("--peer-timeout", "60"),
        )
        for port, speed in zip(ports, speeds, strict=True)
    ]
    processes = [v.__enter__() for v in vehicles]
    try:
        conns = [connect(port) for port in ports]
        samples: list[list[tuple[float, float]]] = [[] for _ in speeds]
        t0 = time.monotonic()
        next_hb = t0
        while (now := time.monotonic()) < t0 + 31.0:
            if now >= next_hb:
                for conn in conns:
                    conn.mav.heartbeat_send(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                    )
                next_hb += 1.0
            for conn, out in zip(conns, samples, strict=True):
                while (msg := conn.recv_match(type="ATTITUDE", blocking=False)) is not None:
                    if now >= t0 + 1.0:  # first drain what queued up while connecting
                        out.append((time.monotonic(), msg.time_boot_ms / 1000.0))
            time.sleep(0.002)
        for conn in conns:
            conn.close()
    finally:
        for v in vehicles:
            v.__exit__(None, None, None)
    overruns = [_reported_overruns(p.final_stderr) for p in processes]
    for speed, out, late in zip(speeds, samples, overruns, strict=True):
        (w0, s0), (w1, s1) = out[0], out[-1]
        wall = w1 - w0
        factor = (s1 - s0) / wall
        slope = fit_slope(out)
        print(f"speed {speed:g}: {s1 - s0:.3f} s simulated in {wall:.3f} s, factor {factor:.4f}")
        assert wall > 29.5
        assert len(out) > 10 * 29 * min(speed, 5.0)  # ATTITUDE at 10 Hz (of simulation time)
        assert factor < speed * 1.01 and slope < speed * 1.01  # never faster than asked
        if late == 0:  # it kept up all along: the pace is the one asked for
            assert factor == pytest.approx(speed, rel=0.01)
            assert slope == pytest.approx(speed, rel=0.01)
        else:  # it fell behind (a loaded machine) and said so
            print(f"speed {speed:g}: {late} clock overruns reported")
        if speed == 1.0:
            # Tracking all along, not only on average: how far each sample is read behind the
            # earliest-read one (wall minus simulation time, less its minimum) stays within
            # 1 % + 50 ms (the 20 ms tick, the 10 Hz stream phase, delivery) for 95 % of the
            # samples. A vehicle that stalled for a second and caught up would fail this; one
            # short starvation of this test's own reader on a loaded machine (a few samples
            # read 0.4 s late was seen) does not.
            lag = sorted((w - s) - min(w2 - s2 for w2, s2 in out) - 0.01 * (w - w0) for w, s in out)
            p95 = lag[int(0.95 * (len(lag) - 1))]
            assert p95 < 0.05, f"simulation time strayed {p95:.3f} s beyond 1 % (95th pct)"
