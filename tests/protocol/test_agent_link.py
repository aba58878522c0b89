"""The agent's MAVLink link to its vehicle: every frame carries the next sequence number
(pymavlink's own loss counter reads zero), closing it while other threads still send
is safe (sends after close are no-ops, never ``OSError: Bad file descriptor``), and once
the reader hands the sockets over, a wait reads its socket itself."""

from __future__ import annotations

import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from vehicle_helpers import FRAME_DAMAGES, damaged_frame

from uavlink.mavlink.wire import reset_parser
from uavlink.process.ports import free_udp_base
from vehicles.agent_link import LinkReader, VehicleLink


def _heartbeat(link: VehicleLink) -> mavlink.MAVLink_message:
    return link.codec.heartbeat_encode(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
    )


def _receive(gcs: mavutil.mavfile, count: int) -> int:
    received = 0
    deadline = time.monotonic() + 30
    while received < count and time.monotonic() < deadline:
        if gcs.recv_match(blocking=True, timeout=1.0) is not None:
            received += 1
    return received


def test_agent_frames_carry_incrementing_sequence_numbers() -> None:
    port = free_udp_base([0])
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    link = VehicleLink(7, ("127.0.0.1", port))
    # Bursts small enough for the receive buffer, past one wrap of the 8-bit sequence; two
    # threads at once, as the tick loop and the heartbeat thread send.
    bursts, per_thread, threads = 8, 20, 2
    try:
        for _ in range(bursts):
            workers = [
                threading.Thread(
                    target=lambda: [link.send(_heartbeat(link)) for _ in range(per_thread)]
                )
                for _ in range(threads)
            ]
            for w in workers:
                w.start()
            for w in workers:
                w.join(timeout=30)
            assert _receive(gcs, per_thread * threads) == per_thread * threads
        link.send(
            link.codec.command_long_encode(7, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0)
        )  # fmt: skip
        assert _receive(gcs, 1) == 1
        assert gcs.mav_count == bursts * per_thread * threads + 1
        assert gcs.mav_loss == 0  # pymavlink counts a jump in seq as lost frames
        assert gcs.packet_loss() == 0.0
    finally:
        link.close()
        gcs.close()


def test_closing_the_link_while_threads_send_is_safe() -> None:
    port = free_udp_base([0])
    sink = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    errors: list[BaseException] = []
    closed = threading.Event()
    after_close = [0] * 4
    for _ in range(20):  # every round: senders before, during and well after the close
        link = VehicleLink(7, ("127.0.0.1", port))
        frame = _heartbeat(link).pack(mavlink.MAVLink(None, 255, 190))
        closed.clear()
        started = threading.Barrier(len(after_close) + 1)

        def hammer(
            i: int,
            link: VehicleLink = link,
            frame: bytes = frame,
            started: threading.Barrier = started,
        ) -> None:
            try:
                started.wait()
                while after_close[i] < 50:
                    if i % 2:
                        link.forward(frame)  # a Zenoh callback forwarding a GCS frame
                    else:
                        link.send(_heartbeat(link))  # the heartbeat thread, the tick loop
                    if closed.is_set():
                        after_close[i] += 1
            except BaseException as exc:  # what the test is about
                errors.append(exc)

        workers = [threading.Thread(target=hammer, args=(i,)) for i in range(len(after_close))]
        for w in workers:
            w.start()
        started.wait()
        link.close()
        closed.set()
        for w in workers:
            w.join(timeout=30)
        assert not any(w.is_alive() for w in workers)
        assert errors == []
        assert all(n == 50 for n in after_close)  # each sent 50 times after close, quietly
        after_close[:] = [0] * len(after_close)
    sink.close()


