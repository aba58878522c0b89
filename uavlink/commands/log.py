"""``uavlink log info|cat|export``: look into an MCAP log of either engine (docs/logs.md).

Damaged logs are read as far as they are intact (:mod:`uavlink.log.reader`); each tool then
says what was lost and exits 1. A missing file or one that is not MCAP is exit 2.
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import json
import math
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from uavlink.cli import existing_file
from uavlink.errors import UserError
from uavlink.log.layout import RUN_METADATA, RunDeterminism, run_determinism, run_epoch_ns
from uavlink.log.reader import LogError, LogMessage, read_messages, read_run_metadata, scan_log

__all__ = ["configure", "flatten", "run"]


_LOG_HELP = "an MCAP log written by uavlink run or uavlink record"


def configure(parser: argparse.ArgumentParser) -> None:
    from uavlink.cli import EXIT_STATUS, exit_status_epilog

    sub = parser.add_subparsers(dest="log_command", metavar="TOOL", required=True)

    def tool(name: str, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(
            name,
            help=help_text,
            description=help_text,
            epilog=exit_status_epilog(EXIT_STATUS["log"]),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.add_argument("log", metavar="LOG", help=_LOG_HELP)
        return p

    info = tool("info", "channels, counts, time span, metadata, problems")
    info.add_argument("--json", action="store_true", help="print the same as one JSON object")
    cat = tool("cat", "messages in log-time order")
    cat.add_argument(
        "--topics",
        action="append",
        metavar="GLOB",
        help="only topics matching this glob (fnmatch, '*' crosses '/'; repeatable)",
    )
    cat.add_argument("--json", action="store_true", help="one JSON object per line")
    export = tool("export", "CSV files (one per JSON topic and MAVLink type), a MAVLink tlog")
    export.add_argument("--csv", metavar="DIR", help="folder for the CSV files")
    export.add_argument(
        "--tlog", metavar="OUT", help="one MAVLink tlog of every vehicle's raw frames"
    )
    export.add_argument("--topics", action="append", metavar="GLOB", help="as for cat")
    export.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bar (none either when stderr is not a terminal)",
    )


def _epoch(path: Path) -> int | None:
    return run_epoch_ns(read_run_metadata(path))


def _seconds(ns: int, epoch: int | None) -> float:
    return (ns - (epoch or 0)) / 1e9


def _report_problems(problems: list[str]) -> int:
    if not problems:
        return 0
    print(
        f"the log is damaged ({len(problems)} problem(s)); what is intact was read:",
        file=sys.stderr,
    )
    for line in problems:
        print(f"  - {line}", file=sys.stderr)
    return 1


# -- info -------------------------------------------------------------------------------


def _run_faults(run: RunDeterminism | None) -> list[str]:
    """A swarm run's faults, as problems of its log (a real-time run without one has none)."""
    if run is None or run.deterministic or (run.clock == "realtime" and not run.faults):
        return []
    what = "not a clean deterministic run"
    return [f"{what}: {fault}" for fault in run.faults] or [what]


def _info(path: Path) -> int:
    scan = scan_log(path)
    epoch = run_epoch_ns(scan.metadata)
    state = "complete" if scan.complete else "DAMAGED or not closed"
    print(f"log: {path} ({scan.size_bytes} bytes, {scan.chunks} chunks, {state})")
    if scan.start_ns is not None and scan.end_ns is not None:
        unit = "s (simulation time)" if epoch is not None else "s (absolute log time)"
        start, end = _seconds(scan.start_ns, epoch), _seconds(scan.end_ns, epoch)
        print(f"time span: {start:.3f} to {end:.3f} {unit}, {end - start:.3f} s")
    else:
        print("time span: no messages")
    print(f"messages: {scan.messages} on {len(scan.channels)} channels")
    rows = [
        (
            topic,
            info.schema_name or "-",
            info.message_encoding,
            str(scan.message_counts.get(topic, 0)),
        )
        for topic, info in sorted(scan.channels.items())
    ]
    if rows:
        heads = ("topic", "schema", "encoding", "count")
        widths = [max(len(r[i]) for r in [heads, *rows]) for i in range(3)]
        for r in [heads, *rows]:
            print(f"  {r[0]:<{widths[0]}}  {r[1]:<{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]:>7}")
    for name, values in scan.metadata:
        print(f"metadata {name}:")
        for k, v in values.items():
            if k == "scenario_text":
                v = f"({len(v.splitlines())} lines of TOML)"
            print(f"  {k}: {v}")
    if not any(name == RUN_METADATA for name, _ in scan.metadata):
        print(f"metadata {RUN_METADATA}: missing")
    print(f"attachments: {', '.join(scan.attachments) if scan.attachments else 'none'}")
    run = run_determinism(scan.metadata)
    if run is not None:
        print(f"run: {run.describe()}")
    problems = [*scan.problems, *_run_faults(run)]
    if problems:
        print(f"problems ({len(problems)}):")
        for line in problems:
            print(f"  - {line}")
        if scan.messages_lost:
            print(f"  at least {scan.messages_lost} messages lost")
        if scan.lost_after_ns is not None:
            print(f"  nothing after t={_seconds(scan.lost_after_ns, epoch):.3f} s could be read")
        return 1
    print("problems: none")
    return 0


