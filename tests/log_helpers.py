"""A recorded log made in-process: the recorder's own write path (``Recorder._write``) fed
samples shaped like Zenoh's, without a router (tests/protocol/test_recorder.py covers the
Zenoh side). Used by the Foxglove and `uavlink log` tests. And :func:`state_control_payloads`,
what two swarm logs are compared by."""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ground.recorder import Recorder, RecorderConfig
from uavlink.analysis.report import compute_report, load_run
from uavlink.bus.keys import parse_key, relative_topic
from uavlink.bus.messages import (
    Control,
    FormationCommand,
    GroundEvent,
    Obstacles,
    RunLog,
    Sphere,
    State,
    Status,
    encode,
)
from uavlink.bus.session import ZenohOptions, sim_time_attachment
from uavlink.engines.batch import run_batch
from uavlink.log.reader import read_messages
from uavlink.scenario import Scenario, load_scenario

JUNK_FRAME = b"\xfd\x20not a whole frame"  # recorded raw on vehicle 1's mavlink/down, not decoded


@dataclass
class _Bytes:
    raw: bytes

    def to_bytes(self) -> bytes:
        return self.raw


@dataclass
class _Sample:
    key_expr: str
    payload: _Bytes
    attachment: _Bytes | None


def _frames(sysid: int, t: float, codec: mavlink.MAVLink) -> list[tuple[str, bytes]]:
    ms = round(t * 1000)
    codec.srcSystem = sysid
    down = [
        mavlink.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3),
        mavlink.MAVLink_local_position_ned_message(ms, 10.0 * t, sysid, -3000.0, 160.0, 0, 0),
        mavlink.MAVLink_attitude_target_message(ms, 0, [1.0, 0, 0, 0], math.nan, 0, 0, 0.5),
    ]
    out = [("down", bytes(m.pack(codec))) for m in down]
    codec.srcSystem = 255
    up = mavlink.MAVLink_command_long_message(sysid, 1, 511, 0, 32, 100000, 0, 0, 0, 0, 0)
    out.append(("up", bytes(up.pack(codec))))
    return out


