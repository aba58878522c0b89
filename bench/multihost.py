"""One swarm on one, two and three hosts: wall time of the whole run, in network namespaces.

Every host is a Linux network namespace (tests/netns_helpers.py: a chain joined by veth
pairs, link-local addresses on those pairs only), every host runs ``uavlink run SCENARIO
--hosts FILE --host NAME`` (docs/multihost.md); the one-host run is a plain ``uavlink
run`` in a namespace of its own. For ``paper-fig3`` and a 24-UAV ring (``benchlib``) it
prints the wall time from launching every host to the last one's exit, the services
host's own wall time and ticks (its ``--json`` summary), and whether the ``state`` and
``control`` payloads equal the one-host run's byte for byte (lockstep: they must). Where
the kernel has netem (``--netem-ms``, default 50) the two-host runs are flown again with
that delay on the veth pair; where it has not, the reason is printed and recorded. All
hosts share this machine's cores, so the figures measure the cost of the routers, the
extra hops and the split, not a speed-up. Needs root; writes JSON and the host's CPU steal.

    sudo python bench/multihost.py [--fig3-duration 10] [--ring-duration 4] [--netem-ms 50]
                                   [--out bench/results/multihost.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchlib import cpu_steal, ring_text, stolen_fraction, write_result

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from log_helpers import state_control_payloads
from netns_helpers import Lab, host_file_text, netns_unavailable, router_auth_config

Split = list[dict[str, object]]


def _splits(lab: Lab, n: int) -> Split:
    """Who runs what: agents on one host and their vehicles on another wherever it can."""
    ids = list(range(1, n + 1))
    hosts = lab.hosts
    router = [f"tcp/{hosts[0].addresses[0]}:7447"]
    if len(hosts) == 2:
        half = n // 2 if n > 3 else 1
        low, high = ids[:half], ids[half:]
        return [
            {"name": "a", "address": hosts[0].addresses[0], "router": router,
             "vehicles": low, "agents": high, "services": True},
            {"name": "b", "address": hosts[1].addresses[0], "vehicles": high, "agents": low},
        ]  # fmt: skip
    # a chain a - b - c: a flies its own third; b's vehicles are flown from c and c's from b
    third = max(1, n // 3)
    first, middle, last = ids[:third], ids[third : 2 * third], ids[2 * third :]
    b_out = f"tcp/{hosts[1].addresses[1]}:7447"
    return [
        {"name": "a", "address": hosts[0].addresses[0], "router": router,
         "vehicles": first, "agents": first, "services": True},
        {"name": "b", "address": hosts[1].addresses[1], "router": [b_out], "connect": router,
         "vehicles": middle, "agents": last},
        {"name": "c", "address": hosts[2].addresses[0], "connect": [b_out],
         "vehicles": last, "agents": middle},
    ]  # fmt: skip


def fly(
    scenario_ref: str,
    n: int,
    duration: float,
    host_count: int,
    folder: Path,
    netem_ms: float | None,
) -> dict[str, Any]:
    """One run over ``host_count`` namespaces; its figures (``skipped``: why not flown)."""
    tag = f"{Path(scenario_ref).stem}-{host_count}{'-netem' if netem_ms else ''}"
    log = folder / f"{tag}.mcap"
    base = [sys.executable, "-m", "uavlink", "run", scenario_ref, "--duration", f"{duration:g}", "--quiet"]  # fmt: skip
    lab = Lab(host_count)
    try:
        if netem_ms is not None:
            reason = lab.netem(0, netem_ms)
            if reason is not None:
                return {"hosts": host_count, "netem_ms": netem_ms, "skipped": reason}
        started = time.perf_counter()
        procs = []
        if host_count == 1:
            out = folder / f"{tag}-a.out"
            procs.append((out, lab.popen(0, [*base, "--log", str(log), "--json"], out)))
        else:
            host_file = folder / f"{tag}.toml"
            host_file.write_text(host_file_text(f"bench-{tag}", 15000, _splits(lab, n)))
            auth = ["--zenoh-config", str(router_auth_config(folder))]  # the routers join with it
            for i, name in enumerate("abc"[:host_count]):
                services = ["--log", str(log), "--json"] if i == 0 else []
                out = folder / f"{tag}-{name}.out"
                argv = [*base, *services, "--hosts", str(host_file), "--host", name, *auth]
                procs.append((out, lab.popen(i, argv, out)))
        codes = [proc.wait(600) for _, proc in procs]
        whole_s = time.perf_counter() - started
        text = procs[0][0].read_text(errors="replace")
        summary = json.loads(text[text.index("{") : text.rindex("}") + 1])
        if any(codes):
            raise SystemExit(f"{tag}: exit {codes}:\n" + "".join(o.read_text() for o, _ in procs))
    finally:
        lab.close()
    return {
        "hosts": host_count, "netem_ms": netem_ms, "whole_wall_s": whole_s,
        "services_wall_s": summary["wall_s"], "ticks": summary["ticks"], "log": str(log),
    }  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--fig3-duration", type=float, default=10.0, help="simulated s of paper-fig3"
    )
    parser.add_argument("--ring-duration", type=float, default=4.0, help="simulated s of the 24-UAV ring")  # fmt: skip
    parser.add_argument("--netem-ms", type=float, default=50.0, help="delay on a veth pair (0: none)")  # fmt: skip
    parser.add_argument("--out", default="bench/results/multihost.json")
    args = parser.parse_args()
    reason = netns_unavailable()
    if reason is not None:
        print(f"bench/multihost.py: {reason}", file=sys.stderr)
        return 2
    rows = []
    load0 = os.getloadavg()
    steal0 = cpu_steal()
    print(f"{'scenario':>12} {'hosts':>5} {'netem':>6} {'ticks':>6} {'whole s':>8} {'services s':>11} {'vs 1 host':>10} {'identical':>10}")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="uavlink-bench-multihost-") as tmp:
        folder = Path(tmp)
        ring = folder / "ring24.toml"
        ring.write_text(ring_text(24, args.ring_duration))
        for ref, n, duration in (("paper-fig3", 3, args.fig3_duration), (str(ring), 24, args.ring_duration)):  # fmt: skip
            runs = [(1, None), (2, None), (3, None)]
            if args.netem_ms > 0:
                runs.append((2, args.netem_ms))
            reference: Any = None
            single_s = None
            for host_count, netem in runs:
                row = fly(ref, n, duration, host_count, folder, netem)
                row["scenario"] = "paper-fig3" if n == 3 else "ring-24"
                rows.append(row)
                if "skipped" in row:
                    print(f"{row['scenario']:>12} {host_count:>5} {netem:>6g} skipped: {row['skipped']}")  # fmt: skip
                    continue
                payloads = state_control_payloads(Path(row.pop("log")))
                if reference is None:
                    reference, single_s = payloads, row["whole_wall_s"]
                row["identical_to_one_host"] = payloads == reference
                ratio = row["whole_wall_s"] / single_s if single_s else float("nan")
                print(f"{row['scenario']:>12} {host_count:>5} {netem or 0:>6g} {row['ticks']:>6} {row['whole_wall_s']:>8.1f} "
                      f"{row['services_wall_s']:>11.1f} {ratio:>9.2f}x {'yes' if row['identical_to_one_host'] else 'NO':>10}", flush=True)  # fmt: skip
    stolen = stolen_fraction(steal0, cpu_steal())
    load1 = os.getloadavg()
    print(f"CPU time stolen by the host during the run: {stolen:.1%}")
    print(
        f"load average (1 min) before and after: {load0[0]:.2f}, {load1[0]:.2f} on {os.cpu_count()} CPUs"
    )
    write_result(args.out, {
        "benchmark": "multihost", "unit": "wall seconds, launch of every host to the last exit",
        "cpu_stolen_fraction": stolen, "cpus": os.cpu_count(),
        "load_average_1min": {"before": load0[0], "after": load1[0]},
        "durations_s": {"paper-fig3": args.fig3_duration, "ring-24": args.ring_duration},
        "results": rows,
    })  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
