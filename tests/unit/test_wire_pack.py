"""Frames packed without pymavlink's per-frame objects (uavlink.mavlink.wire:
``pack_values``, ``pack_next``, ``pack_args``; docs/vehicle.md "Packing"): for every message of numbers
only in the common dialect and any values of its wire types, the bytes pymavlink's own
``pack`` gives, signed and unsigned, with the same sequence number and signing timestamp
left behind; and the messages a vehicle streams and the agent sends every tick go that way.
And frames decoded without pymavlink's per-frame reading of the layout
(``decode_frame``'s fast path for unsigned frames): the message pymavlink's ``decode``
makes, and the same error for a frame it refuses."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from uavlink.log.mavlink_json import _INT_RANGES  # (the wire types' ranges)
from uavlink.mavlink.client import VehicleClient
from uavlink.mavlink.streams import STREAMS
from uavlink.mavlink.wire import (
    _message_state,
    decode_frame,
    new_codec,
    pack_args,
    pack_next,
    pack_values,
    wire_values,
)

_KEY = bytes(range(32))
_CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda cls: cls.id)  # the dialect's
# the messages of numbers only (the others, with text, go through pymavlink's own pack)
_NUMERIC = [cls for cls in _CLASSES if b"c" not in bytes(cls.native_format)]
# what goes every tick: every streamed message, and the agent's SET_ATTITUDE_TARGET
_HOT = [mavlink.mavlink_map[s.message_id] for s in STREAMS]
_HOT.append(mavlink.MAVLink_set_attitude_target_message)


def _value(kind: str) -> st.SearchStrategy:
    """A value of a wire type, zero often (MAVLink 2 drops a payload's trailing zeros)."""
    if kind in _INT_RANGES:
        low, high = _INT_RANGES[kind]
        return st.one_of(st.just(0), st.integers(low, high))
    width = 32 if kind == "float" else 64
    return st.one_of(st.just(0.0), st.floats(width=width, allow_nan=True))


@st.composite
def _args(draw: st.DrawFn, cls: type) -> list:
    """A message's constructor arguments, in ``cls.fieldnames`` order."""
    args = []
    for n, kind in zip(_lengths_by_field(cls), cls.fieldtypes, strict=True):
        one = _value(kind)
        args.append(draw(st.lists(one, min_size=n, max_size=n)) if n else draw(one))
    return args


def _codecs(signed: bool, seq: int) -> tuple[mavlink.MAVLink, mavlink.MAVLink]:
    """Two codecs in the same state: one for pymavlink's pack, one for ours."""
    out = []
    for _ in range(2):
        codec = new_codec(7, 191, signing_key=_KEY if signed else None, signing_unix_s=1.8e9)
        codec.seq = seq
        if signed:
            codec.signing.link_id = 5
        out.append(codec)
    return out[0], out[1]


@pytest.mark.parametrize("cls", _NUMERIC, ids=lambda cls: cls.msgname)
@settings(max_examples=8, deadline=None)
@given(data=st.data(), signed=st.booleans(), seq=st.integers(0, 255))
def test_every_message_packs_as_pymavlink_packs_it(
    cls: type, data: st.DataObject, signed: bool, seq: int
) -> None:
    args = data.draw(_args(cls))
    msg = cls(*args)
    theirs, ours = _codecs(signed, seq)
    try:
        expected = bytes(msg.pack(theirs))
    except (struct.error, OverflowError):  # a value pymavlink cannot pack either
        with pytest.raises((struct.error, OverflowError)):
            pack_next(ours, msg)
        with pytest.raises((struct.error, OverflowError)):
            pack_args(ours, cls, args)
        return
    theirs.seq = (theirs.seq + 1) % 256  # (as pack_next advances it)
    assert pack_next(ours, msg) == expected
    assert ours.seq == theirs.seq == (seq + 1) % 256
    assert ours.signing.timestamp == theirs.signing.timestamp
    values = wire_values(msg)  # and straight from its values
    assert values is not None
    again_theirs, again_ours = _codecs(signed, seq)
    assert pack_values(again_ours, cls, values) == bytes(msg.pack(again_theirs))
    args_theirs, args_ours = _codecs(signed, seq)  # and from its constructor's arguments
    assert pack_args(args_ours, cls, args) == bytes(msg.pack(args_theirs))
    assert args_ours.signing.timestamp == args_theirs.signing.timestamp


def test_the_hot_messages_go_without_pymavlink_objects() -> None:
    """Every streamed message and the agent's SET_ATTITUDE_TARGET: numbers only, so
    packed from their values (a pymavlink whose layout this could not read would put them
    back through its own pack: slower, and this test says so)."""
    for cls in _HOT:
        probe = cls(*_probe_zeros(cls))
        assert wire_values(probe) is not None, cls.msgname
    text = mavlink.MAVLink_statustext_message(4, b"text", 0, 0)
    assert wire_values(text) is None  # (text fields: pymavlink's own pack)


def _lengths_by_field(cls: type) -> list[int]:
    length = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [length[name] for name in cls.fieldnames]


@settings(max_examples=50, deadline=None)
@given(
    stamp=st.integers(0, 2**32 - 1),
    q=st.lists(st.floats(-1.0, 1.0, width=32), min_size=4, max_size=4),
    thrust=st.floats(0.0, 1.0, width=32),
    mask=st.integers(0, 255),
    signed=st.booleans(),
)
def test_the_agents_setpoint_is_pymavlinks_frame(
    stamp: int, q: list[float], thrust: float, mask: int, signed: bool
) -> None:
    key = _KEY if signed else None
    client = VehicleClient(3, signing_key=key, signing_unix_s=1.8e9)
    reference = new_codec(client.codec.srcSystem, client.codec.srcComponent,
                          signing_key=key, signing_link_id=1, signing_unix_s=1.8e9)  # fmt: skip
    msg = mavlink.MAVLink_set_attitude_target_message(stamp, 3, 1, mask, q, 0.0, 0.0, 0.0, thrust)  # fmt: skip
    for _ in range(2):  # (the sequence number and the signing timestamp advance alike)
        expected = bytes(msg.pack(reference))
        reference.seq = (reference.seq + 1) % 256
        assert client.set_attitude_target(stamp, q, thrust, mask) == expected


def test_an_array_too_short_is_refused_as_pymavlink_refuses_it() -> None:
    short = mavlink.MAVLink_set_attitude_target_message(0, 3, 1, 7, [1.0, 0.0, 0.0], 0, 0, 0, 0.5)
    theirs, ours = _codecs(False, 0)
    with pytest.raises(IndexError):
        short.pack(theirs)
    with pytest.raises(IndexError):
        pack_next(ours, short)
    assert ours.seq == 0  # (nothing was sent)


@pytest.mark.parametrize("cls", _NUMERIC, ids=lambda cls: cls.msgname)
@settings(max_examples=6, deadline=None)
@given(data=st.data(), seq=st.integers(0, 255), source=st.integers(1, 255))
def test_every_message_decodes_as_pymavlink_decodes_it(
    cls: type, data: st.DataObject, seq: int, source: int
) -> None:
    msg = cls(*data.draw(_args(cls)))
    packer = mavlink.MAVLink(None, source, 190)
    packer.seq = seq
    try:
        frame = bytes(msg.pack(packer))
    except (struct.error, OverflowError):
        return
    ours = new_codec(1, 1)
    got = decode_frame(ours, frame)
    expected = mavlink.MAVLink(None, 1, 1).decode(bytearray(frame))
    assert _message_state(got) == _message_state(expected)
    assert got.get_srcSystem() == source and got.get_seq() == seq
    assert (ours.total_packets_received, ours.total_bytes_received) == (1, len(frame))


def test_a_frame_pymavlink_refuses_is_refused_with_its_reason() -> None:
    """A bad CRC, a length the header does not give, a payload longer than the message's
    (a newer dialect's extensions: cut, as pymavlink cuts it)."""
    cls = mavlink.MAVLink_set_attitude_target_message
    frame = bytearray(cls(7, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5)
                      .pack(mavlink.MAVLink(None, 9, 190)))  # fmt: skip
    bad_crc = bytes(frame[:-1]) + bytes(((frame[-1] + 1) % 256,))
    cut = bytes(frame[:-3]) + bytes(frame[-2:])
    for bad in (bad_crc, cut):
        got = decode_frame(new_codec(1, 1), bad)
        assert got.get_type() == "BAD_DATA"
        with pytest.raises(mavlink.MAVError) as refused:
            mavlink.MAVLink(None, 1, 1).decode(bytearray(bad))
        assert got.reason == refused.value.message
    longer = bytearray(frame[: 10 + frame[1]]) + b"\x05\x06"  # two bytes past the payload
    longer[1] += 2
    crc = mavlink.x25crc(bytes(longer[1:]) + bytes((cls.crc_extra,))).crc
    longer += struct.pack("<H", crc)
    got = decode_frame(new_codec(1, 1), bytes(longer))
    expected = mavlink.MAVLink(None, 1, 1).decode(bytearray(longer))
    assert got.get_type() == "SET_ATTITUDE_TARGET"
    assert _message_state(got) == _message_state(expected)


def test_the_hot_frames_decode_without_pymavlinks_decode() -> None:
    """SET_ATTITUDE_TARGET at the vehicle, the streamed telemetry at the agent: an
    unsigned frame never reaches pymavlink's ``decode`` (a signed one always does)."""
    for cls in _HOT:
        frame = bytes(cls(*_probe_zeros(cls)).pack(mavlink.MAVLink(None, 5, 1)))
        codec = new_codec(1, 1)
        codec.decode = None  # (called, it would raise)
        assert decode_frame(codec, frame).get_type() == cls.msgname, cls.msgname
    signed = new_codec(1, 1, signing_key=_KEY, signing_unix_s=1.8e9)
    calls = []
    signed.decode = calls.append  # type: ignore[method-assign]
    decode_frame(signed, bytes(mavlink.MAVLink_heartbeat_message(1, 2, 3, 4, 5, 3).pack(signed)))
    assert len(calls) == 1


def _probe_zeros(cls: type) -> list:
    return [[0] * n if n else 0 for n in _lengths_by_field(cls)]
