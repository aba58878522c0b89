"""MAVLink 2 on the wire, over pymavlink's codec (``MAVLink(file=None)``): making a codec,
packing a message with the next sequence number, parsing one datagram on its own, signing
timestamps, reading a frame's header without decoding it, and frames put into datagrams
and taken out of them by their headers' lengths.

Both ends of a vehicle's link use these: the vehicle's endpoint
(:mod:`uavlink.mavlink.endpoint`) and the client side (:mod:`uavlink.mavlink.client`).
"""

from __future__ import annotations

import hashlib
import hmac
import inspect
import operator
import struct
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "MAX_COALESCED_BYTES",
    "MAX_DATAGRAM_BYTES",
    "MAX_FRAME_BYTES",
    "NEW_STREAM_WINDOW",
    "datagrams_of",
    "decode_frame",
    "frame_message_id",
    "frame_payload",
    "frame_signed",
    "frame_source",
    "new_codec",
    "pack_args",
    "pack_next",
    "pack_values",
    "parse_datagram",
    "reset_parser",
    "signing_timestamp",
    "single_frame",
    "split_frames",
    "verify_signed_frame",
    "wire_values",
]

MAX_DATAGRAM_BYTES = 2048  # larger datagrams are dropped unparsed (a MAVLink 2 frame is ≤ 280 B)
MAX_FRAME_BYTES = 280  # the longest MAVLink 2 frame (signed, 255-byte payload)
# the most a vehicle puts in one datagram: an Ethernet frame's UDP payload (1500 − 28), so a
# datagram of several frames is never fragmented by IP
MAX_COALESCED_BYTES = 1472
_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01, the MAVLink 2 signing epoch
# A new signed stream is taken if its timestamp is at most this far (10 µs units: one
# minute) behind the receiver's own: the MAVLink 2 signing rule, as pymavlink has it.
NEW_STREAM_WINDOW = 6_000_000
_SIGNATURE_BYTES = 13  # link id (1), timestamp (6), signature (6)


def frame_source(frame: bytes) -> tuple[int, int] | None:
    """(system, component) from a MAVLink 2 or 1 frame's header; None if it has none."""
    if len(frame) >= 7 and frame[0] == 0xFD:
        return frame[5], frame[6]
    if len(frame) >= 5 and frame[0] == 0xFE:
        return frame[3], frame[4]
    return None


def frame_message_id(frame: bytes) -> int:
    """Message id from a MAVLink 2 frame's header (−1 for anything else)."""
    if len(frame) < 10 or frame[0] != 0xFD:
        return -1
    return frame[7] | frame[8] << 8 | frame[9] << 16


def single_frame(datagram: bytes) -> bool:
    """Is ``datagram`` exactly one MAVLink 2 frame, by its header's length (signed or not)?"""
    if len(datagram) < 12 or datagram[0] != 0xFD:
        return False
    return len(datagram) == 12 + datagram[1] + (13 if datagram[2] & 0x01 else 0)


def datagrams_of(frames: Sequence[bytes]) -> list[bytes]:
    """``frames`` whole and in order, in as few datagrams as fit
    :data:`MAX_COALESCED_BYTES` each (a longer frame alone in its own)."""
    if len(frames) < 2:
        return list(frames)
    out: list[bytes] = []
    run: list[bytes] = []
    size = 0
    for frame in frames:
        if run and size + len(frame) > MAX_COALESCED_BYTES:
            out.append(b"".join(run))
            run, size = [], 0
        run.append(frame)
        size += len(frame)
    out.append(b"".join(run))
    return out


def split_frames(datagram: bytes) -> list[bytes] | None:
    """The MAVLink 2 frames a datagram is made of, by their headers' lengths (signed or
    not), without decoding them; None if it is not a whole sequence of them (then only a
    parser can say what it holds)."""
    frames = []
    at, end = 0, len(datagram)
    while at < end:
        if end - at < 12 or datagram[at] != 0xFD:
            return None
        length = 12 + datagram[at + 1] + (13 if datagram[at + 2] & 0x01 else 0)
        if at + length > end:
            return None
        frames.append(datagram[at : at + length])
        at += length
    return frames


def frame_payload(frame: bytes, crc_extra: int, size: int) -> bytes | None:
    """The payload of one MAVLink 2 frame (signed or not) of a message whose payload is
    ``size`` bytes, zero-padded to it (MAVLink 2 drops a payload's trailing zeros), if its
    CRC with the message's ``crc_extra`` is right; None for anything else (a frame with
    flags other than signing, a payload longer than ``size``, a bad CRC), which is then a
    parser's to judge. Its signature is not checked here (:func:`verify_signed_frame`)."""
    if not single_frame(frame) or frame[2] & ~0x01 or frame[1] > size:
        return None
    end = 10 + frame[1]
    if mavlink.x25crc(frame[1:end] + bytes((crc_extra,))).crc != frame[end] | frame[end + 1] << 8:
        return None
    return frame[10:end] + bytes(size - frame[1])


