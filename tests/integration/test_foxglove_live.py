"""Live Foxglove (docs/foxglove.md): ``uavlink run --foxglove`` and ``uavlink replay
--foxglove`` serve the log's JSON channels over Foxglove's WebSocket protocol; a real
WebSocket client (the ``websockets`` package, as Foxglove connects) reads the channels the
server advertises, subscribes to some and decodes their messages."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from log_helpers import state_control_payloads
from websockets.sync.client import connect

from uavlink.engines.batch import run_batch
from uavlink.process.ports import free_tcp_port
from uavlink.scenario import load_scenario

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

SUBPROTOCOL = "foxglove.sdk.v1"  # what the foxglove-sdk server speaks
MESSAGE_DATA = 0x01  # binary opcode: subscription id (u32), log time (u64 ns), payload


def _first_messages(
    url: str, suffixes: list[str], timeout_s: float = 90.0
) -> tuple[dict[str, dict], dict[str, tuple[int, object]]]:
    """Connect (retrying while the server starts), subscribe to the first advertised
    channel ending with each suffix, and return the channels and each one's first message
    (log time, decoded JSON)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            ws = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5)  # type: ignore[list-item]
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    channels: dict[str, dict] = {}
    subscribed: dict[int, str] = {}  # subscription id → suffix
    first: dict[str, tuple[int, object]] = {}
    with ws:
        assert ws.subprotocol == SUBPROTOCOL
        while len(first) < len(suffixes) and time.monotonic() < deadline:
            try:
                frame = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                message = json.loads(frame)
                if message.get("op") != "advertise":
                    continue
                subscriptions = []
                for channel in message["channels"]:
                    for suffix in suffixes:
                        if channel["topic"].endswith(suffix) and suffix not in channels:
                            channels[suffix] = channel
                            sub_id = len(subscribed) + 1
                            subscribed[sub_id] = suffix
                            subscriptions.append({"id": sub_id, "channelId": channel["id"]})
                if subscriptions:
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
            elif frame[0] == MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                suffix = subscribed[sub_id]
                first.setdefault(suffix, (log_time, json.loads(frame[13:])))
    return channels, first


def _check(channels: dict[str, dict], first: dict[str, tuple[int, object]]) -> None:
    state = first["/vehicle/1/state"][1]
    assert isinstance(state, dict) and state["sysid"] == 1
    assert len(state["p"]) == 3 and len(state["v"]) == 3
    assert channels["/vehicle/1/state"]["schemaName"] == "uavlink.State"
    assert json.loads(channels["/vehicle/1/state"]["schema"])["title"] == "State"
    tf = first["/foxglove/tf"][1]
    assert isinstance(tf, dict)
    frames = {t["child_frame_id"] for t in tf["transforms"]}
    assert frames == {"uav1", "uav2", "uav3"}
    assert channels["/foxglove/tf"]["schemaName"] == "foxglove.FrameTransforms"
    scene = first["/foxglove/scene"][1]
    assert isinstance(scene, dict)
    entities = {e["id"] for e in scene["entities"]}
    assert {"uav1", "uav2", "uav3"} <= entities
    assert channels["/foxglove/scene"]["schemaName"] == "foxglove.SceneUpdate"


def _serve(argv: list[str], port: int, timeout_s: float) -> tuple[str, str]:
    """Start ``uavlink ARGV``, take the first state, tf and scene messages it serves on
    ``port`` (checked), let it finish; its stdout and stderr (it must exit 0)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "uavlink", *argv],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        channels, first = _first_messages(
            f"ws://127.0.0.1:{port}", ["/vehicle/1/state", "/foxglove/tf", "/foxglove/scene"]
        )
        stdout, stderr = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    _check(channels, first)
    return stdout, stderr


def test_a_run_serves_its_log_live_and_logs_the_same(tmp_path: Path) -> None:
    port = free_tcp_port()
    stdout, stderr = _serve(
        ["run", "paper-fig3", "--duration", "20", "--quiet", "--log", str(tmp_path / "live.mcap"),
         "--foxglove", str(port)],
        port, 150.0,
    )  # fmt: skip
    assert "log:" in stdout
    assert f"Foxglove: open a connection to ws://127.0.0.1:{port}" in stderr
    subprocess.run(
        [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--duration", "20", "--quiet",
         "--log", str(tmp_path / "plain.mcap")],
        check=True, capture_output=True, timeout=150,
    )  # fmt: skip
    live, plain = (state_control_payloads(tmp_path / f"{n}.mcap") for n in ("live", "plain"))
    assert len(live[(1, "state")]) == 1001
    assert live == plain  # the live view changes nothing the log holds


def test_a_replay_serves_the_log_paced(tmp_path: Path) -> None:
    log = tmp_path / "batch.mcap"
    run_batch(load_scenario("paper-fig3").replace(duration_s=30.0), str(log))
    port = free_tcp_port()
    stdout, _ = _serve(
        ["replay", str(log), "--no-zenoh", "--speed", "5", "--foxglove", str(port)], port, 60.0
    )
    assert "messages served to Foxglove" in stdout


def test_foxglove_options_refuse_what_they_cannot_do() -> None:
    for argv, line in (
        (
            ["run", "--engine", "batch", "--foxglove"],
            "--foxglove needs the swarm engine (--engine swarm)",
        ),
        (
            ["run", "--foxglove", "70000"],
            "--foxglove 70000: a TCP port is 0-65535 (0: any free one)",
        ),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "uavlink", *argv], capture_output=True, text=True, timeout=60
        )
        assert done.returncode == 2
        assert done.stderr.strip().splitlines() == [f"uavlink {argv[0]}: error: {line}"]
