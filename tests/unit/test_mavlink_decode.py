"""The log writers' MAVLink decoder against pymavlink's: the same fields, value for value,
for every message of the common dialect (uavlink/log/mavlink_decode.py)."""

from __future__ import annotations

import struct

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from uavlink.log.mavlink_decode import FrameError, decode_fields

MESSAGES = sorted(i for i in mavlink.mavlink_map if i >= 0)
_json = msgspec.json.Encoder()  # NaN as null on both sides


def _frame(msgid: int, payload: bytes, signed: bool = False) -> bytes:
    cls = mavlink.mavlink_map[msgid]
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 1 if signed else 0, 0, 7, 3, 1,
        msgid & 0xFFFF, msgid >> 16,
    )  # fmt: skip
    crc = mavlink.x25crc(header[1:] + payload + bytes((cls.crc_extra,))).crc
    return header + payload + struct.pack("<H", crc) + (bytes(13) if signed else b"")


def _pymavlink(frame: bytes) -> tuple[str, bytes]:
    msg = mavlink.MAVLink(None).decode(bytearray(frame))
    return msg.get_type(), _json.encode(msg.to_dict())


@settings(max_examples=600, deadline=None)
@given(st.sampled_from(MESSAGES), st.data(), st.booleans())
def test_every_message_decodes_as_pymavlink_decodes_it(
    msgid: int, data: st.DataObject, signed: bool
) -> None:
    size = mavlink.mavlink_map[msgid].unpacker.size
    payload = data.draw(st.binary(min_size=0, max_size=size), label="payload")  # MAVLink 2 trims
    frame = _frame(msgid, payload, signed)
    got = decode_fields(frame)
    assert got is not None
    assert (got[0], _json.encode(got[1])) == _pymavlink(frame)


@pytest.mark.parametrize("msgid", MESSAGES)
def test_a_full_payload_of_ones_decodes_the_same(msgid: int) -> None:
    """Every field set (0x41: a printable char in the strings, a finite float)."""
    size = mavlink.mavlink_map[msgid].unpacker.size
    frame = _frame(msgid, b"\x41" * size)
    got = decode_fields(frame)
    assert got is not None and (got[0], _json.encode(got[1])) == _pymavlink(frame)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(MESSAGES), st.integers(min_value=1), st.integers(0, 255))
def test_a_damaged_frame_is_refused_where_pymavlink_refuses_it(
    msgid: int, where: int, xor: int
) -> None:
    size = mavlink.mavlink_map[msgid].unpacker.size
    frame = bytearray(_frame(msgid, b"\x01" * size))
    frame[1 + where % (len(frame) - 1)] ^= xor or 1
    try:
        expected: tuple[str, bytes] | None = _pymavlink(bytes(frame))
    except Exception:
        expected = None
    try:
        got = decode_fields(bytes(frame))
    except FrameError:
        assert expected is None
        return
    if got is None:  # left to pymavlink: an id the dialect does not have
        assert expected is None or expected[0].startswith("UNKNOWN")
    else:
        assert (got[0], _json.encode(got[1])) == expected


def test_mavlink_1_and_short_frames_are_left_to_pymavlink() -> None:
    assert decode_fields(b"\xfe\x00") is None
    assert decode_fields(b"") is None
    with pytest.raises(FrameError):
        decode_fields(_frame(0, bytes(9))[:-1])  # its length says one byte more
