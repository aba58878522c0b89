"""`uavlink record` as a real process on a real Zenoh router (loopback, test-local port).

Each test gets its own router on a free port and its own swarm name; the recorder runs in
its own process group and is stopped with SIGINT/SIGTERM (or killed, for the crash test).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import zenoh
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from pymavlink.dialects.v20 import common as mavlink

from uavlink.bus.channels import is_derived_topic
from uavlink.bus.keys import relative_topic
from uavlink.bus.messages import (
    Clock,
    Control,
    FormationCommand,
    GroundEvent,
    Link,
    LinkSample,
    LockstepDone,
    Obstacles,
    Sphere,
    State,
    Status,
    encode,
)
from uavlink.bus.session import ZenohOptions, sim_time_attachment, wait_recorded, zenoh_config
from uavlink.log.mavlink_json import MAVLINK_ENCODING, dialect_files
from uavlink.log.reader import read_messages, read_metadata, read_run_metadata, scan_log
from uavlink.log.writer import partial_path, salvage_partial
from uavlink.scenario import load_scenario

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def swarm() -> str:
    return f"rec{os.getpid()}-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def client(router: str, swarm: str) -> Iterator[Any]:
    session = zenoh.open(zenoh_config(ZenohOptions(swarm=swarm, mode="client", connect=(router,))))
    yield session
    session.close()


class RecorderProcess:
    """A `python -m uavlink record` child in its own process group."""

    def __init__(self, tmp_path: Path, router: str, swarm: str, *extra: str) -> None:
        self.log = tmp_path / "run.mcap"
        self.stdout_path, self.stderr_path = tmp_path / "rec.out", tmp_path / "rec.err"
        self._out, self._err = open(self.stdout_path, "w"), open(self.stderr_path, "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uavlink", "record", "--swarm", swarm, "--zenoh-mode", "client",
             "--zenoh-connect", router, "--log", str(self.log), *extra],
            cwd=REPO, stdout=self._out, stderr=self._err, start_new_session=True,
        )  # fmt: skip

    def wait_ready(self, session: Any, swarm: str, timeout: float = 20.0) -> None:
        """Wait for the recorder's liveliness token (declared once it subscribes)."""
        deadline = time.monotonic() + timeout
        token = f"uavlink/{swarm}/alive/recorder/0"
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"recorder exited early:\n{self.stderr()}"
            if any(reply.ok is not None for reply in session.liveliness().get(token, timeout=1.0)):
                return
            time.sleep(0.05)
        pytest.fail(f"no liveliness token {token} after {timeout} s:\n{self.stderr()}")

    def stop(self, signum: int = signal.SIGINT, timeout: float = 20.0) -> int:
        os.killpg(self.proc.pid, signum)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"recorder ignored signal {signum}:\n{self.stderr()}")

    def stderr(self) -> str:
        self._err.flush()
        return self.stderr_path.read_text()

    def stdout(self) -> str:
        self._out.flush()
        return self.stdout_path.read_text()

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        self._out.close()
        self._err.close()
        err = self.stderr_path.read_text()
        if err:
            print(f"--- recorder stderr ---\n{err}")  # shown by pytest when a test fails


@pytest.fixture
def start_recorder(tmp_path: Path, router: str, swarm: str, client: Any) -> Iterator[Any]:
    started: list[RecorderProcess] = []

    def start(*extra: str) -> RecorderProcess:
        rec = RecorderProcess(tmp_path, router, swarm, *extra)
        started.append(rec)
        rec.wait_ready(client, swarm)
        return rec

    yield start
    for rec in started:
        rec.cleanup()


