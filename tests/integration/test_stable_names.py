"""Names that stay (docs/swarm.md "Swarm names", docs/reference/mcap.md): two ``uavlink run
paper-fig3`` swarm runs and one ``--engine batch`` run log the same topics (the batch
engine writes the MAVLink, status, ground events and clock a swarm's bus carries,
docs/logs.md "Batch logs"), the shipped Foxglove layout
(docs/foxglove-layout.json) names only topics all three have, and a swarm log's
``foxglove/log`` holds the ground station's events and a vehicle's STATUSTEXT
(docs/foxglove.md "The Log panel")."""

from __future__ import annotations

import json
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from layout_check import check_layout

from uavlink.bus.keys import parse_key
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, run_swarm
from uavlink.log.reader import read_messages, read_run_metadata, scan_log
from uavlink.scenario import load_scenario

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def _run(tmp: Path, name: str, *options: str) -> Path:
    log = tmp / f"{name}.mcap"
    done = subprocess.run(
        [sys.executable, "-m", "uavlink", "run", "paper-fig3", "--duration", "2",
         "--log", str(log), "--quiet", "--json", *options],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return log


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("names")
    return {
        "swarm-a": _run(tmp, "swarm-a"),
        "swarm-b": _run(tmp, "swarm-b"),
        "batch": _run(tmp, "batch", "--engine", "batch"),
    }


def test_two_swarm_runs_and_a_batch_run_log_the_same_topics(logs: dict[str, Path]) -> None:
    topics = {name: set(scan_log(path).channels) for name, path in logs.items()}
    assert topics["swarm-a"] == topics["swarm-b"]
    assert topics["batch"] == topics["swarm-a"], (
        sorted(topics["swarm-a"] - topics["batch"]),
        sorted(topics["batch"] - topics["swarm-a"]),
    )
    kinds = {parsed.kind for t in topics["batch"] if (parsed := parse_key(t)) is not None}
    assert {"mavlink/down", "mavlink/up", "status", "clock", "ground/event"} <= kinds
    assert all(not t.startswith("uavlink/") for t in topics["swarm-a"])  # no swarm in a topic
    for name, path in logs.items():  # the name is in the metadata, the scenario's
        metadata = read_run_metadata(path)
        assert metadata["swarm"] == "paper-fig3", name
        assert metadata["engine"] == ("batch" if name == "batch" else "swarm")


def test_the_shipped_layout_fits_every_log(logs: dict[str, Path]) -> None:
    for path in logs.values():
        check_layout(path)


@pytest.mark.parametrize("name", ["swarm-a", "batch"])
def test_log_info_lists_the_log_panels_channel(logs: dict[str, Path], name: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "uavlink", "log", "info", str(logs[name])],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert re.search(r"^  foxglove/log +foxglove\.Log +json +\d+$", done.stdout, re.M)
    assert "swarm: paper-fig3" in done.stdout
    lines = [json.loads(m.data) for m in read_messages(logs[name], ["foxglove/log"])]
    ground = [line["message"] for line in lines if line["name"] == "ground"]
    for sysid in (1, 2, 3):  # the station's events: every vehicle and agent joined, acked
        assert f"joined UAV {sysid}: vehicle joined" in ground
        assert f"joined UAV {sysid}: agent joined" in ground
        assert f"ack UAV {sysid}: formation 1 triangle" in ground
    assert any(m.startswith("command: formation 1 triangle") for m in ground)
    modes = [line["message"] for line in lines if line["name"] == "agent1"]
    assert modes[:1] == ["mode OFFBOARD"]


def test_a_vehicles_statustext_is_a_line_of_the_log_panel(tmp_path: Path) -> None:
    """An oversized datagram to vehicle 2's MAVLink port: it warns (STATUSTEXT, severity
    WARNING) to its peers, the lockstep tee logs the frame, the recorder writes its line."""
    sent: list[int] = []

    def hook(tick: int, handles: SwarmHandles) -> None:
        if tick == 10 and not sent:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                sock.sendto(b"\0" * 3000, ("127.0.0.1", handles.port_base + 2))
            sent.append(tick)

    sc = load_scenario("paper-fig3").replace(duration_s=2.0)
    path = tmp_path / "statustext.mcap"
    result = run_swarm(sc, path, SwarmOptions(scenario_ref="paper-fig3"), hook=hook)
    if result.process_logs is not None:
        shutil.rmtree(result.process_logs, ignore_errors=True)
    assert sent and result.clean
    texts = [json.loads(m.data) for m in read_messages(path, ["vehicle/2/mavlink/down/STATUSTEXT"])]
    lines = [json.loads(m.data) for m in read_messages(path, ["foxglove/log"])]
    from_uav2 = [line for line in lines if line["name"] == "uav2"]
    assert texts and [line["message"] for line in from_uav2] == [t["text"] for t in texts]
    assert all(line["level"] == 3 for line in from_uav2)  # MAV_SEVERITY_WARNING → WARNING
    assert any("dropped a 3000-byte datagram" in line["message"] for line in from_uav2)
