"""The MAVLink link's per-frame CPU at both ends, without sockets: what a vehicle and its
agent spend reading the frames of every tick (SET_ATTITUDE_TARGET at the vehicle,
LOCAL_POSITION_NED and a tick's other telemetry at the agent), by each way of reading them,
and packing them (the same frames at the other end), by each way of packing them.

- ``parser``: pymavlink's robust parser over the datagram, byte by byte (``parse_buffer``
  after a reset: how every datagram was read before);
- ``decode``: :func:`uavlink.mavlink.wire.parse_datagram` on a datagram of whole frames,
  each frame to pymavlink's own ``decode`` (what the vehicle does now);
- ``client``: the agent's :meth:`uavlink.mavlink.client.VehicleClient.receive`, which
  reads LOCAL_POSITION_NED from its struct layout and leaves the frames it does not use
  undecoded (a tick's datagram: LOCAL_POSITION_NED, ATTITUDE, VFR_HUD, as a vehicle sends it);
- ``pymavlink pack``: the messages' own ``pack`` (how every frame was packed before);
- ``pack_next``: :func:`uavlink.mavlink.wire.pack_next`, which packs a message of numbers
  from its values in wire order (:func:`uavlink.mavlink.wire.pack_values`), the same bytes.

Each figure is the median over ``--rounds`` of µs of CPU per datagram (``time.process_time``
over ``--count`` datagrams), unsigned and signed (a fresh signed frame each time, as a
receiver never sees one twice). Prints a table, writes JSON.

    python bench/wire.py [--count 20000] [--rounds 5] [--out bench/results/wire.json]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

from benchlib import cpu_steal, stolen_fraction, write_result

from uavlink.mavlink.client import VehicleClient
from uavlink.mavlink.wire import new_codec, pack_next, parse_datagram, reset_parser

KEY = bytes(range(32))
UNIX_S = 1.8e9


def _setpoint_messages(codec, count: int) -> list[list]:  # type: ignore[no-untyped-def]
    q = [1.0, 0.0, 0.0, 0.0]
    return [
        [codec.set_attitude_target_encode(20 * i, 4, 1, 7, q, 0, 0, 0, 0.5)] for i in range(count)
    ]


def _tick_messages(codec, count: int) -> list[list]:  # type: ignore[no-untyped-def]
    return [
        [
            codec.local_position_ned_encode(20 * i, 1.0, 2.0, -3.0, 150.0, 1.0, -0.5),
            codec.attitude_encode(20 * i, 0.1, 0.05, 0.3, 0.0, 0.0, 0.0),
            codec.vfr_hud_encode(150.0, 150.0, 90, 50, 3000.0, 0.0),
        ]
        for i in range(count)
    ]


def _setpoints(codec, count: int) -> list[bytes]:  # type: ignore[no-untyped-def]
    return [b"".join(pack_next(codec, m) for m in ms) for ms in _setpoint_messages(codec, count)]


def _ticks(codec, count: int) -> list[bytes]:  # type: ignore[no-untyped-def]
    return [b"".join(pack_next(codec, m) for m in ms) for ms in _tick_messages(codec, count)]


def _cpu_us(read: Callable[[Any], object], datagrams: Sequence[Any]) -> float:
    start = time.process_time()
    for datagram in datagrams:
        read(datagram)
    return 1e6 * (time.process_time() - start) / len(datagrams)


def _parser(codec):  # type: ignore[no-untyped-def]
    def read(datagram: bytes) -> object:
        reset_parser(codec)
        return codec.parse_buffer(datagram)

    return read


def measure(count: int, signed: bool) -> dict[str, float]:
    key = KEY if signed else None

    def codec(sysid: int):  # type: ignore[no-untyped-def]
        return new_codec(sysid, 1, signing_key=key, signing_unix_s=UNIX_S)

    out: dict[str, float] = {}
    # a fresh stream of frames for each way of reading (a signed frame is taken once)
    for what, frames_of in (("setpoint at the vehicle", _setpoints), ("tick at the agent", _ticks)):
        out[f"{what}: parser"] = _cpu_us(_parser(codec(4)), frames_of(codec(4), count))
        receiver = codec(4)
        out[f"{what}: decode"] = _cpu_us(
            lambda d, c=receiver: parse_datagram(c, d), frames_of(codec(4), count)
        )
    client = VehicleClient(4, signing_key=key, signing_unix_s=UNIX_S)
    out["tick at the agent: client"] = _cpu_us(
        lambda d: client.receive(d, 0.0), _ticks(codec(4), count)
    )
    for what, messages_of in (
        ("setpoint at the agent", _setpoint_messages),
        ("tick at the vehicle", _tick_messages),
    ):
        messages = messages_of(codec(4), count)
        theirs, ours = codec(4), codec(4)
        out[f"{what}: pymavlink pack"] = _cpu_us(
            lambda ms, c=theirs: [bytes(m.pack(c)) for m in ms], messages
        )
        out[f"{what}: pack_next"] = _cpu_us(
            lambda ms, c=ours: [pack_next(c, m) for m in ms], messages
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=20000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", default="bench/results/wire.json")
    args = parser.parse_args(argv)
    steal0 = cpu_steal()
    rows = []
    for signed in (False, True):
        rounds = [measure(args.count, signed) for _ in range(args.rounds)]
        for name in rounds[0]:
            us = statistics.median(r[name] for r in rounds)
            rows.append({"signed": signed, "path": name, "us_per_datagram": round(us, 2)})
            print(f"{'signed' if signed else 'unsigned':8s}  {name:40s} {us:7.2f} µs", flush=True)
    stolen = stolen_fraction(steal0, cpu_steal())
    print(f"CPU time stolen by the host during the run: {100 * stolen:.1f}%")
    write_result(args.out, {"benchmark": "wire", "cpu_stolen_fraction": stolen, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
