"""MAVLink 2 signing on both ends of a link and at the GCS bridge, in memory.

The codec checks a frame's signature before its timestamp counts (pymavlink's own check
records the timestamp first, so one forged frame could cut a stream off); replays are
refused; the agent's client checks even the frames it does not decode; the bridge drops
and counts a GCS's unsigned, wrongly signed and replayed frames and forwards signed ones
byte for byte; a vehicle's signing timestamps follow the wall clock it is given.
"""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink
from vehicle_helpers import Pair, command

from ground.bridge import Bridge
from uavlink.mavlink.client import COMPANION_LINK_ID, VehicleClient
from uavlink.mavlink.wire import (
    frame_signed,
    new_codec,
    pack_next,
    parse_datagram,
    signing_timestamp,
    verify_signed_frame,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(32)
GCS = ("127.0.0.1", 14550)
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def _heartbeat(codec: mavlink.MAVLink) -> bytes:
    return pack_next(
        codec, codec.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    )


def _forged_max_timestamp(genuine: bytes) -> bytes:
    """``genuine`` (a signed frame) with the largest timestamp and a signature that is wrong."""
    frame = bytearray(genuine)
    frame[-12:-6] = b"\xff" * 6
    return bytes(frame)


def _types(codec: mavlink.MAVLink, frame: bytes) -> list[str]:
    return [m.get_type() for m in parse_datagram(codec, frame)[0]]


def test_a_forged_timestamp_does_not_cut_the_stream_it_names() -> None:
    now = time.time()
    sender = new_codec(3, 191, signing_key=KEY, signing_link_id=1, signing_unix_s=now)
    first, second = _heartbeat(sender), _heartbeat(sender)
    forged = _forged_max_timestamp(_heartbeat(sender))

    receiver = new_codec(3, 1, signing_key=KEY, signing_unix_s=now)
    assert _types(receiver, first) == ["HEARTBEAT"]
    assert _types(receiver, forged) == ["BAD_DATA"]
    assert _types(receiver, second) == ["HEARTBEAT"]  # the stream still flows
    # pymavlink's own check (2.4.x) believes the forged timestamp before the signature
    stock = mavlink.MAVLink(None, 3, 1)
    stock.robust_parsing = True
    stock.signing.secret_key = KEY
    stock.signing.timestamp = signing_timestamp(now)
    assert [m.get_type() for m in stock.parse_buffer(first)] == ["HEARTBEAT"]
    stock.parse_buffer(forged)
    assert [m.get_type() for m in stock.parse_buffer(second)] == ["BAD_DATA"]


def test_replays_unsigned_and_wrongly_signed_frames_are_refused() -> None:
    now = time.time()
    sender = new_codec(255, 190, signing_key=KEY, signing_unix_s=now)
    frame = _heartbeat(sender)
    receiver = new_codec(1, 1, signing_key=KEY, signing_unix_s=now)
    assert frame_signed(frame) and verify_signed_frame(receiver, frame)
    assert not verify_signed_frame(receiver, frame)  # the same frame again: a replay
    assert _types(receiver, frame) == ["BAD_DATA"]
    unsigned = _heartbeat(new_codec(255, 190))
    wrong = _heartbeat(new_codec(254, 190, signing_key=OTHER_KEY, signing_unix_s=now))
    assert not frame_signed(unsigned) and not verify_signed_frame(receiver, unsigned)
    assert not verify_signed_frame(receiver, wrong)
    # a stream first heard over a minute after its frames were signed: a replay, refused
    old = _heartbeat(new_codec(250, 190, signing_key=KEY, signing_unix_s=now - 61))
    assert not verify_signed_frame(receiver, old)
    assert verify_signed_frame(receiver, _heartbeat(sender))


def test_the_agent_client_checks_the_frames_it_does_not_decode() -> None:
    now = time.time()
    vehicle = new_codec(3, 1, signing_key=KEY, signing_unix_s=now)
    client = VehicleClient(3, signing_key=KEY, signing_unix_s=now)
    attitude = vehicle.attitude_encode(20, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    assert client.receive(pack_next(vehicle, attitude), 1.0) == [] and client.last_heard == 1.0
    unsigned = new_codec(3, 1)
    for spoof in (
        pack_next(unsigned, attitude),
        pack_next(unsigned, unsigned.local_position_ned_encode(40, 9.0, 9.0, -9.0, 0, 0, 0)),
    ):
        assert client.receive(spoof, 2.0) == []
    assert client.bad_frames == 2 and client.last_heard == 1.0  # not heard: not the vehicle
    assert client.position_at(40) is None
    # in one datagram with the vehicle's frames, a spoofed one is refused on its own
    genuine = pack_next(vehicle, vehicle.local_position_ned_encode(60, 1.0, 2.0, -3.0, 0, 0, 0))
    spoofed = pack_next(unsigned, attitude)
    assert [m.get_type() for m in client.receive(spoofed + genuine, 3.0)] == ["LOCAL_POSITION_NED"]
    assert client.bad_frames == 3 and client.last_heard == 3.0
    assert client.receive(pack_next(vehicle, attitude) + spoofed, 4.0) == []
    assert client.bad_frames == 4 and client.last_heard == 4.0  # (heard: its first frame)
    # what the client sends is signed with its own link id
    sent = client.heartbeat()
    assert frame_signed(sent) and sent[-13] == COMPANION_LINK_ID


def test_vehicle_signing_timestamps_follow_the_wall_clock_given() -> None:
    pair = Pair(key=KEY, client_key=KEY)
    later = time.time() + 3600.0  # the vehicle's simulation time is far behind this
    frames = pair.endpoint.tick(1.0, pair.sim.telemetry(1.0), unix_s=later)
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert stamps and min(stamps) >= signing_timestamp(later)
    assert stamps == sorted(set(stamps))  # strictly increasing, frame by frame


def _signed_bridge() -> tuple[Bridge, mavlink.MAVLink]:
    now = time.time()
    bridge = Bridge(vehicles=[1, 2, 3], gcs=[GCS], signing_key=KEY, signing_unix_s=now)
    return bridge, new_codec(255, 190, signing_key=KEY, signing_unix_s=now)


def test_the_bridge_forwards_signed_gcs_frames_unchanged() -> None:
    bridge, gcs = _signed_bridge()
    frame = pack_next(gcs, command(2, ARM, 0))
    (route,) = bridge.from_gcs(GCS, frame, 0.0)
    assert route.frame == frame and route.vehicles == (2,)
    assert bridge.counters.bad_signature == 0 and bridge.signed
    # and a vehicle takes it: the signature survived the bridge
    pair = Pair(key=KEY, client_key=KEY)
    pair.endpoint.receive(route.frame, 0.0)
    assert pair.endpoint.counters.bad_signature == 0 and pair.endpoint.counters.frames == 1


def test_the_bridge_drops_and_counts_unsigned_wrong_and_replayed_gcs_frames() -> None:
    bridge, gcs = _signed_bridge()
    intruder = ("127.0.0.1", 40000)
    unsigned = pack_next(new_codec(255, 190), command(2, ARM, 0))
    wrong = pack_next(
        new_codec(255, 190, signing_key=OTHER_KEY, signing_unix_s=time.time()), command(2, ARM, 0)
    )
    genuine = pack_next(gcs, command(2, ARM, 1))
    assert bridge.from_gcs(GCS, genuine, 0.0)
    for frame in (unsigned, wrong, genuine):  # the last: a replay of a frame seen already
        assert bridge.from_gcs(intruder, frame, 0.1) == []
    c = bridge.counters
    assert c.bad_signature == 3 and c.frames_up == 1
    assert intruder not in bridge.peers  # nothing valid: not learned, gets no traffic
    # the same frames through a bridge without a key: routed (the vehicle is the check)
    plain = Bridge(vehicles=[1, 2, 3], gcs=[GCS])
    assert plain.from_gcs(intruder, unsigned, 0.0) and plain.counters.bad_signature == 0
