"""Log benchmarks: recorder throughput without loss, replay --max, report on a long log.

1. Recorder: a real `uavlink record` process behind a Zenoh router; this process
   publishes `state` samples for 12 vehicles (loss is checked from the recorded sequence
   numbers). Burst: as fast as its blocking publishers allow; the figure is messages per
   second from the first publication until the recorder took the last one (its receive
   time, the log's publish_time). Sustained: paced at each of several rates for some
   seconds; a rate is sustained if nothing is lost and the recorder's backlog when
   publishing ends is under 0.1 s.
2. Replay: `uavlink replay LOG --max` of a `paper-fig3` batch log (messages/s and the
   real-time factor).
3. Report: `uavlink report --json` on a 10-minute, 12-vehicle batch log.

Prints figures and writes JSON.   python bench/log.py [--messages 200000] [--out ...]
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import cpu_steal, stolen_fraction, write_result

from uavlink.bus.keys import vehicle_key
from uavlink.bus.messages import State, encode
from uavlink.bus.session import ZenohOptions, declare_publisher, open_session, sim_time_attachment
from uavlink.engines.batch import run_batch
from uavlink.engines.children import Child
from uavlink.log.reader import read_messages, read_metadata
from uavlink.process.ports import free_tcp_port
from uavlink.scenario import load_scenario


def recorder_throughput(messages: int, tmp: Path, rate: float | None = None) -> dict:
    """Publish ``messages`` states of 12 vehicles back to back (``rate`` None: as fast as
    the blocking publishers go) or paced at ``rate`` messages/s; then stop the recorder
    and check, from the log, that every sequence number is there."""
    port = free_tcp_port()
    router = open_session(
        ZenohOptions(swarm="bench", listen=(f"tcp/127.0.0.1:{port}",), mode="router")
    )
    swarm = "bench-rec"
    log_path = tmp / "recorder.mcap"
    zargs = ["--swarm", swarm, "--zenoh-mode", "client", "--zenoh-connect", f"tcp/127.0.0.1:{port}"]
    recorder = Child("recorder", ["record", "--log", str(log_path), "--quiet", *zargs], tmp)
    client = open_session(ZenohOptions(swarm=swarm, connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        deadline = time.monotonic() + 30
        while not any(
            r.ok for r in client.liveliness().get(f"uavlink/{swarm}/alive/recorder/0", timeout=1.0)
        ):
            if time.monotonic() > deadline:
                raise RuntimeError(f"recorder did not start:\n{recorder.tail()}")
        pubs = [declare_publisher(client, vehicle_key(swarm, i, "state")) for i in range(1, 13)]
        per_vehicle = messages // 12
        # Encoded beforehand: the figure is the recorder's, and the publisher shares the
        # two cores with it.
        payloads = [
            [
                (encode(State(sysid=i, seq=seq, t=seq * 0.02, p=[1.0 * seq, 2.0, 3000.0], v=[150.0, 0.0, 0.0])),
                 sim_time_attachment(seq * 0.02))
                for i in range(1, 13)
            ]
            for seq in range(per_vehicle)
        ]  # fmt: skip
        steal0 = cpu_steal()
        started = time.perf_counter()
        for seq, batch in enumerate(payloads):
            if rate is not None:  # pace: seq's 12 messages are due at 12 seq / rate
                ahead = started + 12 * seq / rate - time.perf_counter()
                if ahead > 0.001:
                    time.sleep(ahead)  # sleeping, not spinning: the recorder needs the CPU
            for pub, (payload, attachment) in zip(pubs, batch, strict=True):
                pub.put(payload, attachment=attachment)
        published_s = time.perf_counter() - started
        last_published_ns = time.time_ns()
        stolen = stolen_fraction(steal0, cpu_steal())
        del payloads
        recorder.signal(signal.SIGINT)
        recorder.wait(120)
    finally:
        client.close()
        router.close()
    seqs: dict[str, list[int]] = {}
    last_written_ns = 0
    for msg in read_messages(log_path):
        if msg.topic.endswith("/state"):  # the recorder also derives Foxglove channels from them
            seqs.setdefault(msg.topic, []).append(json.loads(msg.data)["seq"])
            # publish_time is the recorder's wall clock when its writer took the sample.
            last_written_ns = max(last_written_ns, msg.publish_time_ns)
    lost = sum(per_vehicle - len(v) for v in seqs.values()) + per_vehicle * (12 - len(seqs))
    gaps = sum(1 for v in seqs.values() if v != list(range(per_vehicle)))
    n = per_vehicle * 12
    writer_cpu_s = float(
        read_metadata(log_path).get("uavlink.recording", {}).get("writer_cpu_s", "nan")
    )
    lag_s = (last_written_ns - last_published_ns) / 1e9  # backlog left when publishing ended
    return {"messages": n, "target_rate": rate, "publish_s": published_s, "publish_rate": n / published_s,
            "recorded_rate": n / (published_s + max(lag_s, 0.0)), "lag_s": lag_s, "lost": lost,
            "channels_with_gaps": gaps, "cpu_stolen_fraction": stolen,
            "writer_cpu_us_per_message": 1e6 * writer_cpu_s / n}  # fmt: skip


def sustained(rates: list[float], seconds: float, tmp: Path) -> list[dict]:
    """For each rate, publish for ``seconds`` at that rate: sustained if nothing is lost
    and the recorder's backlog at the end is under a tenth of a second."""
    rows = []
    for rate in rates:
        row = recorder_throughput(int(rate * seconds) // 12 * 12, tmp, rate)
        row["sustained"] = (
            row["lost"] == 0 and row["lag_s"] < 0.1 and row["publish_rate"] > 0.98 * rate
        )
        rows.append(row)
        print(f"  {rate:>8,.0f}/s for {seconds:g} s: published at {row['publish_rate']:,.0f}/s, backlog "
              f"at the end {row['lag_s']:.2f} s, lost {row['lost']}, host took {row['cpu_stolen_fraction']:.0%} of the CPU -> {'sustained' if row['sustained'] else 'not sustained'}")  # fmt: skip
    return rows


def replay_max(tmp: Path) -> dict:
    """bench/replay.py's figures (it hosts its own router and counts what arrives)."""
    out = tmp / "replay.json"
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).with_name("replay.py")), "--repeat", "3", "--out", str(out)],
        check=False, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    if proc.returncode != 0:
        return {"exit": proc.returncode, "stderr": proc.stderr[-800:]}
    return {"exit": 0, **json.loads(out.read_text())}


