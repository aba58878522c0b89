"""MAVLink 2 on the wire, over pymavlink's codec (``MAVLink(file=None)``): making a codec,
packing a message with the next sequence number, parsing one datagram on its own, signing
timestamps, and reading a frame's header without decoding it.

Both ends of a vehicle's link use these: the vehicle's endpoint
(:mod:`uavlink.mavlink.endpoint`) and the client side (:mod:`uavlink.mavlink.client`).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

__all__ = [
    "MAX_DATAGRAM_BYTES",
    "MAX_FRAME_BYTES",
    "frame_message_id",
    "frame_source",
    "new_codec",
    "pack_next",
    "parse_datagram",
    "reset_parser",
    "signing_timestamp",
    "single_frame",
]

MAX_DATAGRAM_BYTES = 2048  # larger datagrams are dropped unparsed (a MAVLink 2 frame is ≤ 280 B)
MAX_FRAME_BYTES = 280  # the longest MAVLink 2 frame (signed, 255-byte payload)
_SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01, the MAVLink 2 signing epoch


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
    codec = mavlink.MAVLink(None, sysid, compid)
    codec.robust_parsing = True
    if signing_key is not None:
        sig = codec.signing
        sig.secret_key = signing_key
        sig.link_id = signing_link_id
        sig.sign_outgoing = True
        sig.allow_unsigned_callback = None  # unsigned input is rejected
        sig.timestamp = signing_timestamp(signing_unix_s)
    return codec


def pack_next(codec: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    """The frame of ``msg`` with the codec's sequence number, which then advances.

    ``MAVLink.pack`` stamps ``codec.seq`` but leaves the advancing to ``MAVLink.send``,
    which needs a file; without it every frame would carry the same number (and a
    receiver count all but one as lost). Raises what pymavlink raises for a field out of
    its wire type.
    """
    frame = bytes(msg.pack(codec))
    codec.seq = (codec.seq + 1) % 256
    return frame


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

    Raises whatever pymavlink raises (it should not, in robust mode).
    """
    reset_parser(codec)
    messages = codec.parse_buffer(data) or []
    return messages, codec.buf_len()