def frame_signed(frame: bytes) -> bool:
    """Does a MAVLink 2 frame's header say it is signed?"""
    return len(frame) >= 10 and frame[0] == 0xFD and bool(frame[2] & 0x01)


def signing_timestamp(unix_s: float) -> int:
    """MAVLink 2 signing timestamp (10 µs units since 2015-01-01) of a Unix time."""
    return max(int((unix_s - _SIGNING_EPOCH_UNIX_S) * 100_000), 0)


def new_codec(
    sysid: int,
    compid: int,
    *,
    signing_key: bytes | None = None,
    signing_link_id: int = 0,
    signing_unix_s: float = 0.0,
) -> mavlink.MAVLink:
    """A codec that sends as ``sysid``/``compid`` and survives bad input (robust parsing).

    With ``signing_key`` it signs what it packs, from the signing timestamp of
    ``signing_unix_s``, and rejects unsigned input.
    """
    codec = _Codec(None, sysid, compid)
    codec.robust_parsing = True
    if signing_key is not None:
        sig = codec.signing
        sig.secret_key = signing_key
        sig.link_id = signing_link_id
        sig.sign_outgoing = True
        sig.allow_unsigned_callback = None  # unsigned input is rejected
        sig.timestamp = signing_timestamp(signing_unix_s)
    return codec


def verify_signed_frame(codec: mavlink.MAVLink, frame: bytes) -> bool:
    """Is ``frame`` one MAVLink 2 frame signed with ``codec``'s key, and not a replay? Checked
    without decoding it (its timestamp then counts for its stream, as a parsed frame's
    would). False for anything else, and always without a key."""
    if codec.signing.secret_key is None or not single_frame(frame) or not frame_signed(frame):
        return False
    return bool(codec.check_signature(bytearray(frame), frame[5], frame[6]))


