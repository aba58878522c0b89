"""A vehicle's frames into datagrams and out again (uavlink.mavlink.wire: ``datagrams_of``,
``split_frames``; docs/vehicle.md "Datagrams"): whole frames in order, no datagram past
its limit that need not be, and a datagram that is not a sequence of frames left whole."""

from __future__ import annotations

import itertools

from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from uavlink.mavlink.wire import (
    MAX_COALESCED_BYTES,
    datagrams_of,
    new_codec,
    pack_next,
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
