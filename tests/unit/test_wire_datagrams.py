"""A vehicle's frames into datagrams and out again (uavlink.mavlink.wire: ``datagrams_of``,
``split_frames``; docs/vehicle.md "Datagrams"): whole frames in order, no datagram past
its limit that need not be, and a datagram that is not a sequence of frames left whole."""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink
from vehicle_helpers import FRAME_DAMAGES, damaged_frame

from uavlink.mavlink.wire import (
    MAX_COALESCED_BYTES,
    datagrams_of,
    new_codec,
    pack_next,
    parse_datagram,
    reset_parser,
    single_frame,
    split_frames,
)


@st.composite
def _frame(draw: st.DrawFn) -> bytes:
    """A MAVLink 2 frame's bytes as its header sizes them (signed or not): what the split
    reads; the CRC and the signature are not its business."""
    length = draw(st.integers(0, 255))
    signed = draw(st.booleans())
    head = bytes([0xFD, length, int(signed), 0]) + draw(st.binary(min_size=6, max_size=6))
    return head + draw(
        st.binary(min_size=length + 2 + 13 * signed, max_size=length + 2 + 13 * signed)
    )


@given(frames=st.lists(_frame(), max_size=30))
def test_frames_come_back_whole_and_in_order(frames: list[bytes]) -> None:
    datagrams = datagrams_of(frames)
    assert [f for d in datagrams for f in split_frames(d) or [None]] == frames
    assert all(single_frame(f) for f in frames)
    for d in datagrams:
        assert len(d) <= MAX_COALESCED_BYTES or single_frame(d)
    # as few as the limit allows: no two neighbours would fit in one
    for a, b in itertools.pairwise(datagrams):
        assert len(a) + len(b) > MAX_COALESCED_BYTES


def test_a_tick_of_telemetry_is_one_datagram_that_pymavlink_reads() -> None:
    vehicle = new_codec(4, 1, signing_key=bytes(range(32)), signing_unix_s=1.8e9)
    frames = [
        pack_next(vehicle, vehicle.local_position_ned_encode(20, 1, 2, -3, 4, 5, -6)),
        pack_next(vehicle, vehicle.attitude_encode(20, 0.1, 0.2, 0.3, 0, 0, 0)),
        pack_next(vehicle, vehicle.vfr_hud_encode(150.0, 150.0, 90, 50, 3000.0, 0.0)),
    ]
    (datagram,) = datagrams_of(frames)
    assert datagram == b"".join(frames)
    reader = mavlink.MAVLink(None)
    reader.robust_parsing = True
    types = [m.get_type() for m in reader.parse_buffer(datagram) or []]
    assert types == ["LOCAL_POSITION_NED", "ATTITUDE", "VFR_HUD"]


@given(frames=st.lists(_frame(), min_size=1, max_size=5), data=st.data())
def test_what_is_not_a_sequence_of_frames_is_not_split(
    frames: list[bytes], data: st.DataObject
) -> None:
    whole = b"".join(frames)
    cut = data.draw(st.integers(1, len(frames[-1]) - 1))  # inside the last frame
    assert split_frames(whole[:-cut]) is None
    assert split_frames(whole + b"\x00") is None  # (a trailing byte that starts no frame)
    assert split_frames(b"\xfe" + whole) is None  # (a MAVLink 1 magic first)
    assert split_frames(b"") == []


_MESSAGES = (
    lambda c: c.local_position_ned_encode(20, 1.0, 2.0, -3.0, 4.0, 5.0, -6.0),
    lambda c: c.set_attitude_target_encode(20, 4, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5),
    lambda c: c.heartbeat_encode(1, 0, 0, 0, 4),
    lambda c: c.statustext_encode(6, b"hello"),
    lambda c: c.param_set_encode(4, 1, b"SR0_EXTRA1", 4.0, 9),
    lambda c: c.command_long_encode(4, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
)


@settings(max_examples=150, deadline=None)
@given(
    picks=st.lists(
        st.tuples(
            st.integers(0, len(_MESSAGES) - 1),
            st.sampled_from(FRAME_DAMAGES),
        ),
        min_size=1,
        max_size=6,
    ),
    sender_signs=st.booleans(),
    receiver_keyed=st.booleans(),
)
def test_whole_frames_are_decoded_as_the_parser_decodes_them(
    picks: list[tuple[int, str]], sender_signs: bool, receiver_keyed: bool
) -> None:
    """``parse_datagram`` on a datagram of whole frames against pymavlink's own parser, fed
    the same bytes: the same messages, the same refusals with the same reasons, the same
    signing state and counters afterwards."""
    key = bytes(range(32))
    sender = new_codec(4, 1, signing_key=key if sender_signs else None, signing_unix_s=1.8e9)
    frames = [
        damaged_frame(pack_next(sender, _MESSAGES[index](sender)), damage)
        for index, damage in picks
    ]
    datagram = b"".join(frames)
    assert split_frames(datagram) == frames
    receivers = [
        new_codec(9, 1, signing_key=key if receiver_keyed else None, signing_unix_s=1.8e9)
        for _ in range(2)
    ]
    fast, _ = parse_datagram(receivers[0], datagram)
    reset_parser(receivers[1])
    slow = receivers[1].parse_buffer(datagram) or []

    def seen(msgs: list[mavlink.MAVLink_message]) -> list[object]:
        return [
            (m.get_type(), getattr(m, "reason", None), bytes(m.get_msgbuf()),
             None if m.get_type() in ("BAD_DATA", "UNKNOWN") or m.get_type().startswith("UNKNOWN")
             else m.to_dict())
            for m in msgs
        ]  # fmt: skip

    assert seen(fast) == seen(slow)
    a, b = receivers
    assert a.signing.stream_timestamps == b.signing.stream_timestamps
    assert a.signing.timestamp == b.signing.timestamp
    assert (a.total_packets_received, a.total_receive_errors, a.total_bytes_received) == (
        b.total_packets_received, b.total_receive_errors, b.total_bytes_received
    )  # fmt: skip
