"""Live Foxglove (docs/foxglove.md): ``uavlink replay --foxglove`` serves the log's JSON
channels over Foxglove's WebSocket protocol; a real WebSocket client (the ``websockets``
package, as Foxglove connects) reads the channels the server advertises, subscribes to
some and decodes their messages. ``uavlink run --foxglove``: tests/integration/test_run_watch.py."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
from foxglove_client import check_served, first_messages

from uavlink.engines.batch import run_batch
from uavlink.process.ports import free_tcp_port
from uavlink.scenario import load_scenario

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def test_a_replay_serves_the_log_paced(tmp_path: Path) -> None:
    log = tmp_path / "batch.mcap"
    run_batch(load_scenario("paper-fig3").replace(duration_s=30.0), str(log))
    port = free_tcp_port()
    replay = subprocess.Popen(
        [sys.executable, "-m", "uavlink", "replay", str(log), "--no-zenoh", "--speed", "5",
         "--loop", "--foxglove", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        channels, first = first_messages(
            f"ws://127.0.0.1:{port}",
            ["/vehicle/1/state", "/foxglove/tf", "/foxglove/scene", "/foxglove/log"],
        )
        replay.send_signal(signal.SIGINT)  # (it loops until then: the client may be late)
        stdout, stderr = replay.communicate(timeout=60.0)
    finally:
        if replay.poll() is None:
            replay.kill()
            replay.wait()
    assert replay.returncode == 0, stderr
    check_served(channels, first)
    assert "/foxglove/log" in first, (sorted(first), sorted(channels))  # the Log panel's lines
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