def _heartbeat(sysid: int, seq: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = seq % 256
    msg = mav.heartbeat_encode(
        mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink.MAV_STATE_ACTIVE
    )
    return bytes(msg.pack(mav))


def _payloads(swarm: str, t: float) -> dict[str, bytes]:
    """One JSON payload of every type, by key."""
    p = f"uavlink/{swarm}"
    vec = [1.0, 2.0, 3.0]
    return {
        f"{p}/vehicle/1/state": encode(State(sysid=1, seq=0, t=t, p=vec, v=[160.0, 0.0, 0.0])),
        f"{p}/vehicle/1/control": encode(
            Control(
                sysid=1,
                seq=0,
                t=t,
                formation_id=1,
                u=vec,
                u_G=vec,
                u_O=vec,
                u_R=vec,
                u_achieved=vec,
                phi=0.1,
                L=9000.0,
                T=300.0,
                saturation=0,
                saturated=[],
            )
        ),
        f"{p}/vehicle/1/link": encode(
            Link(
                sysid=1,
                seq=0,
                t=t,
                neighbours=[
                    LinkSample(
                        id=2, sample_t=t - 0.1, delay_s=0.1, tau_s=0.1, lost=0, dropped=False
                    )
                ],
            )
        ),
        f"{p}/vehicle/1/status": encode(
            Status(sysid=1, seq=0, t=t, formation_id=1, mode="OFFBOARD")
        ),
        f"{p}/ground/formation": encode(
            FormationCommand(
                id=1,
                name="triangle",
                t_start=t,
                offsets={"1": vec},
                offsets_frame={"1": vec},
                p0=vec,
                v0=[160.0, 0.0, 0.0],
            )
        ),
        f"{p}/obstacles": encode(Obstacles(t=t, spheres=[Sphere(c=vec, r=50.0)])),
        f"{p}/lockstep/agent/1": encode(LockstepDone(role="agent", id=1, tick=3)),
        f"{p}/ground/event": encode(GroundEvent(t=t, kind="lost", sysid=2)),
    }


def _put(session: Any, key: str, payload: bytes, t: float | None) -> None:
    attachment = sim_time_attachment(t) if t is not None else None
    session.put(
        key, payload, attachment=attachment, congestion_control=zenoh.CongestionControl.BLOCK
    )


def test_records_every_kind_with_schemas_times_metadata_and_dialect(
    start_recorder: Any, client: Any, swarm: str
) -> None:
    scenario = load_scenario("paper-fig3")
    rec = start_recorder("--scenario", "paper-fig3", "--seed", "7")
    p = f"uavlink/{swarm}"
    before_ns = time.time_ns()
    sent: dict[str, tuple[bytes, float | None]] = {}
    for key, payload in _payloads(swarm, 1.25).items():
        _put(client, key, payload, 1.25)
        if "/lockstep/" not in key:  # the clock's protocol: not logged (docs/logs.md)
            sent[key] = (payload, 1.25)
    _put(client, f"{p}/clock", encode(Clock(tick=20, t=2.0)), 2.0)
    for direction, t in (("down", 2.5), ("up", 2.75)):
        frame = _heartbeat(3, 5)
        _put(client, f"{p}/vehicle/3/mavlink/{direction}", frame, t)
        sent[f"{p}/vehicle/3/mavlink/{direction}"] = (frame, t)
    # Fallbacks without an attachment: the payload's t, then the last clock time (2.0 s).
    no_att = encode(State(sysid=2, seq=0, t=3.5, p=[0.0, 0.0, 0.0], v=[1.0, 0.0, 0.0]))
    _put(client, f"{p}/vehicle/2/state", no_att, None)
    _put(client, f"{p}/vehicle/2/mavlink/down", _heartbeat(2, 0), None)
    _put(client, f"{p}/vehicle/2/custom", b'{"hello": [1, 2]}', 4.0)
    _put(client, f"{p}/blob", b"\x00\xffnot json", 4.5)
    time.sleep(0.5)
    assert rec.stop(signal.SIGINT) == 0, rec.stderr()
    after_ns = time.time_ns()
    assert "recorded 14 messages on 14 topics" in rec.stdout(), rec.stdout() + rec.stderr()

    with open(rec.log, "rb") as f:  # the official reader: summary and indexes present
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        derived = sum(  # Foxglove frames and decoded MAVLink (docs/foxglove.md)
            stats.channel_message_counts.get(c.id, 0)
            for c in summary.channels.values()
            if is_derived_topic(c.topic)
        )
        assert stats.message_count - derived == 14 and derived > 0
        records = {c.topic: (s, c, m) for s, c, m in reader.iter_messages()}
        attachments = {a.name: a for a in reader.iter_attachments()}
    metadata = read_run_metadata(rec.log)
    epoch = int(metadata["epoch_ns"])
    assert metadata["scenario"] == "paper-fig3"
    assert metadata["scenario_text"] == scenario.text
    assert (metadata["seed"], metadata["engine"], metadata["swarm"]) == ("7", "swarm", swarm)
    assert metadata["software_version"] and before_ns - 60e9 < epoch < before_ns

    for key, (payload, t) in sent.items():
        schema, channel, message = records[relative_topic(key)]  # (a topic holds no swarm)
        assert message.data == payload
        assert message.log_time == epoch + round(t * 1e9)
        assert before_ns <= message.publish_time <= after_ns
        if "/mavlink/" in key:
            assert channel.message_encoding == MAVLINK_ENCODING and schema is None
            assert channel.metadata["dialect_attachment"] == "mavlink/common.xml"
            decoded = mavlink.MAVLink(None).parse_buffer(message.data)
            assert [m.get_type() for m in decoded] == ["HEARTBEAT"]
            assert decoded[0].get_srcSystem() == 3
        else:
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema" and schema.name.startswith("uavlink.")
            jsonschema.validate(json.loads(message.data), json.loads(schema.data))
    assert records["vehicle/1/state"][0].name == "uavlink.State"
    assert "lockstep/agent/1" not in records
    bad_state = {"sysid": 1, "seq": 0, "t": 1.0, "p": [1.0, 2.0], "v": "fast"}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad_state, json.loads(records["vehicle/1/state"][0].data))

    assert records["vehicle/2/state"][2].log_time == epoch + 3_500_000_000
    assert records["vehicle/2/mavlink/down"][2].log_time == epoch + 2_000_000_000
    custom_schema, custom, _ = records["vehicle/2/custom"]
    assert custom.message_encoding == "json" and custom_schema.name == "uavlink.AnyJSON"
    blob_schema, blob, blob_msg = records["blob"]
    assert blob.message_encoding == "raw" and blob_schema is None
    assert blob_msg.data == b"\x00\xffnot json"

    expected_files = dict(dialect_files("common"))
    assert set(expected_files) == {"common.xml", "standard.xml", "minimal.xml"}
    for name, data in expected_files.items():
        assert attachments[f"mavlink/{name}"].data == data
        assert attachments[f"mavlink/{name}"].media_type == "application/xml"
    assert scan_log(rec.log).complete