def report_time(tmp: Path) -> dict:
    sc = load_scenario("ring12-v-to-line").replace(duration_s=600.0)
    log = tmp / "ring12-10min.mcap"
    flown = time.perf_counter()
    run_batch(sc, str(log))
    flown = time.perf_counter() - flown
    started = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "uavlink.cli", "report", str(log), "--json"],
        check=False,
        capture_output=True,
        text=True,
        timeout=900,
    )
    wall = time.perf_counter() - started
    return {"exit": proc.returncode, "log_bytes": log.stat().st_size, "batch_flight_s": flown, "report_s": wall,
            "messages": sum(1 for _ in read_messages(log))}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=200_000, help="burst size")
    parser.add_argument(
        "--rates", default="40000,50000,60000,70000,80000,90000", help="paced rates"
    )
    parser.add_argument("--seconds", type=float, default=6.0, help="paced run length")
    parser.add_argument("--out", default="bench/results/log.json")
    parser.add_argument(
        "--skip", default="", help="comma list of parts to skip: recorder,replay,report"
    )
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    result: dict = {"benchmark": "log"}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if "recorder" not in skip:
            rec = recorder_throughput(args.messages, tmp)
            result["recorder"] = rec
            print(
                f"recorder, burst: {rec['messages']:,} messages published back to back at {rec['publish_rate']:,.0f}/s, "
                f"recorded at {rec['recorded_rate']:,.0f}/s end to end, lost {rec['lost']}, channels with gaps {rec['channels_with_gaps']}, host took {rec['cpu_stolen_fraction']:.0%} of the CPU"
            )
            print(f"recorder, CPU: its writer thread spent {rec['writer_cpu_us_per_message']:.1f} µs per message "
                  f"(one core: {1e6 / rec['writer_cpu_us_per_message']:,.0f} messages/s)")  # fmt: skip
            print(f"recorder, sustained (paced publisher, {args.seconds:g} s per rate):")
            rates = [float(r) for r in args.rates.split(",")]
            result["recorder_sustained"] = rows = sustained(rates, args.seconds, tmp)
            best = 0.0  # the highest rate such that it and every lower one were sustained
            for r in sorted(rows, key=lambda r: r["target_rate"]):
                if not r["sustained"]:
                    break
                best = r["target_rate"]
            result["recorder_sustained_max"] = best
            print(f"  highest rate sustained (with every lower one): {best:,.0f} messages/s")
        if "replay" not in skip:
            rep = replay_max(tmp)
            result["replay"] = rep
            print(f"replay --max (bench/replay.py, exit {rep['exit']}):")
            for row in rep.get("rows", []):
                print(f"  {row['log']}: {row['messages']:,} messages, loop {row['messages_per_s']:,.0f}/s = "
                      f"{row['realtime_factor']:.0f}x real time; whole command {row['command_realtime_factor']:.0f}x; "
                      f"lost {sum(row['lost'])}")  # fmt: skip
        if "report" not in skip:
            r = report_time(tmp)
            result["report"] = r
            print(
                f"report: 10-minute 12-vehicle log ({r['messages']:,} messages, {r['log_bytes'] / 1e6:.0f} MB) in {r['report_s']:.1f} s (exit {r['exit']})"
            )
    write_result(args.out, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
