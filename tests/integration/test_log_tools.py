"""`uavlink log info|cat|export` on a batch log, a recorded log and a truncated copy."""

from __future__ import annotations

import csv
import json
import re
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from log_helpers import JUNK_FRAME, BatchLogs, make_recorded_log
from pymavlink.dialects.v20 import common as mavlink

from uavlink.cli import main
from uavlink.log.reader import read_messages, scan_log
from uavlink.scenario import load_scenario


@pytest.fixture(scope="module")
def batch_log(batch_logs: BatchLogs) -> Path:
    return batch_logs.log(load_scenario("paper-fig3").replace(duration_s=4.0))


@pytest.fixture(scope="module")
def truncated_log(batch_log: Path) -> Path:
    data = batch_log.read_bytes()
    path = batch_log.with_name("truncated.mcap")
    path.write_bytes(data[: len(data) * 6 // 10])
    return path


def _counts(path: Path) -> Counter[str]:
    return Counter(m.topic for m in read_messages(path))


def _info_counts(out: str) -> dict[str, int]:
    rows = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[0] != "topic" and parts[3].isdigit():
            rows[parts[0]] = int(parts[3])
    return rows


def test_info_lists_channels_with_the_readers_counts(
    batch_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", "info", str(batch_log)]) == 0
    out = capsys.readouterr().out
    assert _info_counts(out) == dict(_counts(batch_log))
    assert re.search(r"foxglove/tf +foxglove.FrameTransforms +json +41\n", out)
    assert "time span: 0.000 to 4.000 s (simulation time)" in out
    assert "engine: batch" in out and "problems: none" in out


def test_info_on_a_truncated_log_says_what_was_lost(
    truncated_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", "info", str(truncated_log)]) == 1
    out = capsys.readouterr().out
    assert _info_counts(out) == dict(_counts(truncated_log))  # what is intact
    assert "DAMAGED" in out
    assert "are lost" in out and "could be read" in out
    proc = subprocess.run(
        [sys.executable, "-m", "uavlink.cli", "log", "info", str(truncated_log)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr + proc.stdout


def test_missing_or_not_mcap_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["log", "info", str(tmp_path / "none.mcap")]) == 2
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an MCAP file at all" * 10)
    assert main(["log", "info", str(junk)]) == 2
    assert main(["log", "cat", str(junk)]) == 2
    err = capsys.readouterr().err
    assert "no such file" in err and "not an MCAP log" in err


def test_cat_filters_topics_in_log_time_order(
    batch_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    glob = "vehicle/[12]/state"
    assert main(["log", "cat", str(batch_log), "--topics", glob, "--topics", "obstacles", "--json"]) == 0  # fmt: skip
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    counts = _counts(batch_log)
    expected = counts["vehicle/1/state"] + counts["vehicle/2/state"] + 1
    assert len(lines) == expected
    assert {line["topic"] for line in lines} == {
        "vehicle/1/state",
        "vehicle/2/state",
        "obstacles",
    }
    times = [line["log_time_ns"] for line in lines]
    assert times == sorted(times)
    state = next(line for line in lines if line["topic"].endswith("/2/state"))
    assert state["data"]["sysid"] == 2 and state["t"] == state["data"]["t"]
    assert main(["log", "cat", str(batch_log), "--topics", "vehicle/3/control"]) == 0
    plain = capsys.readouterr().out.splitlines()
    assert len(plain) == counts["vehicle/3/control"]
    assert plain[0].startswith("0.000 vehicle/3/control {")


def test_cat_on_a_truncated_log_prints_what_is_intact_and_exits_1(
    truncated_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["log", "cat", str(truncated_log), "--json"]) == 1
    captured = capsys.readouterr()
    assert len(captured.out.splitlines()) == sum(_counts(truncated_log).values())
    assert "the log is damaged" in captured.err and "are lost" in captured.err


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_export_writes_one_csv_per_topic(
    batch_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "csv"
    assert main(["log", "export", str(batch_log), "--csv", str(out)]) == 0
    counts = _counts(batch_log)
    files = {p.name: p for p in out.glob("*.csv")}
    # (a raw MAVLink channel's rows go to one file per message type, its decoded topic's name)
    expected = {t.replace("/", ".") + ".csv": n for t, n in counts.items() if not t.endswith(("foxglove/scene", "mavlink/down", "mavlink/up"))}  # fmt: skip
    assert {name: len(_csv_rows(p)) for name, p in files.items()} == expected
    rows = _csv_rows(files["vehicle.1.state.csv"])
    assert list(rows[0])[:10] == ["log_time_ns", "t", "sysid", "seq", "p_0", "p_1", "p_2", "v_0", "v_1", "v_2"]  # fmt: skip
    first = json.loads(next(read_messages(batch_log, ["vehicle/1/state"])).data)
    assert float(rows[0]["p_1"]) == first["p"][1]
    assert "wrote" in capsys.readouterr().out


def test_export_and_cat_decode_raw_mavlink(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "rec.mcap"
    sent = make_recorded_log(log)
    assert main(["log", "export", str(log), "--csv", str(tmp_path / "csv")]) == 0
    for topic, n in sent.items():  # one CSV per vehicle, direction and MAVLink message type
        rows = _csv_rows(tmp_path / "csv" / (topic.replace("/", ".") + ".csv"))
        assert len(rows) == n
    lpn = _csv_rows(tmp_path / "csv" / "vehicle.2.mavlink.down.LOCAL_POSITION_NED.csv")
    assert float(lpn[0]["y"]) == 2.0 and lpn[0]["time_boot_ms"] == "0"
    capsys.readouterr()
    assert main(["log", "cat", str(log), "--topics", "vehicle/1/mavlink/up", "--json"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(lines) == sent["vehicle/1/mavlink/up/COMMAND_LONG"]
    assert (
        lines[0]["data"]["mavpackettype"] == "COMMAND_LONG" and lines[0]["data"]["command"] == 511
    )
    scan = scan_log(log)
    assert scan.complete


def _whole_frames(log: Path) -> list[tuple[int, bytes]]:
    """``(log time in µs, frame)`` of every raw MAVLink message but the junk one, in order."""
    return [
        (m.log_time_ns // 1000, m.data)
        for m in read_messages(log)
        if m.message_encoding == "mavlink2" and m.data != JUNK_FRAME
    ]


def test_export_tlog_reads_back_frame_for_frame_with_pymavlink(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    log, tlog = tmp_path / "rec.mcap", tmp_path / "out.tlog"
    sent = make_recorded_log(log)
    assert main(["log", "export", str(log), "--tlog", str(tlog)]) == 0
    expected = _whole_frames(log)
    assert len(expected) == sum(sent.values())
    out = capsys.readouterr().out
    assert (
        f"wrote {len(expected)} MAVLink frames (by source sysid: 1: 33, 2: 34, 255: 22)" in out
    )  # (2: its STATUSTEXT too)
    assert "1 messages left out (not one whole MAVLink frame)" in out  # the junk frame

    from pymavlink import mavutil

    monkeypatch.setenv("MAVLINK20", "1")  # mavutil sets it on the first MAVLink 2 frame
    conn = mavutil.mavlink_connection(str(tlog))
    read = []
    for _ in range(len(expected) + 1):
        msg = conn.recv_msg()
        if msg is None:
            break
        read.append((round(msg._timestamp * 1e6), bytes(msg.get_msgbuf())))
    conn.close()
    assert read == expected  # the same frames, stamped with their log time, in the same order

    # pymavlink's script beside this interpreter (a venv's bin/ need not be on PATH)
    mavlogdump = shutil.which("mavlogdump.py", path=str(Path(sys.executable).parent))
    assert mavlogdump is not None, "pymavlink's mavlogdump.py is not installed beside python"
    dump = subprocess.run(
        [mavlogdump, "--format", "json", "--show-source", str(tlog)],
        capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    rows = [json.loads(line) for line in dump.stdout.splitlines()]
    codec = mavlink.MAVLink(None)
    assert [(r["meta"]["type"], r["meta"]["srcSystem"], round(r["meta"]["timestamp"] * 1e6)) for r in rows] == [
        (codec.decode(bytearray(frame)).get_type(), frame[5], t_us) for t_us, frame in expected
    ]  # fmt: skip


def test_export_needs_csv_or_tlog(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "rec.mcap"
    make_recorded_log(log, seconds=0.1)
    assert main(["log", "export", str(log)]) == 2
    assert "--csv DIR and/or --tlog OUT" in capsys.readouterr().err


def test_a_batch_logs_tlog_reads_back_frame_for_frame(
    batch_log: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A batch log's MAVLink is its vehicles' endpoints' and agents' frames (docs/logs.md,
    "Batch logs"): every one is a whole frame of its vehicle's system, and the tlog holds
    them all, in order, each vehicle's streams and setpoints among them."""
    tlog = tmp_path / "b.tlog"
    assert main(["log", "export", str(batch_log), "--tlog", str(tlog)]) == 0
    expected = _whole_frames(batch_log)
    out = capsys.readouterr().out
    assert f"wrote {len(expected)} MAVLink frames" in out and "left out" not in out
    from pymavlink import mavutil

    monkeypatch.setenv("MAVLINK20", "1")
    conn = mavutil.mavlink_connection(str(tlog))
    read, types = [], Counter()
    for _ in range(len(expected) + 1):
        msg = conn.recv_msg()
        if msg is None:
            break
        read.append((round(msg._timestamp * 1e6), bytes(msg.get_msgbuf())))
        types[(msg.get_srcSystem(), msg.get_type())] += 1
    conn.close()
    assert read == expected
    ticks = round(4.0 / 0.02)
    for sysid in (1, 2, 3):
        assert types[(sysid, "SET_ATTITUDE_TARGET")] == ticks
        assert types[(sysid, "LOCAL_POSITION_NED")] >= ticks
        assert types[(sysid, "COMMAND_ACK")] == 3 and types[(sysid, "PARAM_VALUE")] > 0