def test_a_processs_records_are_written_one_by_one_and_a_bad_one_kept_raw(
    start_recorder: Any, client: Any, swarm: str
) -> None:
    """A ``records/<role>/<id>`` sample (a process's records of a tick) is written as one
    message per record on the ``vehicle/<sysid>/<kind>`` it stands for, each at its own
    time, checked as a put of its own: the decoded channels of the frames, a control naming
    another vehicle kept raw; a sample that is not a whole sequence of its role's records
    (cut short, or a control in a vehicle's) is kept raw on ``_invalid/<topic>``."""
    from uavlink.bus import records

    rec = start_recorder()
    p = f"uavlink/{swarm}"
    down, up = _heartbeat(3, 1), _heartbeat(3, 2)
    frames = [
        (3, records.DOWN, 2_500_000_000, down),
        (3, records.UP, 2_520_000_000, up),
        (3, records.DOWN, 2_540_000_000, down),
    ]
    control = _payloads(swarm, 2.5)[f"{p}/vehicle/1/control"]
    link = _payloads(swarm, 2.5)[f"{p}/vehicle/1/link"]
    agents = [
        (1, records.CONTROL, 2_500_000_000, control),
        (1, records.LINK, 2_500_000_000, link),
        (2, records.CONTROL, 2_500_000_000, control),  # vehicle 1's control as 2's: refused
    ]
    _put(client, f"{p}/records/vehicle/3", records.pack(frames), 2.54)
    _put(client, f"{p}/records/vehicle/3", records.pack(frames)[:-1], 2.56)  # cut short
    _put(client, f"{p}/records/vehicle/3", records.pack([(3, records.DOWN, 2**62, down)]), 2.58)
    _put(client, f"{p}/records/agent/1", records.pack(agents), 2.5)
    _put(client, f"{p}/records/vehicle/1", records.pack(agents[:1]), 2.5)  # not a vehicle's
    time.sleep(0.5)
    assert rec.stop(signal.SIGINT) == 0, rec.stderr()
    epoch = int(read_run_metadata(rec.log)["epoch_ns"])
    got = {
        topic: [(m.log_time_ns - epoch, m.data) for m in read_messages(rec.log, [topic])]
        for topic in ("vehicle/3/mavlink/down", "vehicle/3/mavlink/up",
                      "vehicle/3/mavlink/down/HEARTBEAT", "_invalid/records/vehicle/3",
                      "vehicle/1/control", "vehicle/1/link", "_invalid/vehicle/2/control",
                      "_invalid/records/vehicle/1")
    }  # fmt: skip
    # the frame at an impossible time (2**62 ns) falls back to the wall clock (no clock yet)
    wall, *timed = sorted(got["vehicle/3/mavlink/down"])
    assert timed == [(2_500_000_000, down), (2_540_000_000, down)]
    assert wall[1] == down and 0 <= wall[0] < 600 * 10**9
    assert got["vehicle/3/mavlink/up"] == [(2_520_000_000, up)]
    assert len(got["vehicle/3/mavlink/down/HEARTBEAT"]) == 3
    assert got["_invalid/records/vehicle/3"] == [(2_560_000_000, records.pack(frames)[:-1])]
    assert got["vehicle/1/control"] == [(2_500_000_000, control)]
    assert got["vehicle/1/link"] == [(2_500_000_000, link)]
    assert got["_invalid/vehicle/2/control"] == [(2_500_000_000, control)]
    assert got["_invalid/records/vehicle/1"] == [(2_500_000_000, records.pack(agents[:1]))]
    recording = read_metadata(rec.log)["uavlink.recording"]
    assert json.loads(recording["invalid_by_kind"]) == {"records": 2, "control": 1}
    assert recording["bad_times"] == "1"
    channels = scan_log(rec.log).channels
    assert not any(topic.startswith("records/") for topic in channels)


