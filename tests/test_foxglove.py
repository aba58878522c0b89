"""Foxglove channels and decoded MAVLink channels, in batch and recorded logs (docs/foxglove.md).

The recorded log is made in-process: the recorder's own write path (``Recorder._write``)
is fed samples shaped like Zenoh's, without a router (tests/test_recorder.py covers the
Zenoh side).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from oracles.frames import matrix_from_quaternion
from pymavlink.dialects.v20 import common as mavlink

from uavlink.bus.messages import Control, FormationCommand, Obstacles, Sphere, State, encode
from uavlink.bus.session import ZenohOptions, sim_time_attachment
from uavlink.core.airframe import load_airframe
from uavlink.engines.batch import run_batch
from uavlink.ground.recorder import Recorder, RecorderConfig
from uavlink.log.foxglove import (
    FRAME_TRANSFORMS,
    HOME,
    LOCATION_FIX,
    SCENE_UPDATE,
    VehicleSample,
    attitude_enu,
    frame_transforms,
    location,
    location_fix,
    schema_data,
)
from uavlink.log.mavlink_json import mavlink_json_schema
from uavlink.log.parser import ChannelInfo
from uavlink.log.reader import read_messages, scan_log
from uavlink.mavlink.params import VehicleSettings
from uavlink.mavlink.telemetry import global_position
from uavlink.scenario import load_scenario

_JUNK = b"\xfd\x20not a whole frame"
DATA = Path(__file__).resolve().parents[1] / "uavlink" / "data" / "foxglove"
FOXGLOVE = {FRAME_TRANSFORMS: "FrameTransforms.json", SCENE_UPDATE: "SceneUpdate.json", LOCATION_FIX: "LocationFix.json"}  # fmt: skip


# -- a recorded log without a router ------------------------------------------------------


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
                    sent[f"{topic}/{name}"] = sent.get(f"{topic}/{name}", 0) + 1
    put(f"{p}/vehicle/1/mavlink/down", _JUNK, 1.0)  # recorded raw, not decoded
    rec.close()
    return sent


@pytest.fixture(scope="module")
def batch_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fxb") / "batch.mcap"
    run_batch(load_scenario("paper-fig6").replace(duration_s=3.0), str(path))
    return path


@pytest.fixture(scope="module")
def recorded_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, int]]:
    path = tmp_path_factory.mktemp("fxr") / "rec.mcap"
    return path, make_recorded_log(path)


# -- helpers --------------------------------------------------------------------------------


def _foxglove_channels(path: Path) -> dict[str, ChannelInfo]:
    scan = scan_log(path)
    assert scan.complete, scan.problems
    return {t: c for t, c in scan.channels.items() if c.schema_name.startswith("foxglove.")}


def _validate_all(path: Path, channels: dict[str, ChannelInfo]) -> dict[str, list[dict]]:
    validators = {
        t: jsonschema.Draft202012Validator(json.loads(c.schema_data)) for t, c in channels.items()
    }
    out: dict[str, list[dict]] = {}
    for msg in read_messages(path, list(channels)):
        data = json.loads(msg.data)
        validators[msg.topic].validate(data)
        out.setdefault(msg.topic, []).append(data | {"_log_time_ns": msg.log_time_ns})
    return out


def _check_schemas_are_foxglove(channels: dict[str, ChannelInfo]) -> None:
    for topic, ch in channels.items():
        assert ch.schema_name in FOXGLOVE, topic
        assert ch.schema_encoding == "jsonschema" and ch.message_encoding == "json"
        assert ch.schema_data == (DATA / FOXGLOVE[ch.schema_name]).read_bytes()
        assert json.loads(ch.schema_data)["title"] == ch.schema_name


# -- the shipped schemas are Foxglove's -------------------------------------------------------


def test_shipped_schemas_define_what_foxglove_defines() -> None:
    tf = json.loads(schema_data(FRAME_TRANSFORMS))
    assert tf["title"] == "foxglove.FrameTransforms" and tf["required"] == ["transforms"]
    item = tf["properties"]["transforms"]["items"]
    assert item["title"] == "foxglove.FrameTransform"
    assert set(item["required"]) >= {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}  # fmt: skip
    assert item["properties"]["rotation"]["required"] == ["x", "y", "z", "w"]
    assert item["properties"]["timestamp"]["properties"]["nsec"]["maximum"] == 999_999_999
    scene = json.loads(schema_data(SCENE_UPDATE))
    assert scene["title"] == "foxglove.SceneUpdate"
    entity = scene["properties"]["entities"]["items"]
    assert entity["title"] == "foxglove.SceneEntity"
    assert {"id", "frame_id", "frame_locked", "arrows", "spheres", "lines", "cubes"} <= set(entity["required"])  # fmt: skip
    line_types = entity["properties"]["lines"]["items"]["properties"]["type"]["oneOf"]
    assert {o["title"]: o["const"] for o in line_types}["LINE_STRIP"] == 0
    fix = json.loads(schema_data(LOCATION_FIX))
    assert fix["title"] == "foxglove.LocationFix"
    assert {"latitude", "longitude", "altitude", "position_covariance_type"} <= set(fix["required"])
    for name, file in FOXGLOVE.items():
        assert schema_data(name) == (DATA / file).read_bytes()
        assert json.loads((DATA / file).read_bytes())["$comment"].startswith("Generated by https://github.com/foxglove/")  # fmt: skip


# -- batch logs -----------------------------------------------------------------------------


def test_batch_log_foxglove_messages_validate_against_their_own_schemas(batch_log: Path) -> None:
    channels = _foxglove_channels(batch_log)
    assert set(channels) == {
        "uavlink/batch/foxglove/tf",
        "uavlink/batch/foxglove/scene",
        *(f"uavlink/batch/vehicle/{i}/fix" for i in (1, 2, 3)),
    }
    _check_schemas_are_foxglove(channels)
    msgs = _validate_all(batch_log, channels)
    tfs = msgs["uavlink/batch/foxglove/tf"]
    assert len(tfs) == 31  # 10 Hz over 0..3 s
    for m in tfs:
        assert [t["child_frame_id"] for t in m["transforms"]] == ["uav1", "uav2", "uav3"]
        ts = m["transforms"][0]["timestamp"]
        assert ts["sec"] * 1_000_000_000 + ts["nsec"] == m["_log_time_ns"]
    scene = msgs["uavlink/batch/foxglove/scene"][-1]
    ids = {e["id"] for e in scene["entities"]}
    assert {"uav1", "uav2", "uav3", "slot/uav1", "trail/uav1"} <= ids
    assert sum(i.startswith("obstacle/") for i in ids) == len(load_scenario("paper-fig6").obstacles)
    assert len(msgs["uavlink/batch/vehicle/2/fix"]) == 7  # with the scene: 2 Hz over 0..3 s


def test_batch_frames_match_the_logged_states(batch_log: Path) -> None:
    states = {}
    for msg in read_messages(batch_log, ["uavlink/batch/vehicle/2/state"]):
        states[msg.log_time_ns] = json.loads(msg.data)
    checked = 0
    for msg in read_messages(batch_log, ["uavlink/batch/foxglove/tf"]):
        s = states[msg.log_time_ns]
        tr = json.loads(msg.data)["transforms"][1]
        assert tr["child_frame_id"] == "uav2"
        assert (tr["translation"]["x"], tr["translation"]["y"], tr["translation"]["z"]) == (s["p"][1], s["p"][0], s["p"][2])  # fmt: skip
        q = tr["rotation"]
        forward = matrix_from_quaternion(np.array([q["w"], q["x"], q["y"], q["z"]]))[:, 0]
        v = np.array([s["v"][1], s["v"][0], s["v"][2]])
        np.testing.assert_allclose(forward, v / np.linalg.norm(v), atol=1e-9)
        checked += 1
    assert checked == 31


# -- recorded logs ----------------------------------------------------------------------------


def test_recorded_log_foxglove_messages_validate(recorded_log: tuple[Path, dict[str, int]]) -> None:
    path, _ = recorded_log
    channels = _foxglove_channels(path)
    assert set(channels) == {"uavlink/fx/foxglove/tf", "uavlink/fx/foxglove/scene", "uavlink/fx/vehicle/1/fix", "uavlink/fx/vehicle/2/fix"}  # fmt: skip
    _check_schemas_are_foxglove(channels)
    msgs = _validate_all(path, channels)
    assert len(msgs["uavlink/fx/foxglove/tf"]) == 11
    last = msgs["uavlink/fx/foxglove/scene"][-1]
    by_id = {e["id"]: e for e in last["entities"]}
    # The slot of vehicle 2 at t = 1 s: p0 + v0 t + d_2 (model) → ENU.
    slot = by_id["slot/uav2"]["cubes"][0]["pose"]["position"]
    assert (slot["x"], slot["y"], slot["z"]) == pytest.approx((50.0, 160.0 - 50.0, 3000.0))
    obstacle = by_id["obstacle/1"]["spheres"][0]
    assert obstacle["size"]["x"] == 80.0 and obstacle["pose"]["position"]["x"] == 20.0
    assert by_id["uav1"]["frame_id"] == "uav1" and by_id["uav1"]["frame_locked"] is True
    assert len(by_id["trail/uav1"]["lines"][0]["points"]) >= 2
    # The bank from the recorded control samples is in the attitude: the left wing is up.
    q = msgs["uavlink/fx/foxglove/tf"][-1]["transforms"][0]["rotation"]
    left = matrix_from_quaternion(np.array([q["w"], q["x"], q["y"], q["z"]]))[:, 1]
    assert left[2] == pytest.approx(math.sin(0.3), abs=0.01)
    # The sample published on a derived topic was not recorded next to the derived one.
    assert all(
        m.schema == FRAME_TRANSFORMS for m in read_messages(path, ["uavlink/fx/foxglove/tf"])
    )


def test_decoded_mavlink_channels(recorded_log: tuple[Path, dict[str, int]]) -> None:
    path, sent = recorded_log
    scan = scan_log(path)
    decoded = {
        t: c for t, c in scan.channels.items() if c.schema_name.startswith("uavlink.mavlink.")
    }
    assert {t: scan.message_counts[t] for t in decoded} == sent
    assert "uavlink/fx/vehicle/2/mavlink/down/LOCAL_POSITION_NED" in decoded
    assert "uavlink/fx/vehicle/1/mavlink/up/COMMAND_LONG" in decoded
    raw = {}
    for msg in read_messages(path):
        if msg.message_encoding == "mavlink2":
            raw.setdefault(msg.topic, []).append(msg)
    codec = mavlink.MAVLink(None)
    for topic, ch in decoded.items():
        schema = json.loads(ch.schema_data)
        assert schema["title"] == ch.schema_name == "uavlink.mavlink." + topic.rsplit("/", 1)[1]
        validator = jsonschema.Draft202012Validator(schema)
        frames = [
            (m.log_time_ns, codec.decode(bytearray(m.data)).to_dict())
            for m in raw[topic.rsplit("/", 1)[0]]
            if m.data != _JUNK
        ]
        frames = [f for f in frames if f[1]["mavpackettype"] == topic.rsplit("/", 1)[1]]
        got = [(m.log_time_ns, json.loads(m.data)) for m in read_messages(path, [topic])]
        assert [g[0] for g in got] == [f[0] for f in frames]
        for (_, data), (_, expect) in zip(got, frames, strict=True):
            validator.validate(data)
            expect = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in expect.items()}  # fmt: skip
            assert data == expect
    with pytest.raises(jsonschema.ValidationError):  # the generated schemas do constrain
        jsonschema.validate({"mavpackettype": "HEARTBEAT", "type": 300}, json.loads(decoded["uavlink/fx/vehicle/1/mavlink/down/HEARTBEAT"].schema_data))  # fmt: skip
    target = [json.loads(m.data) for m in read_messages(path, ["uavlink/fx/vehicle/1/mavlink/down/ATTITUDE_TARGET"])]  # fmt: skip
    assert target[0]["body_roll_rate"] is None and target[0]["thrust"] == 0.5
    for message_type in mavlink.mavlink_map.values():  # every message of the dialect
        jsonschema.Draft202012Validator.check_schema(mavlink_json_schema(message_type))


# -- conversions ------------------------------------------------------------------------------


def test_enu_conversion_of_a_known_state() -> None:
    east = VehicleSample(7, 1.5, (100.0, 200.0, 300.0), (0.0, 50.0, 0.0))
    tf = frame_transforms([east], 1_500_000_000)["transforms"][0]
    assert tf["parent_frame_id"] == "world" and tf["child_frame_id"] == "uav7"
    assert tf["translation"] == {"x": 200.0, "y": 100.0, "z": 300.0}
    assert tf["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    r = tf["rotation"]  # flying east = ENU +x: identity
    assert (r["x"], r["y"], r["z"], r["w"]) == pytest.approx((0.0, 0.0, 0.0, 1.0), abs=1e-12)
    # Flying north = ENU +y: 90° about z (x, y, z, w).
    s = math.sqrt(0.5)
    assert attitude_enu(0.0, 0.0) == pytest.approx((0.0, 0.0, s, s), abs=1e-12)
    # Climbing 30° toward north-east, banked 20° right: forward along v, left wing up.
    chi, gamma, phi = math.radians(45), math.radians(30), math.radians(20)
    x, y, z, w = attitude_enu(chi, gamma, phi)
    m = matrix_from_quaternion(np.array([w, x, y, z]))
    v_model = np.array([math.cos(chi) * math.cos(gamma), math.sin(chi) * math.cos(gamma), math.sin(gamma)])  # fmt: skip
    np.testing.assert_allclose(m[:, 0], [v_model[1], v_model[0], v_model[2]], atol=1e-12)
    assert m[2, 1] == pytest.approx(math.cos(gamma) * math.sin(phi))
    fix = location_fix(east, 1_500_000_000)
    assert fix["heading"] == pytest.approx(math.pi / 2)
    assert fix["velocity"] == {"x": 50.0, "y": 0.0, "z": 0.0}


def test_location_is_the_vehicles_global_position() -> None:
    settings = VehicleSettings(airframe=load_airframe())
    assert (HOME.lat_deg, HOME.lon_deg, HOME.alt_m) == (47.397742, 8.545594, 0.0)
    for p in ((0.0, 0.0, 0.0), (1234.5, -678.9, 3000.0), (-5e4, 9e4, 12.0)):
        assert location(p) == global_position(settings, [*p, 0.0, 0.0, 0.0])


def test_layout_file_refers_to_topics_and_fields_of_a_batch_log(batch_log: Path) -> None:
    """docs/foxglove-layout.json (not loadable here: no display) at least names what a
    batch log has: every 3-D topic is a channel, and every plot path is a topic plus a
    field path that resolves in that topic's messages. Topic names are of the unquoted
    form of Foxglove's message-path grammar ([a-zA-Z0-9_/-]+)."""
    layout = json.loads((Path(__file__).parents[1] / "docs" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    topics = set(scan_log(batch_log).channels)
    samples = {m.topic: json.loads(m.data) for m in read_messages(batch_log)}
    three_d = [p for name, p in panels.items() if name.startswith("3D!")]
    assert three_d
    for panel in three_d:
        assert set(panel["topics"]) <= topics
    paths = [
        p["value"] for name, cfg in panels.items() if name.startswith("Plot!") for p in cfg["paths"]
    ]
    assert paths
    for path in paths:
        topic, _, field_path = path.partition(".")
        assert re.fullmatch(r"[a-zA-Z0-9_/-]+", topic), path
        assert topic in topics, path
        value: object = samples[topic]
        for name, index in re.findall(r"([a-zA-Z_]\w*)(?:\[(\d+)\])?", field_path):
            assert isinstance(value, dict) and name in value, path
            value = value[name]
            if index:
                assert isinstance(value, list), path
                value = value[int(index)]
        assert isinstance(value, (int, float)), path
    assert {p["first"] for p in (layout["layout"]["first"], layout["layout"]["second"])} <= set(
        panels
    )
