"""The payload of ``records/<role>/<id>`` (uavlink.bus.records): records packed and
unpacked, and a peer's malformed payload, or one with records not of its role, refused
whole."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from uavlink.bus import records

_SIZES = {
    records.DOWN: records.MAX_FRAME,
    records.UP: records.MAX_FRAME,
    records.CONTROL: 2000,
    records.LINK: 2000,
}


def _records(role: str) -> st.SearchStrategy[list[tuple[int, int, int, bytes]]]:
    record = st.sampled_from(sorted(records.ROLE_KINDS[role])).flatmap(
        lambda kind: st.tuples(
            st.integers(1, records.MAX_SYSID),
            st.just(kind),
            st.integers(-(2**63), 2**63 - 1),
            st.binary(min_size=1, max_size=_SIZES[kind]),
        )
    )
    return st.lists(record, min_size=1, max_size=20)


@pytest.mark.parametrize("role", ["vehicle", "agent"])
@given(data=st.data())
def test_records_come_back_as_they_went(role: str, data: st.DataObject) -> None:
    rs = data.draw(_records(role))
    assert records.unpack(records.pack(rs), role) == rs


def test_the_layout_is_the_documented_one() -> None:
    payload = records.pack([(7, records.UP, 1_250_000_000, b"\xfd\x01")])
    head = struct.pack("<I", 7) + b"\x01" + struct.pack("<q", 1_250_000_000)
    assert payload == head + struct.pack("<I", 2) + b"\xfd\x01"
    assert records.KINDS == ("mavlink/down", "mavlink/up", "control", "link")


@pytest.mark.parametrize("role", ["vehicle", "agent"])
@given(data=st.data())
def test_a_payload_cut_anywhere_is_refused(role: str, data: st.DataObject) -> None:
    payload = records.pack(data.draw(_records(role)))
    cut = data.draw(st.integers(1, len(payload) - 1))
    unpacked = records.unpack(payload[:cut], role)
    # (a cut at a record's end is the whole records before it, never a torn payload)
    assert unpacked is None or records.pack(unpacked) == payload[:cut]


def test_bad_records_are_refused_whole() -> None:
    good = records.pack([(1, records.DOWN, 0, b"\xfd")])
    head = struct.Struct("<IBqI")
    assert records.unpack(b"", "vehicle") is None  # nothing to record
    assert records.unpack(good, "ground") is None  # a role that puts no records
    assert records.unpack(good, "agent") is None  # a frame in an agent's records
    control = records.pack([(1, records.CONTROL, 0, b"{}")])
    assert records.unpack(control, "agent") is not None
    assert records.unpack(control, "vehicle") is None  # a control in a vehicle's
    assert records.unpack(good + head.pack(1, 4, 0, 1) + b"x", "vehicle") is None  # no such kind
    assert records.unpack(good + head.pack(0, 0, 0, 1) + b"x", "vehicle") is None  # sysid 0
    too_big_id = head.pack(records.MAX_SYSID + 1, 0, 0, 1) + b"x"
    assert records.unpack(good + too_big_id, "vehicle") is None
    assert records.unpack(good + head.pack(1, 0, 0, 0), "vehicle") is None  # an empty frame
    too_long = head.pack(1, 0, 0, records.MAX_FRAME + 1) + b"x" * (records.MAX_FRAME + 1)
    assert records.unpack(good + too_long, "vehicle") is None
    big = b"x" * (records.MAX_FRAME + 1)  # (a JSON payload may be longer than a frame)
    assert records.unpack(records.pack([(1, records.LINK, 0, big)]), "agent") is not None
    huge = head.pack(1, records.LINK, 0, records.MAX_JSON + 1) + b"x" * (records.MAX_JSON + 1)
    assert records.unpack(huge, "agent") is None
    assert records.unpack(good + head.pack(1, 0, 0, 5) + b"abc", "vehicle") is None  # cut short
    assert records.unpack(good + b"\x00", "vehicle") is None  # a header cut short
