"""Log size, measured: bytes per vehicle-second of each channel group of a batch log, at
N = 3 (paper-fig3), 24 and 100 (bench rings), for docs/logs.md «Log size».

Each run is flown with the batch engine for ``--seconds`` of simulation time, its log read
back, and each group's messages written alone to a scratch MCAP as the log writer writes
(zstd chunks of the writer's chunk size), so each group's compressed figure is what the
log costs for it; "raw" is the payload bytes before compression. A batch log has the
topics of a swarm log (docs/logs.md "Batch logs"), so the MAVLink groups are what a
swarm's recorder writes for the same run too (give or take the setup's retries).

    python bench/log_size.py [--seconds 60] [--out bench/results/log_size.json]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

from benchlib import ring_text, write_result
from mcap.writer import CompressionType, Writer

from uavlink.bus.channels import is_derived_topic
from uavlink.engines.batch import run_batch
from uavlink.log.reader import LogMessage, read_messages
from uavlink.scenario import load_scenario, parse_scenario

CHUNK_SIZE = 256 * 1024  # LogWriter's default chunk size (uncompressed bytes)
GROUPS = (
    "state", "control", "link", "foxglove", "MAVLink raw", "MAVLink decoded",
    "status, ground events, obstacles, clock",
)  # fmt: skip


def group_of(topic: str) -> str:
    if "/mavlink/" in topic:  # vehicle/<id>/mavlink/down|up and their decoded .../<MESSAGE>
        return "MAVLink decoded" if topic.count("/") > 3 else "MAVLink raw"
    if is_derived_topic(topic):  # foxglove/tf, foxglove/scene, foxglove/log, vehicle/<id>/fix
        return "foxglove"
    for kind in ("state", "control", "link"):
        if topic.endswith(f"/{kind}"):
            return kind
    return "status, ground events, obstacles, clock"


def compressed_size(messages: list[LogMessage], path: Path) -> int:
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start()
        channels: dict[str, int] = {}
        for m in messages:
            if m.topic not in channels:
                channels[m.topic] = writer.register_channel(m.topic, m.message_encoding, 0)
            writer.add_message(channels[m.topic], m.log_time_ns, m.data, m.publish_time_ns)
        writer.finish()
    return path.stat().st_size


def measure(n: int, seconds: float, tmp: Path) -> dict[str, Any]:
    if n == 3:
        scenario = load_scenario("paper-fig3").replace(duration_s=seconds)
    else:
        scenario = parse_scenario(ring_text(n, seconds), f"ring of {n}")
    log = tmp / f"n{n}.mcap"
    run_batch(scenario, str(log))
    by_group: dict[str, list[LogMessage]] = defaultdict(list)
    for m in read_messages(log):
        by_group[group_of(m.topic)].append(m)
    vehicle_seconds = n * seconds
    groups = {}
    for name in GROUPS:
        msgs = by_group.get(name, [])
        size = compressed_size(msgs, tmp / "group.mcap") if msgs else 0
        groups[name] = {
            "messages": len(msgs),
            "raw_bytes_per_vehicle_s": sum(len(m.data) for m in msgs) / vehicle_seconds,
            "bytes_per_vehicle_s": size / vehicle_seconds,
        }
    return {
        "vehicles": n,
        "seconds": seconds,
        "file_bytes": log.stat().st_size,
        "file_bytes_per_vehicle_s": log.stat().st_size / vehicle_seconds,
        "groups": groups,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--out", default="bench/results/log_size.json")
    args = parser.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as scratch:
        for n in (3, 24, 100):
            run = measure(n, args.seconds, Path(scratch))
            runs.append(run)
            cells = ", ".join(
                f"{g} {v['bytes_per_vehicle_s']:.0f}" for g, v in run["groups"].items()
            )
            print(f"N = {n}: {run['file_bytes_per_vehicle_s']:.0f} B per vehicle-second ({cells})", flush=True)  # fmt: skip
    write_result(args.out, {"benchmark": "log_size", "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