class _Codec(mavlink.MAVLink):
    """pymavlink's codec with the signature checked before the timestamp is believed.

    pymavlink's own ``check_signature`` (2.4.x) records a frame's timestamp as its
    stream's newest *before* it compares the signature: one forged frame with the source
    of a real stream (say the agent's) and the largest timestamp would make every later
    genuine frame of that stream "old", and the link would be cut by anyone who can send
    it a datagram. Here a frame's timestamp counts only once its signature is right
    (compared in constant time); the rules are otherwise MAVLink 2's: a known stream's
    timestamps must increase, a new stream may start at most :data:`NEW_STREAM_WINDOW`
    behind the receiver's own timestamp, which then follows the newest accepted one.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        key = signing.secret_key
        if key is None or len(msgbuf) < _SIGNATURE_BYTES:
            return False
        expected = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            return False
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        stream = (link_id, srcSystem, srcComponent)
        newest = signing.stream_timestamps.get(stream)
        if newest is not None:
            if timestamp <= newest:
                return False  # replayed, or older than what this stream sent already
        elif timestamp + NEW_STREAM_WINDOW < signing.timestamp:
            return False  # a "new" stream from over a minute ago: a replay
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True


def pack_next(codec: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    """The frame of ``msg`` with the codec's sequence number, which then advances.

    ``MAVLink.pack`` stamps ``codec.seq`` but leaves the advancing to ``MAVLink.send``,
    which needs a file; without it every frame would carry the same number (and a
    receiver count all but one as lost). A message of numbers only goes through
    :func:`pack_values` with its fields read in wire order (:func:`wire_values`), the
    bytes pymavlink's ``pack`` gives; one with text fields through pymavlink's ``pack``.
    Raises what pymavlink raises for a field out of its wire type.
    """
    values = _readers_of(type(msg))[0]
    if values is not None:
        return pack_values(codec, type(msg), values(msg))
    frame = bytes(msg.pack(codec))
    codec.seq = (codec.seq + 1) % 256
    return frame


def pack_args(
    codec: mavlink.MAVLink, cls: type[mavlink.MAVLink_message], args: Sequence[Any]
) -> bytes:
    """:func:`pack_next` of ``cls(*args)`` without making the message: ``args`` are its
    constructor's, in ``cls.fieldnames`` order (an array as one sequence), and the frame
    is byte for byte the message's (the reordering into wire order is checked against
    pymavlink's ``pack`` once per class; a class it cannot be checked for is made and
    packed). For the messages sent every tick: a vehicle's streams, the agent's setpoint."""
    reorder = _readers_of(cls)[1]
    if reorder is None:
        return pack_next(codec, cls(*args))
    return pack_values(codec, cls, reorder(args))


_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, length, flags, compat, seq, sys, comp, id
_CRC = struct.Struct("<H")
_LINK_AND_TIMESTAMP = struct.Struct("<BQ")  # (the timestamp's first 6 bytes are sent)
_crc16 = getattr(mavlink, "mcrf4xx", None)  # fastcrc's, as pymavlink's x25crc uses it


def pack_values(
    codec: mavlink.MAVLink, cls: type[mavlink.MAVLink_message], values: Sequence[Any]
) -> bytes:
    """The MAVLink 2 frame of a message of class ``cls`` from its payload's ``values`` in
    wire order (``cls.ordered_fieldnames``, an array's elements one by one), with the
    codec's sequence number (which then advances), system, component and signing: byte
    for byte what pymavlink's ``MAVLink_message._pack`` makes (trailing zeros of the
    payload dropped down to one byte, the CRC with the message's ``crc_extra``, the
    signature of link id and timestamp, which then advances), without its per-frame
    objects. Raises ``struct.error`` for a value out of its wire type."""
    payload = cls.unpacker.pack(*values)
    body = payload.rstrip(b"\0") or payload[:1]
    signing = codec.signing
    signed = signing.sign_outgoing
    msg_id = cls.id
    frame = _V2_HEADER.pack(
        0xFD, len(body), mavlink.MAVLINK_IFLAG_SIGNED if signed else 0, 0, codec.seq,
        codec.srcSystem, codec.srcComponent, msg_id & 0xFFFF, msg_id >> 16,
    ) + body  # fmt: skip
    crc_input = frame[1:] + bytes((cls.crc_extra,))
    crc = mavlink.x25crc(crc_input).crc if _crc16 is None else _crc16(crc_input, 0xFFFF)
    frame += _CRC.pack(crc)
    if signed:
        frame += _LINK_AND_TIMESTAMP.pack(signing.link_id, signing.timestamp)[:7]
        frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
        signing.timestamp += 1
    codec.seq = (codec.seq + 1) % 256
    return frame


def wire_values(msg: mavlink.MAVLink_message) -> Sequence[Any] | None:
    """``msg``'s payload values in wire order, as its ``pack`` hands them to its struct
    (arrays element by element); None for a message with text fields (pymavlink packs
    those from private attributes of its own) or none."""
    values = _readers_of(type(msg))[0]
    return None if values is None else values(msg)


_Values = Callable[[Any], Sequence[Any]]
# per message class, once: (a message's wire values, its constructor arguments' wire values)
_READERS: dict[type, tuple[_Values | None, _Values | None]] = {}


def _readers_of(cls: type[mavlink.MAVLink_message]) -> tuple[_Values | None, _Values | None]:
    try:
        return _READERS[cls]
    except KeyError:
        readers = _READERS[cls] = (_checked(cls, _values_reader(cls), by_args=False),
                                   _checked(cls, _values_reader(cls, by_args=True), by_args=True))  # fmt: skip
        return readers


def _values_reader(cls: type[mavlink.MAVLink_message], *, by_args: bool = False) -> _Values | None:
    """The reader of a message class's payload values in wire order, from a message (its
    attributes) or from its constructor's arguments (``by_args``, in ``cls.fieldnames``
    order); None for a class with text fields, or none."""
    names, lengths = list(cls.ordered_fieldnames), list(cls.array_lengths)
    if not names or b"c" in bytes(cls.native_format) or len(lengths) != len(names):
        return None
    if by_args:
        position = {name: i for i, name in enumerate(cls.fieldnames)}
        get: Callable[[Any], Any] = _with_defaults(
            cls, operator.itemgetter(*(position[n] for n in names))
        )
    else:
        get = operator.attrgetter(*names)
    single = len(names) == 1
    if not any(lengths):
        return get if not single else lambda m: (get(m),)
    arrays = [(i, n) for i, n in reversed(list(enumerate(lengths))) if n]

    def values(m: Any) -> Sequence[Any]:
        out = [get(m)] if single else list(get(m))
        for i, n in arrays:  # (from the last: the indices before stay right)
            array = out[i]
            part = array[:n]
            if len(part) != n:  # (too short: the IndexError pymavlink's pack raises)
                part = [array[k] for k in range(n)]
            out[i : i + 1] = part
        return out

    return values


def _with_defaults(
    cls: type[mavlink.MAVLink_message], get: Callable[[Any], Any]
) -> Callable[[Any], Any]:
    """``get`` of a message's constructor arguments with the ones left out (MAVLink 2's
    extension fields) at the constructor's defaults, as the constructor takes them."""
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    defaults = tuple(p.default for p in params)
    count = len(defaults)

    def full(args: Sequence[Any]) -> Any:
        if len(args) < count:
            tail = defaults[len(args) :]
            if inspect.Parameter.empty in tail:
                raise TypeError(f"{cls.msgname}: {count - len(args)} arguments missing")
            args = (*args, *tail)
        return get(args)

    return full


