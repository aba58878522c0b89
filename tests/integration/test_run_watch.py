"""Watching a running ``uavlink run``: with ``--gcs`` a ground station (pymavlink, as
MAVProxy listens: ``udpin``) sees every vehicle on one port, and a PARAM_SET it sends
reaches the vehicle it names and no other; ``--monitor`` puts the ground station's live
table on the terminal (a real pseudo-terminal here); the run says where its swarm is."""

from __future__ import annotations

import json
import os
import pty
import re
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from foxglove_client import check_served, first_messages
from log_helpers import state_control_payloads
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from uavlink.process.ports import free_tcp_port, free_udp_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def test_a_gcs_on_the_run_port_sees_every_vehicle_and_sets_a_parameter_on_one(
    tmp_path: Path,
) -> None:
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    run = subprocess.Popen(  # paced (10 s or more): the echo comes back before the end
        [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--duration", "30", "--quiet",
         "--speed", "3", "--log", str(tmp_path / "run.mcap"), "--gcs", f"udp:127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    heartbeats: set[int] = set()
    echoes: list[tuple[int, float]] = []  # (system, AF_MASS_KG) of every PARAM_VALUE
    sent = False
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and run.poll() is None:
            msg = gcs.recv_match(blocking=True, timeout=0.5)
            if msg is None:
                continue
            source = msg.get_srcSystem()
            if msg.get_type() == "HEARTBEAT":
                heartbeats.add(source)
                gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            elif msg.get_type() == "PARAM_VALUE" and msg.param_id == "AF_MASS_KG":
                echoes.append((source, msg.param_value))
            if not sent and {1, 2, 3} <= heartbeats:
                gcs.mav.param_set_send(2, 1, b"AF_MASS_KG", 523.0, mavlink.MAV_PARAM_TYPE_REAL32)
                sent = True
            if any(v == pytest.approx(523.0) for _, v in echoes):
                break
        stdout, stderr = run.communicate(timeout=120.0)
    finally:
        with run:  # (closes its pipes)
            if run.poll() is None:
                run.kill()
        gcs.close()
    assert run.returncode == 0, stderr
    assert {1, 2, 3} <= heartbeats
    assert [s for s, v in echoes if v == pytest.approx(523.0)] == [2]  # vehicle 2 only
    assert re.search(r"^swarm paper-fig3 on router tcp/127\.0\.0\.1:\d+$", stderr, re.M)
    assert "log:" in stdout


def test_watchers_see_the_run_and_change_nothing_it_logs(tmp_path: Path) -> None:
    """One run watched three ways at once: an unchanged MAVProxy (non-interactive) on its
    ``--gcs`` port from before the start, which detects vehicles 1, 2 and 3 (asking for
    streams and parameters meanwhile); a WebSocket client on its ``--foxglove`` server,
    which decodes live state, transforms and scene; ``uavlink ground --watch`` from another
    terminal, joined to the swarm and router the run prints, which sees the vehicles and
    agents and the commands the run's station holds, and ends with the run. The run then
    logs the same states and controls as one that nobody watched."""
    mavproxy = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
    if mavproxy is None:
        pytest.skip("MAVProxy is not installed (pip install MAVProxy)")
    gcs_port, foxglove_port = free_udp_port(), free_tcp_port()
    state_dir = tmp_path / "mavproxy"
    state_dir.mkdir()
    started: list[subprocess.Popen[str]] = []

    def start(argv: list[str], **kwargs: object) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True,
            start_new_session=True, **kwargs,  # type: ignore[call-overload]
        )  # fmt: skip
        started.append(proc)
        return proc

    try:
        gcs = start(
            [mavproxy, "--master", f"udpin:127.0.0.1:{gcs_port}", "--non-interactive",
             "--state-basedir", str(state_dir)],
            stderr=subprocess.STDOUT,
        )  # fmt: skip
        time.sleep(2.0)  # (it listens once started; the run's first frames come later still)
        # Paced at twice the wall clock, the run lasts 15 s or more (unpaced, 5 s here): the
        # watchers, whose first messages come about 2 s in, have 13 s of margin before the
        # server stops with the run; a paced lockstep logs what an unpaced one does (below).
        run = start(
            [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--duration", "30", "--quiet",
             "--speed", "2", "--log", str(tmp_path / "watched.mcap"), "--json",
             "--gcs", f"udp:127.0.0.1:{gcs_port}", "--foxglove", str(foxglove_port)],
            stderr=subprocess.PIPE,
        )  # fmt: skip
        assert run.stderr is not None
        found = None
        while found is None:
            line = run.stderr.readline()
            assert line, "the run ended before saying where its swarm is"
            found = re.match(r"^swarm (paper-fig3) on router (tcp/127\.0\.0\.1:\d+)$", line)
        swarm, endpoint = found.groups()
        access = re.match(  # printed right after: the router takes only the run's credentials
            r"^watch with --zenoh-config (\S+); command with --zenoh-config (\S+)$",
            run.stderr.readline(),
        )
        assert access is not None
        said_foxglove = run.stderr.readline()  # and then
        watcher = start(
            [sys.executable, "-m", "uavlink", "ground", "--watch", "--scenario", "paper-fig3",
             "--swarm", swarm, "--zenoh-connect", endpoint, "--zenoh-config", access[1]],
            stderr=subprocess.PIPE,
        )  # fmt: skip
        channels, first = first_messages(
            f"ws://127.0.0.1:{foxglove_port}",
            ["/vehicle/1/state", "/foxglove/tf", "/foxglove/scene"],
            optional=("/foxglove/log",),  # (live: its lines before the subscription are gone)
        )
        watched = watcher.communicate(timeout=170.0)[1]  # returns: it saw the final tick
        out, rest = run.communicate(timeout=60.0)
        os.killpg(gcs.pid, signal.SIGTERM)
        said = gcs.communicate(timeout=20.0)[0]
        subprocess.run(
            [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--duration", "30", "--quiet",
             "--log", str(tmp_path / "plain.mcap")],
            check=True, capture_output=True, timeout=150,
        )  # fmt: skip
    finally:
        for proc in started:
            with proc:  # (closes its pipes, waits for it)
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGKILL)
    assert run.returncode == 0, rest
    assert said_foxglove.strip() == (  # paced: no hint to pace it
        f"Foxglove: open a connection to ws://127.0.0.1:{foxglove_port} (Foxglove WebSocket)"
    )
    summary = json.loads(out)
    assert summary["lost"] == [] and summary["problems"] == []
    for sysid in (1, 2, 3):
        assert f"Detected vehicle {sysid}:1 on link 0" in said, said[-2000:]
    check_served(channels, first)
    assert channels["/foxglove/log"]["schemaName"] == "foxglove.Log"  # served live too
    assert watcher.returncode == 0, watched
    for sysid in (1, 2, 3):
        assert f"joined UAV {sysid}: vehicle joined" in watched
        assert f"joined UAV {sysid}: agent joined" in watched
    assert "command: formation 1 triangle t_start 0" in watched  # held before it joined
    logged, plain = (state_control_payloads(tmp_path / f"{n}.mcap") for n in ("watched", "plain"))
    assert len(logged[(1, "control")]) == 1500
    assert logged == plain


