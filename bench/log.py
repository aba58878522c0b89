"""Log benchmarks: recorder throughput without loss, replay --max, report on a long log.

1. Recorder: a real `uavlink record` process behind a Zenoh router; this process
   publishes `state` samples for 12 vehicles as fast as its blocking publishers allow;
   the figure is messages per second from the first publication until the recorder has
   written the last one, and loss is checked from the recorded sequence numbers.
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

from uavlink.batch import run_batch
from uavlink.bus import ZenohOptions, declare_publisher, open_session, sim_time_attachment
from uavlink.keys import vehicle_key
from uavlink.log import read_messages
from uavlink.messages import State, encode
from uavlink.procs import Child, free_tcp_port
from uavlink.scenario import load_scenario


def recorder_throughput(messages: int, tmp: Path) -> dict:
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
        payloads = []
        per_vehicle = messages // 12
        started = time.perf_counter()
        for seq in range(per_vehicle):
            t = seq * 0.02
            for i, pub in enumerate(pubs, 1):
                pub.put(
                    encode(
                        State(
                            sysid=i, seq=seq, t=t, p=[1.0 * seq, 2.0, 3000.0], v=[150.0, 0.0, 0.0]
                        )
                    ),
                    attachment=sim_time_attachment(t),
                )
        published_s = time.perf_counter() - started
        del payloads
        recorder.signal(signal.SIGINT)
        recorder.wait(120)
        total_s = time.perf_counter() - started  # includes the recorder draining and closing
    finally:
        client.close()
        router.close()
    seqs: dict[str, list[int]] = {}
    for msg in read_messages(log_path):
        if msg.topic.endswith("/state"):  # the recorder also derives Foxglove channels from them
            seqs.setdefault(msg.topic, []).append(json.loads(msg.data)["seq"])
    lost = sum(per_vehicle - len(v) for v in seqs.values()) + per_vehicle * (12 - len(seqs))
    gaps = sum(1 for v in seqs.values() if v != list(range(per_vehicle)))
    return {"messages": per_vehicle * 12, "publish_s": published_s, "publish_rate": per_vehicle * 12 / published_s,
            "recorded_rate": per_vehicle * 12 / total_s, "lost": lost, "channels_with_gaps": gaps}  # fmt: skip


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
    parser.add_argument("--messages", type=int, default=200_000)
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
            print(f"recorder: {rec['messages']:,} messages, published at {rec['publish_rate']:,.0f}/s, "
                  f"recorded at {rec['recorded_rate']:,.0f}/s end to end, lost {rec['lost']}, channels with gaps {rec['channels_with_gaps']}")  # fmt: skip
        if "replay" not in skip:
            rep = replay_max(tmp)
            result["replay"] = rep
            print(f"replay --max: see bench/replay.py output: exit {rep['exit']}")
            for row in rep.get("results", rep.get("logs", [])) if isinstance(rep, dict) else []:
                print(f"  {row}")
        if "report" not in skip:
            r = report_time(tmp)
            result["report"] = r
            print(
                f"report: 10-minute 12-vehicle log ({r['messages']:,} messages, {r['log_bytes'] / 1e6:.0f} MB) in {r['report_s']:.1f} s (exit {r['exit']})"
            )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