def _info_json(path: Path) -> int:
    """``log info --json``: what :func:`_info` prints, as one JSON object."""
    scan = scan_log(path)
    epoch = run_epoch_ns(scan.metadata)
    run = run_determinism(scan.metadata)
    span = None
    if scan.start_ns is not None and scan.end_ns is not None:
        span = {
            "start_s": _seconds(scan.start_ns, epoch),
            "end_s": _seconds(scan.end_ns, epoch),
            "clock": "simulation" if epoch is not None else "absolute",
        }
    out = {
        "log": str(path),
        "size_bytes": scan.size_bytes,
        "chunks": scan.chunks,
        "complete": scan.complete,
        "time_span": span,
        "messages": scan.messages,
        "channels": [
            {
                "topic": topic,
                "schema": info.schema_name or None,
                "encoding": info.message_encoding,
                "count": scan.message_counts.get(topic, 0),
            }
            for topic, info in sorted(scan.channels.items())
        ],
        "metadata": {name: dict(values) for name, values in scan.metadata},
        "attachments": list(scan.attachments),
        "run": None
        if run is None
        else {"clock": run.clock, "deterministic": run.deterministic, "faults": list(run.faults)},
        "problems": [*scan.problems, *_run_faults(run)],
        "messages_lost": scan.messages_lost,
        "lost_after_s": (
            None if scan.lost_after_ns is None else _seconds(scan.lost_after_ns, epoch)
        ),
    }
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 1 if out["problems"] else 0


# -- decoding ---------------------------------------------------------------------------