def test_the_sans_io_client_reads_what_an_endpoint_says_and_sends_in_sequence() -> None:
    """The agent's client against a vehicle endpoint in memory: it reads the airframe from
    the parameters, an ACK, the mode and the positions, and its frames are consecutive."""
    from vehicle_helpers import Pair

    from uavlink.mavlink.client import VehicleClient
    from uavlink.mavlink.params import AIRFRAME_PARAM_IDS
    from uavlink.mavlink.states import Mode

    pair = Pair()
    client = VehicleClient(1)
    sent: list[bytes] = []

    def exchange(frame: bytes, now: float) -> None:
        sent.append(frame)
        pair.endpoint.receive(frame, pair.t)
        for event in pair.endpoint.next_events():
            pair.sim.handle(event)
        for reply in pair.endpoint.data_to_send():
            client.receive(reply, now)

    exchange(client.param_request_list(), 0.0)
    for _ in range(5):  # the listing drains over ticks
        for frame in pair.endpoint.tick(pair.t, pair.sim.telemetry(pair.t)):
            client.receive(frame, 0.1)
    airframe = client.airframe()
    assert airframe is not None
    for name in AIRFRAME_PARAM_IDS:  # REAL32 on the wire
        assert getattr(airframe, name) == pytest.approx(getattr(pair.settings.airframe, name))
    interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    exchange(client.command_long(interval, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000), 0.2)
    assert client.acks[interval] == mavlink.MAV_RESULT_ACCEPTED
    exchange(client.set_attitude_target(0, [1.0, 0.0, 0.0, 0.0], 0.5), 0.3)
    exchange(client.set_mode(Mode.OFFBOARD), 0.3)
    assert client.acks[mavlink.MAV_CMD_DO_SET_MODE] == mavlink.MAV_RESULT_ACCEPTED
    exchange(client.request_message(mavlink.MAVLINK_MSG_ID_HEARTBEAT), 0.3)
    for _ in range(3):
        pair.sim.advance(pair.period_s)
        pair.t = round(pair.t + pair.period_s, 9)
        for frame in pair.endpoint.tick(pair.t, pair.sim.telemetry(pair.t)):
            client.receive(frame, 0.4)
    assert client.offboard and client.heartbeats >= 1
    assert client.position_at(60) is not None and client.moved_past(40)
    newest = client.newest_position_at(80, 1000)  # the tick after: late, not lost
    assert newest is not None and newest[0] == 60
    assert client.newest_position_at(1060, 1000) is not None  # 1 s of simulation time old
    assert client.newest_position_at(1061, 1000) is None  # older: the vehicle is gone
    assert client.bad_frames == 0
    assert [frame[4] for frame in sent] == list(range(len(sent)))  # MAVLink 2 seq byte