def make_recorded_log(path: Path, swarm: str = "fx", seconds: float = 1.0) -> dict[str, int]:
    """A short swarm-like recording of 2 vehicles; raw MAVLink frames sent, by topic/type."""
    config = RecorderConfig(zenoh=ZenohOptions(swarm=swarm), log_path=path)
    rec = Recorder(config, session=None)
    p = f"uavlink/{swarm}"
    codec = mavlink.MAVLink(None)
    sent: dict[str, int] = {}

    def put(key: str, payload: bytes, t: float | None) -> None:
        att = _Bytes(sim_time_attachment(t)) if t is not None else None
        rec._write(_Sample(key, _Bytes(payload), att))

    put(f"{p}/obstacles", encode(Obstacles(t=0.0, spheres=[Sphere(c=[500.0, 20.0, 3000.0], r=40.0)])), 0.0)  # fmt: skip
    offsets = {"1": [0.0, 0.0, 0.0], "2": [-50.0, 50.0, 0.0]}
    put(f"{p}/ground/formation", encode(FormationCommand(id=1, name="line", t_start=0.0, offsets=offsets, offsets_frame=offsets, p0=[0.0, 0.0, 3000.0], v0=[160.0, 0.0, 0.0])), 0.0)  # fmt: skip
    put(f"{p}/foxglove/tf", b'{"transforms": []}', 0.0)  # a derived topic: not recorded
    for k in range(round(seconds / 0.02) + 1):
        t = k * 0.02
        for sysid in (1, 2):
            pos = [160.0 * t - 50.0 * (sysid - 1), 50.0 * (sysid - 1), 3000.0 + t]
            put(f"{p}/vehicle/{sysid}/state", encode(State(sysid=sysid, seq=k, t=t, p=pos, v=[160.0, 0.0, 1.0])), t)  # fmt: skip
            ctl = Control(sysid=sysid, seq=k, t=t, formation_id=1, u=[0.0] * 3, u_G=[0.0] * 3, u_O=[0.0] * 3, u_R=[0.0] * 3, u_achieved=[0.0] * 3, phi=0.3, L=9.8, T=1.0, saturation=0, saturated=[])  # fmt: skip
            put(f"{p}/vehicle/{sysid}/control", encode(ctl), t)
            if k % 5 == 0:
                for direction, frame in _frames(sysid, t, codec):
                    topic = f"{p}/vehicle/{sysid}/mavlink/{direction}"
                    put(topic, frame, t)
                    name = codec.decode(bytearray(frame)).get_type()
                    decoded = f"{relative_topic(topic)}/{name}"  # (a log's topics hold no swarm)
                    sent[decoded] = sent.get(decoded, 0) + 1
    # What the Log panel's lines come from (foxglove/log): a vehicle's STATUSTEXT, an
    # agent's status with an error, a ground event, a launcher's warning.
    codec.srcSystem = 2
    text = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING, b"setpoint stale")
    put(f"{p}/vehicle/2/mavlink/down", bytes(text.pack(codec)), 0.5)
    sent["vehicle/2/mavlink/down/STATUSTEXT"] = 1
    status = Status(sysid=1, seq=3, t=0.6, formation_id=1, mode="OFFBOARD", errors=["neighbour 2 silent"])  # fmt: skip
    put(f"{p}/vehicle/1/status", encode(status), 0.6)
    put(f"{p}/ground/event", encode(GroundEvent(t=0.7, kind="lost", sysid=2, detail="agent lost")), 0.7)  # fmt: skip
    warning = RunLog(t=0.8, level="WARNING", name="uavlink.bus.lockstep", message="participant agent 2 lost at tick 40", file="lockstep.py", line=503)  # fmt: skip
    put(f"{p}/run/log", encode(warning), 0.8)
    put(f"{p}/vehicle/1/mavlink/down", JUNK_FRAME, 1.0)  # recorded raw, not decoded
    rec.close()
    return sent


def state_control_payloads(path: Path) -> dict[tuple[int | None, str], list[bytes]]:
    """The ``state`` and ``control`` payloads of a log per (vehicle, kind), in log order
    (topics differ by the swarm name; the payloads of two deterministic runs do not)."""
    out: dict[tuple[int | None, str], list[bytes]] = defaultdict(list)
    for msg in read_messages(path):
        parsed = parse_key(msg.topic)
        if parsed is not None and parsed.kind in ("state", "control"):
            out[(parsed.sysid, parsed.kind)].append(msg.data)
    return out


class BatchLogs:
    """Scenarios flown by the batch engine as ``uavlink run --engine batch`` flies them, each
    once (keyed by its name, text, seed and duration), and their reports: the session's
    ``batch_logs`` fixture (tests/conftest.py)."""

    def __init__(self, tmp_path_factory: pytest.TempPathFactory) -> None:
        self._tmp = tmp_path_factory
        self._logs: dict[tuple[str, str, int, float, bool], Path] = {}
        self._reports: dict[Path, dict] = {}

    def log(self, scenario: Scenario | str, *, mavlink: bool = True) -> Path:
        """The log of ``scenario`` (a bundled name or a Scenario), flown on first use;
        ``mavlink`` as ``uavlink run --engine batch [--no-mavlink]``."""
        sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
        key = (sc.name, sc.text, sc.seed, sc.duration_s, mavlink)
        if key not in self._logs:
            path = self._tmp.mktemp(sc.name.removeprefix("paper-")) / f"{sc.name}.mcap"
            run_batch(sc, str(path), mavlink=mavlink)
            self._logs[key] = path
        return self._logs[key]

    def report(self, scenario: Scenario | str) -> dict:
        """``uavlink report``'s figures of :meth:`log`'s log (without MAVLink: the same)."""
        path = self.log(scenario, mavlink=False)
        if path not in self._reports:
            self._reports[path] = compute_report(load_run(path))
        return self._reports[path]
