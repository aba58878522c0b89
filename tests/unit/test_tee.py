"""The payload of ``vehicle/<id>/mavlink/tee`` (uavlink.bus.tee): records packed and
unpacked, and a peer's malformed payload refused whole."""

from __future__ import annotations

import struct

from hypothesis import given
from hypothesis import strategies as st

from uavlink.bus import tee

records = st.lists(
    st.tuples(
        st.sampled_from((tee.DOWN, tee.UP)),
        st.integers(-(2**63), 2**63 - 1),
        st.binary(min_size=1, max_size=tee.MAX_FRAME),
    ),
    min_size=1,
    max_size=20,
)


@given(records)
def test_records_come_back_as_they_went(rs: list[tuple[int, int, bytes]]) -> None:
    assert tee.unpack(tee.pack(rs)) == rs


def test_the_layout_is_the_documented_one() -> None:
    payload = tee.pack([(tee.UP, 1_250_000_000, b"\xfd\x01")])
    assert payload == b"\x01" + struct.pack("<q", 1_250_000_000) + b"\x02\x00\xfd\x01"


@given(records, st.data())
def test_a_payload_cut_anywhere_is_refused(
    rs: list[tuple[int, int, bytes]], data: st.DataObject
) -> None:
    payload = tee.pack(rs)
    cut = data.draw(st.integers(1, len(payload) - 1))
    unpacked = tee.unpack(payload[:cut])
    # (a cut at a record's end is the whole records before it, never a torn frame)
    assert unpacked is None or tee.pack(unpacked) == payload[:cut]


def test_bad_records_are_refused_whole() -> None:
    good = tee.pack([(tee.DOWN, 0, b"\xfd")])
    head = struct.Struct("<BqH")
    assert tee.unpack(b"") is None  # nothing to record
    assert tee.unpack(good + head.pack(2, 0, 1) + b"x") is None  # no such direction
    assert tee.unpack(good + head.pack(0, 0, 0)) is None  # an empty frame
    too_long = head.pack(0, 0, tee.MAX_FRAME + 1) + b"x" * (tee.MAX_FRAME + 1)
    assert tee.unpack(good + too_long) is None
    assert tee.unpack(good + head.pack(0, 0, 5) + b"abc") is None  # cut short
    assert tee.unpack(good + b"\x00") is None  # a header cut short
