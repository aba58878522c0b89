"""`uavlink replay`: timing, selection, remapping, --clock, --mavlink, damaged logs.

The pure parts (pacing, clock ticks, topic selection) are in
``tests/unit/test_replay_parts.py``. These tests replay a real swarm log (paper-fig3 flown
for 6 s by ``run_swarm``) as a subprocess onto a test-local Zenoh router (loopback, free
port, unique swarm names), counted by a subscriber in the test, re-recorded by a real
``uavlink record``, or listened to by pymavlink on a free UDP port. Every child runs in its
own process group, is stopped with SIGINT, then SIGTERM, then SIGKILL, and its output is
printed when a test fails.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter, defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from maths_helpers import earliest_margin, fit_slope
from mcap.reader import make_reader
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from uavlink.bus.channels import is_derived_topic
from uavlink.bus.keys import parse_key
from uavlink.bus.session import (
    ZenohOptions,
    attachment_sim_time_ns,
    zenoh_config,
)
from uavlink.engines.batch import run_batch
from uavlink.engines.swarm import SwarmOptions, run_swarm
from uavlink.log.reader import read_messages, read_run_metadata
from uavlink.process.ports import free_udp_base
from uavlink.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]


# -- processes ----------------------------------------------------------------------------
class Proc:
    """A child in its own process group; stdout and stderr to files, shown on failure."""

    def __init__(self, name: str, argv: list[str], folder: Path) -> None:
        self.name = name
        self.out_path, self.err_path = folder / f"{name}.out", folder / f"{name}.err"
        self._out, self._err = open(self.out_path, "w"), open(self.err_path, "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, *argv], cwd=REPO, stdin=subprocess.DEVNULL, stdout=self._out,
            stderr=self._err, start_new_session=True, env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip

    def wait(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{self.name} still running after {timeout} s:\n{self.output()}")

    def stop(self, timeout: float = 20.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL; the exit status."""
        for sig, wait_s in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if self.proc.poll() is not None:
                break
            try:
                os.killpg(self.proc.pid, sig)
                self.proc.wait(wait_s)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                continue
        return self.proc.poll()

    def stdout(self) -> str:
        self._out.flush()
        return self.out_path.read_text()

    def stderr(self) -> str:
        self._err.flush()
        return self.err_path.read_text()

    def output(self) -> str:
        return f"--- {self.name} stdout ---\n{self.stdout()}--- {self.name} stderr ---\n{self.stderr()}"

    def close(self) -> None:
        self.stop(timeout=5.0)
        print(self.output())  # shown by pytest when the test fails
        self._out.close()
        self._err.close()


@pytest.fixture(scope="session")
def swarm_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """paper-fig3 flown by the swarm engine for 6 s: every topic a swarm records."""
    path = tmp_path_factory.mktemp("replay") / "swarm.mcap"
    sc = load_scenario("paper-fig3").replace(duration_s=6.0)
    result = run_swarm(sc, path, SwarmOptions(scenario_ref="paper-fig3"))
    assert result.lost == [], result.lost
    return path


@pytest.fixture
def client(router: str) -> Iterator[Any]:
    session = zenoh.open(zenoh_config(ZenohOptions(swarm="x", mode="client", connect=(router,))))
    yield session
    session.close()


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Any]:
    started: list[Proc] = []

    def start(name: str, *argv: str) -> Proc:
        proc = Proc(name, list(argv), tmp_path)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.close()


def _swarm_name() -> str:
    return f"rp{os.getpid()}-{uuid.uuid4().hex[:8]}"