def _checked(
    cls: type[mavlink.MAVLink_message], values: _Values | None, *, by_args: bool
) -> _Values | None:
    """``values`` if they give the bytes of the class's own ``pack`` for a probe message
    with a distinct value in every field (checked here once, so a pymavlink whose ``pack``
    reads fields differently falls back to it)."""
    if values is None:
        return None
    try:
        args = _probe_args(cls)
        probe = cls(*args)
        scratch = mavlink.MAVLink(None, 1, 1)
        expected = bytes(probe.pack(scratch))
        scratch.seq = 0
        if pack_values(scratch, cls, values(args if by_args else probe)) != expected:
            return None
    except Exception:  # (a layout this reading does not know: pymavlink's pack then)
        return None
    return values


def _probe_args(cls: type[mavlink.MAVLink_message]) -> list[Any]:
    """The constructor arguments of a message of ``cls`` with a different small value in
    every field and element (every value fits every numeric wire type)."""
    length = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args: list[Any] = []
    k = 1
    for name in cls.fieldnames:
        n = length[name]
        args.append([1 + (k + i) % 250 for i in range(n)] if n else 1 + k % 250)
        k += max(n, 1)
    return args


def reset_parser(codec: mavlink.MAVLink) -> None:
    """Put pymavlink's parser back to its start state, keeping the rest of the codec.

    A link keeps one codec for its life (its signing state, the per-stream timestamps
    that reject replayed frames, and its sequence number must persist) but parses each
    datagram on its own. pymavlink has no public reset, so this sets the parser fields its
    ``MAVLink.__init__`` sets; pyproject.toml bounds pymavlink to the releases a test
    (tests/unit/test_dependency_pins.py) checks this against.
    """
    codec.buf = bytearray()
    codec.buf_index = 0
    codec.expected_length = mavlink.HEADER_LEN_V1 + 2
    codec.have_prefix_error = False


def parse_datagram(
    codec: mavlink.MAVLink, data: bytes
) -> tuple[list[mavlink.MAVLink_message], int]:
    """Every message of one datagram (BAD_DATA included), and how many bytes of a truncated
    frame it ends in (0 if none): a truncated frame never eats the next datagram.

    A datagram of whole MAVLink 2 frames (:func:`split_frames`, as a vehicle or client
    sends them) is decoded frame by frame as pymavlink's robust parser decodes each frame
    it has found (:func:`decode_frame`), without the parser's walk byte by byte, most of
    its cost; anything else goes through the parser. Raises
    whatever pymavlink raises (it should not, in robust mode).
    """
    frames = split_frames(data)
    if frames:
        return [decode_frame(codec, frame) for frame in frames], 0
    reset_parser(codec)
    messages = codec.parse_buffer(data) or []
    return messages, codec.buf_len()


def decode_frame(codec: mavlink.MAVLink, frame: bytes) -> mavlink.MAVLink_message:
    """One whole MAVLink 2 frame as pymavlink's robust parser reads a frame it has found
    (pymavlink 2.4's ``__parse_char_legacy``, which pyproject.toml's bound keeps): flags
    other than signing refused, ``decode`` (the CRC, the signature with the codec's key,
    the fields), an error as BAD_DATA with its reason, the codec's counters kept. An
    unsigned frame of a message of numbers only, to a codec without a key, is read over the
    message's layout worked out once (:func:`_fast_decoder`: the message ``decode`` makes,
    in half its time); anything else, and any frame that reading refuses, goes to
    ``decode``, which gives the reason."""
    buf = bytearray(frame)
    codec.total_bytes_received += len(buf)
    codec.total_packets_received += 1
    try:
        flags = buf[2]
        if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:  # (its text as pymavlink words it, with
            # the expected length it has reset by then)
            raise mavlink.MAVError(
                "invalid incompat_flags 0x%x 0x%x %u"  # noqa: UP031
                % (flags, buf[0], mavlink.HEADER_LEN_V2 + 2)
            )
        if not flags and buf[0] == 0xFD and codec.signing.secret_key is None and len(buf) >= 12:
            fast = _decoder_of(buf[7] | buf[8] << 8 | buf[9] << 16)
            if fast is not None:
                msg = fast(buf)
                if msg is not None:
                    return msg
        return codec.decode(buf)
    except mavlink.MAVError as reason:
        codec.total_receive_errors += 1
        return mavlink.MAVLink_bad_data(buf, reason.message)