def test_monitor_draws_the_ground_stations_table_on_a_terminal(tmp_path: Path) -> None:
    main, child = pty.openpty()
    run = subprocess.Popen(
        [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--duration", "10", "--monitor",
         "--log", str(tmp_path / "run.mcap")],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=child, start_new_session=True,
        env=dict(os.environ, COLUMNS="120", LINES="40", TERM="xterm"),
    )  # fmt: skip
    os.close(child)
    screen = bytearray()
    try:
        deadline = time.monotonic() + 150.0
        while time.monotonic() < deadline:
            ready, _, _ = select.select([main], [], [], 0.5)
            if ready:
                try:
                    chunk = os.read(main, 65536)
                except OSError:  # the terminal closed: every writer exited
                    break
                if not chunk:
                    break
                screen += chunk
            elif run.poll() is not None:
                break
        stdout = run.communicate(timeout=60.0)[0].decode()
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
        os.close(main)
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", screen.decode(errors="replace"))  # styles
    assert run.returncode == 0, text[-2000:]
    for heading in ("UAV", "x, y, z m", "|v| m/s", "mode", "formation: 1 triangle"):
        assert heading in text, heading
    assert "OFFBOARD" in text
    assert "log:" in stdout


def test_gcs_external_agent_monitor_and_pacing_need_the_swarm_engine() -> None:
    for option in (
        ["--gcs", "udp:127.0.0.1:14550"], ["--external-agent", "2"], ["--monitor"],
        ["--realtime"], ["--speed", "2"],
    ):  # fmt: skip
        done = subprocess.run(
            [sys.executable, "-m", "uavlink", "run", "--engine", "batch", *option],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert done.returncode == 2
        assert done.stderr.strip().splitlines() == [
            f"uavlink run: error: {option[0]} needs the swarm engine (--engine swarm)"
        ]
    done = subprocess.run(
        [sys.executable, "-m", "uavlink", "run", "--gcs", "udp:nowhere"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
    assert "--gcs" in done.stderr


def test_foxglove_on_any_free_port_names_the_port_and_an_unpaced_run_says_so(
    tmp_path: Path,
) -> None:
    """`--foxglove 0`: the run picks the free port and prints it (it printed port 0); an
    unpaced lockstep run, over in seconds, says how to pace it."""
    done = subprocess.run(
        [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--duration", "0.5", "--quiet",
         "--foxglove", "0", "--log", str(tmp_path / "run.mcap")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    said = re.search(
        r"^Foxglove: open a connection to ws://127\.0\.0\.1:(\d+) .*$", done.stderr, re.M
    )
    assert said is not None, done.stderr
    assert 0 < int(said[1]) <= 65535
    assert said[0].endswith("(Foxglove WebSocket) (unpaced: --speed 1 flies it at the wall clock)")