class Collector:
    """Every sample under ``uavlink/<swarm>/**``: (key, payload, attachment sim time ns)."""

    def __init__(self, session: Any, swarm: str) -> None:
        self.samples: list[tuple[str, bytes, int | None]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(f"uavlink/{swarm}/**", self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        item = (str(sample.key_expr), sample.payload.to_bytes(), attachment_sim_time_ns(sample))
        with self._lock:
            self.samples.append(item)

    def count(self) -> int:
        with self._lock:
            return len(self.samples)

    def settle(
        self, quiet_s: float = 0.5, timeout_s: float = 20.0
    ) -> list[tuple[str, bytes, int | None]]:
        """Wait until nothing arrived for ``quiet_s``; the samples."""
        deadline = time.monotonic() + timeout_s
        last, since = -1, time.monotonic()
        while time.monotonic() < deadline:
            n = self.count()
            if n != last:
                last, since = n, time.monotonic()
            elif time.monotonic() - since >= quiet_s:
                break
            time.sleep(0.05)
        self._sub.undeclare()
        with self._lock:
            return list(self.samples)


def _replay_args(log: Path, router: str, swarm: str, *extra: str) -> list[str]:
    return ["-m", "uavlink.cli", "replay", str(log), "--swarm", swarm, "--zenoh-connect", router, *extra]  # fmt: skip


def _log_samples(path: Path) -> list[tuple[str, bytes, int]]:
    """(kind with vehicle, payload, sim time ns) of every recorded Zenoh sample of a log, in
    order (not the channels the recorder derives: Foxglove views, decoded MAVLink)."""
    epoch = int(read_run_metadata(path)["epoch_ns"])
    out = []
    for msg in read_messages(path):
        parsed = parse_key(msg.topic)
        assert parsed is not None
        if is_derived_topic(msg.topic):
            continue
        short = f"vehicle/{parsed.sysid}/{parsed.kind}" if parsed.sysid else parsed.kind
        out.append((short, msg.data, msg.log_time_ns - epoch))
    return out


def _short(key: str) -> str:
    return key.split("/", 2)[2]


def _replay_to_collector(
    client: Any, procs: Any, log: Path, router: str, *extra: str
) -> tuple[Proc, list[tuple[str, bytes, int | None]]]:
    swarm = _swarm_name()
    collector = Collector(client, swarm)
    proc = procs("replay", *_replay_args(log, router, swarm, *extra))
    code = proc.wait(60)
    assert code == 0, proc.output()
    return proc, [(_short(k), p, t) for k, p, t in collector.settle()]


# -- onto Zenoh -----------------------------------------------------------------------------
@pytest.mark.slow
def test_rerecorded_replay_has_the_same_state_payloads_in_order(
    swarm_log: Path, router: str, client: Any, procs: Any, tmp_path: Path
) -> None:
    swarm = _swarm_name()
    copy = tmp_path / "rerecorded.mcap"
    recorder = procs("recorder", "-m", "uavlink", "record", "--swarm", swarm, "--zenoh-connect", router, "--log", str(copy))  # fmt: skip
    token = f"uavlink/{swarm}/alive/recorder/0"
    deadline = time.monotonic() + 30
    while not any(r.ok is not None for r in client.liveliness().get(token, timeout=1.0)):
        assert time.monotonic() < deadline and recorder.proc.poll() is None, recorder.output()
        time.sleep(0.1)
    speed = 5.0
    launched = time.time()  # the recorder's publish_time is wall-clock receive time
    replay = procs("replay", *_replay_args(swarm_log, router, swarm, "--speed", str(speed)))
    assert replay.wait(60) == 0, replay.output()
    time.sleep(0.5)
    assert recorder.stop() == 0, recorder.output()
    original, again = _log_samples(swarm_log), _log_samples(copy)
    assert read_run_metadata(copy)["swarm"] == swarm

    def per_vehicle(samples: list, kind: str) -> dict[str, list]:
        out: dict[str, list] = defaultdict(list)
        for short, payload, t_ns in samples:
            if short.endswith(f"/{kind}") and short.startswith("vehicle/"):
                out[short].append((payload, t_ns))
        return out

    states = per_vehicle(original, "state")
    assert len(states) == 3 and all(len(v) == 301 for v in states.values())
    assert per_vehicle(again, "state") == states  # payloads, order and simulation times
    frames, frames_again = per_vehicle(original, "mavlink/down"), per_vehicle(again, "mavlink/down")
    assert frames_again == frames, _frame_differences(frames, frames_again)
    assert Counter(s for s, _, _ in again) == Counter(s for s, _, _ in original)
    # Paced at 5x: never early (no sample before the pace allows, counted from the replay's
    # launch: late deliveries cannot fail this), and the recorder's receive time advances
    # about 1/5 s per second of the log. The fit is over all 903 samples, not a first-to-last
    # span, but the recorder stamps a sample when its writer drains it: a writer starved at
    # the start and catching up later compresses the fit (0.037 was seen for 0.05 at 20x under
    # two CPU hogs). At 5x the run spans 0.6 s, so such a late start moves the fit little.
    # The upper bound allows a replay that falls behind under load (0.080 at 20x, one core
    # taken); real time would give 1.0, --max at hundreds of times real time under 0.01.
    received = [
        (m.log_time_ns / 1e9, m.publish_time_ns / 1e9)
        for m in read_messages(copy)
        if m.topic.endswith("/state")
    ]
    assert len(received) == 903
    assert earliest_margin(received, speed, launched) >= -0.002  # clock granularity
    slope = fit_slope(received)
    assert 0.75 / speed <= slope <= 3.0 / speed, slope
    assert "replayed" in replay.stdout() and "stopped: end of the log" in replay.stdout()


def _frame_differences(expected: dict[str, list], got: dict[str, list]) -> str:
    """Per topic, which recorded frames are missing, extra or out of order (MAVLink seq and
    simulation time), to tell a loss from a reordering when the comparison fails."""
    lines = []
    for topic in sorted(set(expected) | set(got)):
        want, have = expected.get(topic, []), got.get(topic, [])
        if want == have:
            continue
        missing = [(p[4], t) for p, t in want if (p, t) not in have]
        extra = [(p[4], t) for p, t in have if (p, t) not in want]
        first = next((i for i, (a, b) in enumerate(zip(want, have, strict=False)) if a != b), None)
        lines.append(
            f"{topic}: {len(want)} recorded, {len(have)} re-recorded; missing (seq, t_ns)"
            f" {missing[:20]}; extra {extra[:20]}; first difference at index {first}"
        )
    return "\n".join(lines)


@pytest.mark.slow
def test_start_skips_what_came_before(
    swarm_log: Path, router: str, client: Any, procs: Any
) -> None:
    _, got = _replay_to_collector(client, procs, swarm_log, router, "--max", "--start", "4")
    log = _log_samples(swarm_log)
    start = log[0][2] + 4_000_000_000
    expected = [(s, p, t) for s, p, t in log if t >= start]
    assert got == expected
    assert len(expected) < len(log) / 2


@pytest.mark.slow
def test_end_stops_where_asked(swarm_log: Path, router: str, client: Any, procs: Any) -> None:
    _, got = _replay_to_collector(client, procs, swarm_log, router, "--max", "--end", "1.5")
    log = _log_samples(swarm_log)
    end = log[0][2] + 1_500_000_000
    assert got == [(s, p, t) for s, p, t in log if t <= end]
    assert sum(s == "vehicle/2/state" for s, _, _ in got) == 76  # t = 0, 0.02, ... 1.5


@pytest.mark.slow
def test_topics_select_by_short_and_full_name(
    swarm_log: Path, router: str, client: Any, procs: Any
) -> None:
    old = read_run_metadata(swarm_log)["swarm"]
    _, got = _replay_to_collector(
        client, procs, swarm_log, router, "--max",
        "--topics", "vehicle/*/state", "--topics", f"uavlink/{old}/obstacles",
    )  # fmt: skip
    log = _log_samples(swarm_log)
    assert got == [(s, p, t) for s, p, t in log if s.endswith("/state") or s == "obstacles"]
    assert {s for s, _, _ in got} == {"vehicle/1/state", "vehicle/2/state", "vehicle/3/state", "obstacles"}  # fmt: skip


@pytest.mark.slow
def test_loop_starts_again_until_stopped(
    swarm_log: Path, router: str, client: Any, procs: Any
) -> None:
    swarm = _swarm_name()
    collector = Collector(client, swarm)
    proc = procs("replay", *_replay_args(swarm_log, router, swarm, "--speed", "10", "--end", "1", "--loop", "--topics", "vehicle/1/state"))  # fmt: skip
    deadline = time.monotonic() + 30
    while collector.count() < 3 * 51 + 10:  # more than three passes of t = 0 ... 1 s
        assert time.monotonic() < deadline and proc.proc.poll() is None, proc.output()
        time.sleep(0.05)
    assert proc.stop() == 0, proc.output()
    got = [p for _, p, _ in collector.settle()]
    one_pass = [p for s, p, t in _log_samples(swarm_log) if s == "vehicle/1/state" and t <= 1e9]
    assert len(one_pass) == 51
    assert got[: 3 * 51] == one_pass * 3
    assert "stopped: SIGINT" in proc.stdout(), proc.output()


@pytest.mark.slow
def test_clock_follows_the_log_time(
    swarm_log: Path, router: str, client: Any, procs: Any, tmp_path: Path
) -> None:
    # A swarm log: one tick per recorded tick, with the recorded final flag.
    _, got = _replay_to_collector(client, procs, swarm_log, router, "--max", "--clock", "--topics", "vehicle/1/state")  # fmt: skip
    clock = [(json.loads(p), t) for s, p, t in got if s == "clock"]
    assert [c["tick"] for c, _ in clock] == list(range(301))
    assert all(t == round(c["t"] * 1e9) for c, t in clock)
    assert clock[-1][0].get("final") is True and clock[150][0]["t"] == pytest.approx(3.0)
    order = [s for s, _, _ in got]
    assert order[:4] == ["clock", "vehicle/1/state", "clock", "vehicle/1/state"]
    # A batch log records its clock too (docs/logs.md, "Batch logs"): one tick per tick, the
    # last one final. (Ticks derived from state times, for a log without a clock: unit tests.)
    batch = tmp_path / "batch.mcap"
    run_batch(load_scenario("paper-fig3").replace(duration_s=1.0), str(batch))
    _, got = _replay_to_collector(client, procs, batch, router, "--max", "--clock", "--topics", "obstacles")  # fmt: skip
    clock = [json.loads(p) for s, p, _ in got if s == "clock"]
    assert clock == [{"tick": k, "t": pytest.approx(k * 0.02)} for k in range(50)] + [
        {"tick": 50, "t": pytest.approx(1.0), "final": True}
    ]


# -- to a ground station ----------------------------------------------------------------------
@pytest.mark.slow
def test_pymavlink_listener_sees_every_vehicle_at_the_scaled_rate(
    swarm_log: Path, router: str, procs: Any
) -> None:
    codec = mavlink.MAVLink(None)
    in_log: Counter[tuple[int, str]] = Counter()
    lpn_times: list[int] = []
    for msg in read_messages(swarm_log):
        if msg.topic.endswith("/mavlink/down"):
            for frame in codec.parse_buffer(msg.data) or []:
                in_log[(frame.get_srcSystem(), frame.get_type())] += 1
                if frame.get_type() == "LOCAL_POSITION_NED" and frame.get_srcSystem() == 1:
                    lpn_times.append(msg.log_time_ns)
    port = free_udp_base([0])
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    try:
        rate = 4.0
        launched = time.monotonic()
        proc = procs("replay", *_replay_args(swarm_log, router, _swarm_name(), "--speed", str(rate), "--mavlink", f"udp:127.0.0.1:{port}"))  # fmt: skip
        got: Counter[tuple[int, str]] = Counter()
        arrivals: list[float] = []
        quiet_since = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            msg = conn.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_type() == "BAD_DATA":
                if proc.proc.poll() is not None:
                    quiet_since = quiet_since or time.monotonic()
                    if time.monotonic() - quiet_since > 0.5:
                        break
                continue
            got[(msg.get_srcSystem(), msg.get_type())] += 1
            if msg.get_type() == "LOCAL_POSITION_NED" and msg.get_srcSystem() == 1:
                arrivals.append(time.monotonic())
        assert proc.wait(10) == 0, proc.output()
        assert {address[0] for address in conn.clients} == {"127.0.0.1"}  # the sender's address
    finally:
        conn.close()
    for sysid in (1, 2, 3):
        for kind in ("HEARTBEAT", "LOCAL_POSITION_NED"):
            assert in_log[(sysid, kind)] > 0
            assert got[(sysid, kind)] == in_log[(sysid, kind)], (sysid, kind)
    assert got == in_log  # every recorded frame arrived, nothing else
    # at the log's rate scaled by --rate: arrival time advances 1/rate s per second of the log
    assert len(arrivals) == len(lpn_times)
    paced = [(t / 1e9, a) for t, a in zip(lpn_times, arrivals, strict=True)]
    assert earliest_margin(paced, rate, launched) >= -0.002  # never early (clock granularity)
    slope = fit_slope(paced)  # a starved reader catching up compresses it a little
    assert 0.75 / rate <= slope <= 1.5 / rate, slope


# -- damaged input ----------------------------------------------------------------------------
def _chunks(path: Path) -> list[Any]:
    """The chunk index of a closed log, in file order."""
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 3
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def _middle_chunk(path: Path) -> Any:
    """The chunk that holds the middle byte of the log's chunks: chunks differ in size (the
    recorder ends one at every flush while the swarm starts up, a few hundred bytes each,
    and full ones once it flies), so the middle one by count can sit near the start."""
    chunks = _chunks(path)
    half, seen = sum(c.chunk_length for c in chunks) / 2, 0
    for chunk in chunks:
        seen += chunk.chunk_length
        if seen >= half:
            return chunk
    return chunks[-1]


@pytest.mark.slow
def test_truncated_log_replays_what_is_intact_and_exits_1(
    swarm_log: Path, router: str, client: Any, procs: Any, tmp_path: Path
) -> None:
    middle = _middle_chunk(swarm_log)  # cut the file in the middle of its middle chunk
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(swarm_log.read_bytes()[: middle.chunk_start_offset + middle.chunk_length // 2])
    intact = _log_samples(cut)
    assert len(_log_samples(swarm_log)) / 4 < len(intact) < len(_log_samples(swarm_log))
    swarm = _swarm_name()
    collector = Collector(client, swarm)
    proc = procs("replay", *_replay_args(cut, router, swarm, "--max"))
    assert proc.wait(60) == 1, proc.output()
    assert [(_short(k), p, t) for k, p, t in collector.settle()] == intact
    err = proc.stderr()
    assert "lost" in err and "after t=" in err and "Traceback" not in err, err
    assert "the file ends inside a" in err and "replaying what is intact" in err, err


@pytest.mark.slow
def test_corrupted_chunk_is_reported_and_the_rest_replayed(
    swarm_log: Path, router: str, client: Any, procs: Any, tmp_path: Path
) -> None:
    victim = _middle_chunk(swarm_log)
    data = bytearray(swarm_log.read_bytes())
    middle = victim.chunk_start_offset + victim.chunk_length // 2
    data[middle : middle + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    intact = _log_samples(bad)
    assert len(intact) < len(_log_samples(swarm_log))
    swarm = _swarm_name()
    collector = Collector(client, swarm)
    proc = procs("replay", *_replay_args(bad, router, swarm, "--max"))
    assert proc.wait(60) == 1, proc.output()
    assert [(_short(k), p, t) for k, p, t in collector.settle()] == intact
    err = proc.stderr()
    assert "unreadable" in err and "messages lost" in err and "Traceback" not in err, err


def test_not_an_mcap_file_is_one_line_and_exit_2(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("these are not the logs you are looking for\n" * 100)
    proc = subprocess.run(
        [sys.executable, "-m", "uavlink.cli", "replay", str(text), "--no-zenoh", "--mavlink", "udp::9"],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"uavlink replay: error: {text}: not an MCAP log (no MCAP magic, no intact chunk)"
    ]


@pytest.mark.slow
def test_keyboard_pauses_and_the_terminal_is_restored(swarm_log: Path) -> None:
    import pty
    import select
    import termios

    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)
    proc = subprocess.Popen(
        [sys.executable, "-m", "uavlink.cli", "replay", str(swarm_log), "--no-zenoh",
         "--mavlink", f"udp:127.0.0.1:{free_udp_base([0])}", "--speed", "1", "--end", "2"],
        cwd=REPO, stdin=slave, stdout=slave, stderr=slave, start_new_session=True,
    )  # fmt: skip
    output = b""

    def pump(seconds: float) -> None:
        nonlocal output
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if select.select([master], [], [], 0.05)[0]:
                with contextlib.suppress(OSError):
                    output += os.read(master, 4096)

    try:
        deadline = time.monotonic() + 30
        while b"replay" not in output:  # the progress line: keys are read from now on
            assert time.monotonic() < deadline and proc.poll() is None, output
            pump(0.05)
        started = time.monotonic()
        os.write(master, b" ")
        pump(1.5)
        assert proc.poll() is None, output
        os.write(master, b"p")
        while proc.poll() is None and time.monotonic() < deadline:
            pump(0.1)
        wall = time.monotonic() - started
        pump(0.2)
        assert proc.wait(5) == 0, output
        assert termios.tcgetattr(slave) == before  # cbreak mode undone
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        os.close(master)
        os.close(slave)
    text = output.decode(errors="replace")
    assert "paused" in text and "stopped: end of the log" in text, text
    assert wall >= 1.5 + 1.5, wall  # about 1.8 s of log left to play, plus 1.5 s paused