def test_the_attached_dialect_is_the_one_the_vehicles_speak() -> None:
    from uavlink.mavlink import endpoint

    assert endpoint.mavlink.__name__ == "pymavlink.dialects.v20.common"


def test_burst_of_20000_states_loses_nothing(start_recorder: Any, client: Any, swarm: str) -> None:
    rec = start_recorder("--quiet")
    key = f"uavlink/{swarm}/vehicle/1/state"
    pub = client.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    n = 20_000
    start = time.perf_counter()
    for i in range(n):
        t = i * 0.01
        pub.put(encode(State(sysid=1, seq=i, t=t, p=[t, 0.0, 3000.0], v=[160.0, 0.0, 0.0])),
                attachment=sim_time_attachment(t))  # fmt: skip
    published_s = time.perf_counter() - start
    time.sleep(1.0)
    assert rec.stop(signal.SIGTERM) == 0, rec.stderr()
    assert rec.stdout() == ""  # --quiet
    messages = list(read_messages(rec.log, [relative_topic(key)]))
    assert [m.sequence for m in messages] == list(range(n))
    assert [json.loads(m.data)["seq"] for m in messages] == list(range(n))
    span_s = (messages[-1].publish_time_ns - messages[0].publish_time_ns) / 1e9
    print(
        f"published {n} in {published_s:.2f} s; recorded over {span_s:.2f} s ({n / span_s:.0f} msg/s)"
    )


def test_final_clock_tick_closes_the_log(start_recorder: Any, client: Any, swarm: str) -> None:
    rec = start_recorder("--stop-at-final")
    for tick in range(5):
        _put(client, f"uavlink/{swarm}/clock", encode(Clock(tick=tick, t=tick * 0.1)), tick * 0.1)
    _put(client, f"uavlink/{swarm}/clock", encode(Clock(tick=5, t=0.5, final=True)), 0.5)
    try:
        assert rec.proc.wait(15) == 0, rec.stderr()
    except subprocess.TimeoutExpired:
        pytest.fail(f"the final tick did not stop the recorder:\n{rec.stderr()}")
    assert "final clock tick" in rec.stdout()
    scan = scan_log(rec.log)
    assert scan.complete and scan.message_counts == {"clock": 6}