_Decoder = Callable[[bytearray], "mavlink.MAVLink_message | None"]
_DECODERS: dict[int, _Decoder | None] = {}  # per message id, once


def _decoder_of(msg_id: int) -> _Decoder | None:
    try:
        return _DECODERS[msg_id]
    except KeyError:
        cls = mavlink.mavlink_map.get(msg_id)
        decoder = _DECODERS[msg_id] = None if cls is None else _checked_decoder(cls)
        return decoder


def _fast_decoder(cls: type[mavlink.MAVLink_message]) -> _Decoder | None:
    """pymavlink's ``decode`` of an unsigned MAVLink 2 frame of a message of numbers only
    (``cls``), with the layout's reading worked out once instead of per frame: the same
    checks (the header's length, the CRC with the message's ``crc_extra``), the payload
    zero-padded to its size, the fields in the constructor's order (an array as a list),
    the message's header, buffer, payload and CRC set as ``decode`` sets them. None for a
    frame any check refuses (then ``decode`` says why) and for a class with text fields."""
    if b"c" in bytes(cls.native_format) or b"s" in bytes(cls.unpacker.format.encode()):
        return None
    unpack, size, crc_extra = cls.unpacker.unpack, cls.unpacker.size, cls.crc_extra
    lengths = list(cls.lengths)
    fields = []  # per constructor argument: (offset in the unpacked tuple, its length)
    for order in cls.orders:
        fields.append((sum(lengths[:order]), lengths[order]))
    if all(length == 1 for _, length in fields):
        pick: Callable[[tuple[Any, ...]], Any] = operator.itemgetter(*(at for at, _ in fields))
        if len(fields) == 1:
            single = pick
            pick = lambda t: (single(t),)  # noqa: E731
    else:

        def pick(t: tuple[Any, ...]) -> list[Any]:
            return [t[at] if n == 1 else list(t[at : at + n]) for at, n in fields]

    header = mavlink.MAVLink_header
    x25crc = mavlink.x25crc

    def decode(buf: bytearray) -> mavlink.MAVLink_message | None:
        mlen = buf[1]
        end = 10 + mlen
        if len(buf) != end + 2:
            return None
        crc = buf[end] | buf[end + 1] << 8
        crc_input = bytes(buf[1:end]) + bytes((crc_extra,))
        if crc != (x25crc(crc_input).crc if _crc16 is None else _crc16(crc_input, 0xFFFF)):
            return None
        payload = buf[10:end]
        body = bytes(payload) + bytes(size - mlen) if mlen < size else bytes(payload[:size])
        msg = cls(*pick(unpack(body)))
        msg._signed = False
        msg._msgbuf = buf
        msg._payload = buf[6:end]
        msg._crc = crc
        msg._header = header(cls.id, 0, buf[3], mlen, buf[4], buf[5], buf[6])
        return msg

    return decode


def _checked_decoder(cls: type[mavlink.MAVLink_message]) -> _Decoder | None:
    """:func:`_fast_decoder` if it reads a probe frame (a different value in every field)
    as pymavlink's ``decode`` does, else None (pymavlink's ``decode`` then)."""
    decode = _fast_decoder(cls)
    if decode is None:
        return None
    try:
        scratch = mavlink.MAVLink(None, 3, 4)
        frame = bytearray(cls(*_probe_args(cls)).pack(scratch))
        theirs, ours = scratch.decode(bytearray(frame)), decode(bytearray(frame))
        if ours is None or _message_state(ours) != _message_state(theirs):
            return None
    except Exception:  # (a layout this reading does not know)
        return None
    return decode


def _message_state(msg: mavlink.MAVLink_message) -> tuple[Any, ...]:
    """What a decoded message holds: its type, fields, header, buffer, payload and CRC."""
    h = msg._header
    fields = [repr(getattr(msg, name)) for name in msg.fieldnames]
    return (type(msg), fields, (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq,
            h.srcSystem, h.srcComponent), bytes(msg._msgbuf), bytes(msg._payload), msg._crc,
            msg._signed)  # fmt: skip