def test_the_client_decodes_only_what_it_reads() -> None:
    """Streams the agent ignores (ATTITUDE, VFR_HUD, …) are heard, not decoded: they leave
    no message and no wake-up, while a LOCAL_POSITION_NED and a STATUSTEXT are read, signed
    or not; a datagram of several frames (a vehicle's tick) is read frame by frame, and one
    that is not a whole sequence of frames is parsed whole."""
    from uavlink.mavlink.client import READ_MESSAGES, VehicleClient
    from uavlink.mavlink.wire import new_codec, pack_next, single_frame

    key = bytes(range(32))
    for signing_key in (None, key):
        vehicle = new_codec(3, 1, signing_key=signing_key, signing_unix_s=1.8e9)
        client = VehicleClient(3, signing_key=signing_key, signing_unix_s=1.8e9)
        attitude = pack_next(vehicle, vehicle.attitude_encode(20, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
        position = pack_next(
            vehicle, vehicle.local_position_ned_encode(20, 1.0, 2.0, -3.0, 4.0, 5.0, -6.0)
        )
        text = pack_next(vehicle, vehicle.statustext_encode(6, b"hello"))
        assert single_frame(attitude) and single_frame(position)
        assert not single_frame(attitude + position) and not single_frame(attitude[:-1])
        assert mavlink.MAVLINK_MSG_ID_ATTITUDE not in READ_MESSAGES
        assert client.receive(attitude, 1.0) == [] and client.last_heard == 1.0
        assert [m.get_type() for m in client.receive(position, 2.0)] == ["LOCAL_POSITION_NED"]
        assert client.position_at(20) == ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
        assert [m.get_type() for m in client.receive(text, 3.0)] == ["STATUSTEXT"]
        # (new frames: a signed frame seen before is a replay, refused)
        pair = [pack_next(vehicle, vehicle.attitude_encode(40, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
                pack_next(vehicle, vehicle.local_position_ned_encode(40, 1, 2, -3, 4, 5, -6))]  # fmt: skip
        both = client.receive(pair[0] + pair[1], 4.0)
        assert [m.get_type() for m in both] == ["LOCAL_POSITION_NED"] and client.last_heard == 4.0
        assert client.position_at(40) == ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
        assert client.receive(pack_next(vehicle, vehicle.attitude_encode(60, 0, 0, 0, 0, 0, 0))
                              + pack_next(vehicle, vehicle.attitude_encode(80, 0, 0, 0, 0, 0, 0)),
                              5.0) == [] and client.last_heard == 5.0  # fmt: skip
        assert client.bad_frames == 0
        # a frame and bytes that are no frame: the parser takes the datagram, as before
        late = pack_next(vehicle, vehicle.local_position_ned_encode(100, 7, 8, -9, 0, 0, 0))
        assert [m.get_type() for m in client.receive(late + b"\x00\x01", 6.0)] == [
            "LOCAL_POSITION_NED"
        ]
        assert client.position_at(100) == ([7.0, 8.0, 9.0], [0.0, 0.0, 0.0])


@settings(max_examples=60, deadline=None)
@given(
    values=st.lists(st.floats(width=32) | st.just(0.0), min_size=6, max_size=6),
    stamp=st.integers(0, 2**32 - 1),
    signed=st.booleans(),
    source=st.sampled_from([3, 4]),
    # (an unknown id makes it no position: the skip path, checked in the signing tests)
    damage=st.sampled_from([d for d in FRAME_DAMAGES if d != "unknown id"]),
)
def test_a_position_is_read_as_pymavlink_reads_it(
    values: list[float], stamp: int, signed: bool, source: int, damage: str
) -> None:
    """The client's LOCAL_POSITION_NED without the parser against the parser itself: the
    same sample taken or refused, the same bad frames counted (trailing zeros dropped by
    MAVLink 2, NaN and infinities, another system's, a bad CRC, odd flags, a forgery)."""
    from uavlink.mavlink.client import VehicleClient
    from uavlink.mavlink.wire import new_codec, pack_next

    key = bytes(range(32)) if signed else None
    vehicle = new_codec(source, 1, signing_key=key, signing_unix_s=1.8e9)
    frame = damaged_frame(
        pack_next(vehicle, vehicle.local_position_ned_encode(stamp, *values)), damage
    )
    fast = VehicleClient(3, signing_key=key, signing_unix_s=1.8e9)
    parsed = VehicleClient(3, signing_key=key, signing_unix_s=1.8e9)
    got = fast.receive(frame, 1.0)
    reset_parser(parsed.codec)  # (pymavlink's parser itself, byte by byte)
    want = [m for m in parsed.codec.parse_buffer(frame) or [] if parsed._take(m)]
    assert [m.get_type() for m in got] == [m.get_type() for m in want]
    # (by repr: a NaN field, which both refuse as a sample, is never == another NaN)
    assert [repr(m.to_dict()) for m in got] == [repr(m.to_dict()) for m in want]
    assert fast.positions == parsed.positions and fast.newest_ms == parsed.newest_ms
    assert fast.bad_frames == parsed.bad_frames


def test_a_wait_for_telemetry_ends_once_the_vehicle_is_gone() -> None:
    """A vehicle that never answers: ``wait_position`` waits its timeout, unless ``gone()``
    says the vehicle's liveliness token went away; then it ends with nothing, at once."""
    port = free_udp_base([0])
    silent = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    link = VehicleLink(7, ("127.0.0.1", port))
    gone = threading.Event()
    got: list[object] = []
    try:
        assert link.wait_position(1000, 0.2) is None  # nothing: the timeout
        waiter = threading.Thread(
            target=lambda: got.append(link.wait_position(1000, 3600.0, gone=gone.is_set)),
            daemon=True,
        )
        waiter.start()
        gone.set()  # the token went away while it waits an hour
        waiter.join(60.0)
        assert not waiter.is_alive() and got == [None]
    finally:
        link.close()
        silent.close()


def test_after_the_hand_over_a_wait_reads_its_socket_and_the_heartbeats_go_on() -> None:
    """The tick loop takes the reading over (LinkReader.hand_over): the reader's thread
    reads no datagram any more (one sent is still unread a while later) but still sends
    the 1 Hz HEARTBEAT; wait_position reads the socket itself and finds the sample."""
    port = free_udp_base([0])
    vehicle = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", dialect="common", source_system=7, source_component=1
    )
    reader = LinkReader()
    link = VehicleLink(7, ("127.0.0.1", port), reader=reader)
    stop = threading.Event()
    try:
        link.start_heartbeat(stop)
        reader.hand_over()
        assert reader.direct
        beat = vehicle.recv_match(type="HEARTBEAT", blocking=True, timeout=10.0)
        assert beat is not None and beat.get_srcSystem() == 7  # (and the vehicle knows us)
        vehicle.mav.local_position_ned_send(1000, 1.0, 2.0, -3.0, 4.0, 5.0, -6.0)  # (NED)
        time.sleep(0.5)
        with link.cond:
            assert link.client.position_at(1000) is None  # nobody has read it
        assert link.wait_position(1000, 10.0) == ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
        assert link.wait_position(2000, 0.2) is None  # nothing more: the timeout
    finally:
        stop.set()
        link.close()
        reader.stop()
        vehicle.close()