def test_sigkill_loses_about_a_second_at_most(start_recorder: Any, client: Any, swarm: str) -> None:
    rec = start_recorder()
    key = f"uavlink/{swarm}/vehicle/4/state"
    pub = client.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    rate_hz, sent = 1000, 0
    start = time.monotonic()
    while time.monotonic() - start < 3.5:  # paced stream: 1000 samples/s for 3.5 s
        while sent < (time.monotonic() - start) * rate_hz:
            t = sent / rate_hz
            pub.put(encode(State(sysid=4, seq=sent, t=t, p=[0.0, 0.0, 0.0], v=[0.0, 0.0, 0.0])),
                    attachment=sim_time_attachment(t))  # fmt: skip
            sent += 1
        time.sleep(0.001)
    # Everything sent is written once the flush marker is acknowledged; what a kill then
    # loses is what was written since the last flush. That is bounded in log time (a flush
    # is due once the unflushed samples span --flush-interval, tested every 256 samples),
    # whatever the CPU the recorder got: a wall-clock bound is not (on a machine under two
    # CPU hogs a starved recorder once lost 2.6 s of wall time, its last flush late).
    assert wait_recorded(client, swarm, timeout_s=30.0)
    assert rec.stop(signal.SIGKILL) == -signal.SIGKILL
    # The log is written as <log>.part until it is closed (docs/logs.md, "Crash guarantee"):
    # what the recorder wrote is there, and a launcher renames it onto the log.
    assert not rec.log.exists() and partial_path(rec.log).exists()
    assert salvage_partial(rec.log)

    scan = scan_log(rec.log)
    assert not scan.complete and scan.lost_after_ns is not None
    assert any("did not close the file" in p or "ends inside" in p for p in scan.problems), (
        scan.problems
    )
    messages = list(read_messages(rec.log, [relative_topic(key)]))
    seqs = [m.sequence for m in messages]
    assert seqs == list(range(len(seqs)))  # a prefix: every intact chunk, nothing skipped
    assert [json.loads(m.data)["seq"] for m in messages] == seqs
    lost_s = (sent - len(seqs)) / rate_hz  # of log time: sample i is stamped i / rate
    print(f"SIGKILL: {sent} published, {len(seqs)} on disk, {lost_s:.3f} s of log time lost")
    assert lost_s <= 1.0 + 256 / rate_hz + 1 / rate_hz, (
        f"lost the last {lost_s:.3f} s of log time ({sent - len(seqs)} samples)"
    )

    # mcap's own stream reader reads the same up to the last complete chunk.
    count, topics = 0, {}
    with open(rec.log, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if type(record).__name__ == "Channel":
                    topics[record.id] = record.topic
                elif type(record).__name__ == "Message":  # not the derived Foxglove channels
                    count += topics.get(record.channel_id) == relative_topic(key)
        except McapError:
            pass  # the file just ends: no footer
    assert count == len(seqs)


# -- a peer's bad input: recorded what can be, counted, never the end of the log ----------

NESTED_18KB = b"[" * 9000 + b"]" * 9000


def _hostile_samples(swarm: str) -> list[tuple[str, bytes, bytes | None]]:
    """(key, payload, attachment) a hostile peer sends: none of it may stop the recorder."""
    p = f"uavlink/{swarm}"
    good_state = encode(State(sysid=1, seq=5, t=0.5, p=[1.0, 2.0, 3.0], v=[0.0, 0.0, 0.0]))
    out: list[tuple[str, bytes, bytes | None]] = [
        (f"{p}/vehicle/1/state", NESTED_18KB, None),  # msgspec: RecursionError
        (f"{p}/vehicle/1/state", b'{"sysid":1,"seq":1,"t":1e308,"p":[0,0,0],"v":[0,0,0]}', None),
        (
            f"{p}/vehicle/1/state",
            b'{"sysid":1,"seq":1,"t":1e400,"p":[1e308,0,0],"v":[0,0,0]}',
            None,
        ),
        (f"{p}/vehicle/1/state", b'{"t": NaN}', None),
        (f"{p}/vehicle/1/state", b'{"sysid":"one","seq":[],"t":{},"p":1}', None),
        (f"{p}/vehicle/1/state", good_state, b"\x01\x02\x03"),  # attachment of a bad length
        (f"{p}/vehicle/1/state", good_state, b"\xff" * 1_000_000),  # a huge attachment
        (f"{p}/vehicle/1/state", good_state, (-(2**63)).to_bytes(8, "little", signed=True)),
        (f"{p}/vehicle/1/state", good_state, (2**63 - 1).to_bytes(8, "little", signed=True)),
        (f"{p}/vehicle/2/state", good_state, None),  # sysid 1 on vehicle 2's key
        (f"{p}/weird/kind", NESTED_18KB, None),  # an unknown kind, first payload nested JSON
        (f"{p}/weird/bytes", b"\x00\xff" * 100, None),
        (f"{p}/clock", encode(Clock(tick=10**6, t=1e5, final=True)), None),  # forged final
        (f"{p}/clock", b'{"tick":-1,"t":0}', None),
        (f"{p}/lockstep/agent/1", NESTED_18KB, None),
        (
            f"{p}/ground/formation",
            b'{"id":1,"name":"x","t_start":-5,"offsets":{"x":[1,2,3]},"offsets_frame":{},"p0":[0,0,0],"v0":[0,0,0]}',
            None,
        ),
    ]
    for sysid in (0, 4, 99, 255, 256, 100000):
        state = State(sysid=sysid, seq=0, t=0.5, p=[0.0, 0.0, 0.0], v=[0.0, 0.0, 0.0])
        out.append((f"{p}/vehicle/{sysid}/state", encode(state), None))
    for kind in ("state", "control", "link", "status", "clock", "obstacles", "ground/event"):
        key = f"{p}/vehicle/1/{kind}" if kind in ("state", "control", "link", "status") else f"{p}/{kind}"  # fmt: skip
        out.append((key, b"\x00garbage\xff", None))
    return out


def test_a_hostile_peer_never_ends_the_log(start_recorder: Any, client: Any, swarm: str) -> None:
    from uavlink.bus.session import wait_recorded

    rec = start_recorder("--stop-at-final")
    p = f"uavlink/{swarm}"
    for tick in range(3):
        _put(client, f"{p}/clock", encode(Clock(tick=tick, t=tick * 0.1)), tick * 0.1)
    hostile = _hostile_samples(swarm)
    for key, payload, attachment in hostile:
        client.put(key, payload, attachment=attachment, congestion_control=zenoh.CongestionControl.BLOCK)  # fmt: skip
    after = encode(State(sysid=1, seq=6, t=0.6, p=[1.0, 2.0, 3.0], v=[0.0, 0.0, 0.0]))
    _put(client, f"{p}/vehicle/1/state", after, 0.6)
    assert wait_recorded(client, swarm, timeout_s=60.0), rec.stderr()  # it wrote all of it
    assert rec.proc.poll() is None, rec.stderr()  # alive, and not stopped by the forged final
    assert rec.stop() == 0, rec.stderr()
    assert "Traceback" not in rec.stderr()
    line = rec.stdout()
    assert "bad input:" in line and "invalid payloads kept raw" in line, line
    recording = read_metadata(rec.log)["uavlink.recording"]
    assert int(recording["invalid"]) >= 10
    by_kind = json.loads(recording["invalid_by_kind"])
    assert by_kind["state"] >= 6 and by_kind["clock"] >= 2, by_kind
    assert int(recording["bad_clock_messages"]) >= 1  # the forged tick, recorded, not obeyed
    assert int(recording["bad_times"]) >= 1
    # Every message on a typed channel validates against its channel's schema; what did not
    # is kept raw on _invalid/<topic>; the sample after the attack is there.
    with open(rec.log, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if schema is not None and schema.name.startswith("uavlink.") and schema.name != "uavlink.AnyJSON":  # fmt: skip
                jsonschema.validate(json.loads(message.data), json.loads(schema.data))
            if channel.topic.startswith("_invalid/"):
                assert channel.message_encoding == "raw"
    states = [json.loads(m.data) for m in read_messages(rec.log, ["vehicle/1/state"])]
    assert states[-1]["seq"] == 6
    raw = list(read_messages(rec.log, ["_invalid/vehicle/1/state"]))
    assert NESTED_18KB in [m.data for m in raw]