class _Decoder:
    def __init__(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        from uavlink.log.mavlink_decode import message_fields

        self._codec = mavlink.MAVLink(None)
        self._fields = message_fields

    def mavlink(self, data: bytes) -> dict[str, Any] | None:
        try:
            out = self._fields(data, self._codec)[1]
        except Exception:  # damaged or unknown frame
            return None
        return {k: _finite(v) for k, v in out.items()}

    def data(self, msg: LogMessage) -> Any:
        if msg.message_encoding == "json":
            try:
                return json.loads(msg.data)
            except ValueError:
                return msg.data.hex()
        if msg.message_encoding == "mavlink2":
            decoded = self.mavlink(msg.data)
            return decoded if decoded is not None else msg.data.hex()
        return msg.data.hex()


def _finite(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):  # JSON has no NaN or infinity
        return None
    if isinstance(v, list):
        return [_finite(x) for x in v]
    return v


def _matches(topic: str, globs: list[str] | None) -> bool:
    return globs is None or any(fnmatch.fnmatchcase(topic, g) for g in globs)


def _messages(
    path: Path,
    globs: list[str] | None,
    problems: list[str],
    progress: Callable[[int], None] | None = None,
) -> Iterator[LogMessage]:
    for msg in read_messages(path, problems=problems, progress=progress):
        if _matches(msg.topic, globs):
            yield msg


# -- cat --------------------------------------------------------------------------------


def _cat(path: Path, globs: list[str] | None, as_json: bool, out: IO[str]) -> int:
    epoch = _epoch(path)
    decoder = _Decoder()
    problems: list[str] = []
    for msg in _messages(path, globs, problems):
        data = decoder.data(msg)
        t = round(_seconds(msg.log_time_ns, epoch), 9)
        if as_json:
            line = {"topic": msg.topic, "log_time_ns": msg.log_time_ns, "t": t, "data": data}
            out.write(json.dumps(line, separators=(",", ":"), allow_nan=False) + "\n")
        else:
            text = data if isinstance(data, str) else json.dumps(data, separators=(",", ":"))
            out.write(f"{t:.3f} {msg.topic} {text}\n")
    out.flush()
    return _report_problems(problems)


# -- export -----------------------------------------------------------------------------


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested JSON → flat columns: ``{"p": [1, 2, 3]}`` → ``p_0, p_1, p_2``; objects ``a.b``."""
    out: dict[str, Any] = {}
    if isinstance(value, dict):
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out.update(flatten(v, f"{prefix}_{i}" if prefix else f"_{i}"))
    else:
        out[prefix or "value"] = value
    return out


def _file_name(topic: str) -> str:
    return topic.replace("/", ".") + ".csv"


def _rows(
    path: Path,
    globs: list[str] | None,
    problems: list[str],
    progress: Callable[[int], None] | None = None,
) -> Iterator[tuple[str, dict[str, Any]]]:
    """``(file name, flat row)`` for every exportable message."""
    epoch = _epoch(path)
    decoder = _Decoder()
    for msg in _messages(path, globs, problems, progress):
        head = {"log_time_ns": msg.log_time_ns, "t": round(_seconds(msg.log_time_ns, epoch), 9)}
        if msg.message_encoding == "json":
            if msg.schema.startswith("uavlink.mavlink.") or msg.schema == "foxglove.SceneUpdate":
                continue  # decoded MAVLink: the raw channel's export has the rows; a scene: a drawing
            try:
                data = json.loads(msg.data)
            except ValueError:
                continue
            yield _file_name(msg.topic), head | flatten(data)
        elif msg.message_encoding == "mavlink2":
            decoded = decoder.mavlink(msg.data)
            if decoded is None:
                continue
            name = str(decoded.pop("mavpackettype", "UNKNOWN"))
            yield _file_name(f"{msg.topic}/{name}"), head | flatten(decoded)


def _export(path: Path, folder: Path, globs: list[str] | None, quiet: bool = True) -> int:
    from uavlink.commands.progress import LogProgress

    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--csv {folder}: {exc}") from None
    columns: dict[str, dict[str, None]] = {}
    first_problems: list[str] = []
    with LogProgress(path, "CSV columns", quiet) as progress:
        for name, row in _rows(path, globs, first_problems, progress):  # pass 1: the columns
            cols = columns.setdefault(name, {})
            for k in row:
                cols.setdefault(k, None)
    files: dict[str, IO[str]] = {}
    writers: dict[str, csv.DictWriter[str]] = {}
    counts: dict[str, int] = {}
    problems: list[str] = []
    with LogProgress(path, "CSV rows", quiet) as progress:
        try:
            for name, row in _rows(path, globs, problems, progress):  # pass 2: the rows
                writer = writers.get(name)
                if writer is None:
                    files[name] = open(folder / name, "w", newline="", encoding="utf-8")  # noqa: SIM115
                    writer = csv.DictWriter(files[name], fieldnames=list(columns[name]))
                    writer.writeheader()
                    writers[name] = writer
                writer.writerow(row)
                counts[name] = counts.get(name, 0) + 1
        finally:
            for f in files.values():
                f.close()
    print(f"wrote {len(counts)} CSV files, {sum(counts.values())} rows, to {folder}")
    return _report_problems(problems)


def _export_tlog(path: Path, out: Path, globs: list[str] | None, quiet: bool = True) -> int:
    from uavlink.commands.progress import LogProgress
    from uavlink.log.tlog import write_tlog

    problems: list[str] = []
    try:
        with open(out, "wb") as f, LogProgress(path, "tlog", quiet) as progress:
            summary = write_tlog(_messages(path, globs, problems, progress), f)
    except OSError as exc:
        raise UserError(f"--tlog {out}: {exc}") from None
    vehicles = ", ".join(f"{sysid}: {n}" for sysid, n in sorted(summary.by_sysid.items()))
    left_out = (
        f"; {summary.left_out} messages left out (not one whole MAVLink frame)"
        if summary.left_out
        else ""
    )
    print(
        f"wrote {summary.frames} MAVLink frames (by source sysid: {vehicles or 'none'}) to {out}{left_out}"
    )
    return _report_problems(problems)


# -- entry --------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    path = existing_file(args.log)
    try:
        if args.log_command == "info":
            return _info_json(path) if args.json else _info(path)
        if args.log_command == "cat":
            return _cat(path, args.topics, args.json, sys.stdout)
        if args.csv is None and args.tlog is None:
            raise UserError("log export: say what to write: --csv DIR and/or --tlog OUT")
        tlog, quiet = args.tlog, args.quiet
        status = 0 if tlog is None else _export_tlog(path, Path(tlog), args.topics, quiet)
        if args.csv is not None:
            status = max(status, _export(path, Path(args.csv), args.topics, quiet))
        return status
    except LogError as exc:
        raise UserError(str(exc)) from None
    except BrokenPipeError:
        raise
    except OSError as exc:
        raise UserError(f"{path}: {exc}") from None
