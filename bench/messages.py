"""Messages per vehicle-tick of a swarm run: Zenoh puts by key kind, MAVLink frames and UDP datagrams.

Flies each swarm in lockstep (:func:`uavlink.engines.swarm.run_swarm`, the engine of
``uavlink run``, full log) with a subscriber to every key of the swarm
(``uavlink/<swarm>/**``) on the launcher's session, from before tick 0 to the end: every put
any process made is one sample it counts, by key kind (the lockstep reports and flush
markers included, which the log leaves out). The lockstep vehicle tees every MAVLink frame
between it and its agent onto Zenoh (records of ``records/vehicle/<id>``, a tick's frames
of the process's vehicles per sample), so the frames are those records; the UDP datagrams
that carry them (a vehicle sends a tick's frames together, docs/vehicle.md "Datagrams") are
the kernel's count of the UDP datagrams sent on this host (``OutDatagrams`` of
``/proc/net/snmp``) from tick 0 to the end. An agent process's ``control`` and ``link``
payloads are in ``records/agent/<id>`` and are counted by kind as well. A figure per
vehicle-tick is a count over ticks × vehicles.

    python bench/messages.py [--sizes 3,24] [--seconds 10] [--out bench/results/messages.json]

N = 3 is ``paper-fig3``; larger N is the ring of bench/benchlib.py (``collision_scope =
"all"``). Prints a table, writes JSON.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
from collections import Counter
from pathlib import Path
from typing import Any

from benchlib import ring_text, write_result

from uavlink.bus import records
from uavlink.bus.keys import key, parse_key
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, run_swarm
from uavlink.scenario import load_scenario

# key kinds as they are counted (a family's members under the family's name)
_FAMILIES = ("lockstep/", "_flush/", "_recorded/", "records/vehicle/", "records/agent/")


class Counts:
    """Samples by key kind, and the records in the processes' records samples (MAVLink
    frames, control and link payloads), from a subscriber."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.puts: Counter[str] = Counter()
        self.frames: Counter[str] = Counter()  # mavlink/down, mavlink/up
        self.records: Counter[str] = Counter()  # every record, by the kind it stands for
        self.datagrams = 0  # UDP datagrams sent on the host over the run (the kernel's count)
        self._sub: Any = None

    def attach(self, session: Any, swarm: str) -> None:
        self._prefix = len(key(swarm, ""))
        self._sub = session.declare_subscriber(key(swarm, "**"), self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        topic = str(sample.key_expr)[self._prefix :]
        parsed = parse_key(topic)
        kind = parsed.kind if parsed is not None else topic
        role = kind.split("/")[1] if kind.startswith("records/") else None
        kind = next((f"{f}*" for f in _FAMILIES if kind.startswith(f)), kind)
        unpacked = records.unpack(sample.payload.to_bytes(), role) if role else None
        with self.lock:
            self.puts[kind] += 1
            for _sysid, record_kind, _t, _payload in unpacked or ():
                name = records.KINDS[record_kind]
                self.records[name] += 1
                if name.startswith("mavlink/"):
                    self.frames[name] += 1

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()


def udp_datagrams_sent() -> int:
    """The kernel's count of UDP datagrams sent in this network namespace."""
    lines = [line.split() for line in Path("/proc/net/snmp").read_text().splitlines()]
    names, values = (row for row in lines if row[0] == "Udp:")
    return int(values[names.index("OutDatagrams")])


def fly(n: int, seconds: float, tmp: Path) -> tuple[Counts, int]:
    """One swarm run of ``n`` vehicles for ``seconds``: its counts and its ticks."""
    if n == 3:
        scenario, ref = load_scenario("paper-fig3").replace(duration_s=seconds), "paper-fig3"
    else:
        path = tmp / f"ring{n}.toml"
        path.write_text(ring_text(n, seconds), encoding="utf-8")
        scenario, ref = load_scenario(str(path)), str(path)
    counts = Counts()

    def hook(tick: int, handles: SwarmHandles) -> None:
        if tick == -1:
            counts.attach(handles.session, handles.swarm)
            counts.datagrams = -udp_datagrams_sent()

    try:
        result = run_swarm(scenario, tmp / f"n{n}.mcap", SwarmOptions(scenario_ref=ref), hook=hook)
    finally:
        counts.datagrams += udp_datagrams_sent()
        counts.close()
    if not result.clean:
        raise SystemExit(f"messages: the N = {n} run was not clean")
    return counts, scenario.ticks


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="3,24")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--out", type=Path, default=Path("bench/results/messages.json"))
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="uavlink-messages-") as tmp:
        for n in (int(s) for s in args.sizes.split(",")):
            counts, ticks = fly(n, args.seconds, Path(tmp))
            per = ticks * n
            row = {
                "n": n,
                "ticks": ticks,
                "zenoh_puts_per_vehicle_tick": round(sum(counts.puts.values()) / per, 3),
                "mavlink_frames_per_vehicle_tick": round(sum(counts.frames.values()) / per, 3),
                "udp_datagrams_per_vehicle_tick": round(counts.datagrams / per, 3),
                "puts_by_kind_per_vehicle_tick": {
                    k: round(c / per, 3) for k, c in sorted(counts.puts.items())
                },
                "frames_by_direction_per_vehicle_tick": {
                    k: round(c / per, 3) for k, c in sorted(counts.frames.items())
                },
                "records_by_kind_per_vehicle_tick": {
                    k: round(c / per, 3) for k, c in sorted(counts.records.items())
                },
            }
            rows.append(row)
            kinds = "  ".join(f"{k} {v:g}" for k, v in row["puts_by_kind_per_vehicle_tick"].items())
            print(
                f"N = {n:3d}: {row['zenoh_puts_per_vehicle_tick']:g} Zenoh puts, "
                f"{row['mavlink_frames_per_vehicle_tick']:g} MAVLink frames in "
                f"{row['udp_datagrams_per_vehicle_tick']:g} UDP datagrams per vehicle-tick ({kinds})",
                flush=True,
            )
    write_result(args.out, {"seconds": args.seconds, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
