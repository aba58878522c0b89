"""`uavlink router --count-denials` (docs/reference/cli.md): a real router with the guest
gateway's list, real guest sessions, the count file read back (docs/security.md "Denials are
counted")."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from uavlink.bus.session import ZenohOptions, zenoh_config
from uavlink.bus.trust import RunAccess
from uavlink.process.ports import free_tcp_port

CLI = [sys.executable, "-m", "uavlink.cli"]


def _wait(predicate, timeout_s: float, what: str):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"not within {timeout_s:g} s: {what}")


def _counts(path: Path) -> dict[str, int]:
    try:
        return json.loads(path.read_text())["denied"]
    except (OSError, ValueError, KeyError):
        return {}


def test_a_router_counts_each_denied_write_of_a_guest_and_its_stdout_stays_its_own(
    tmp_path: Path,
) -> None:
    access = RunAccess("s1", tmp_path)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    counts = tmp_path / "denials.json"
    out, err = tmp_path / "stdout", tmp_path / "stderr"
    with out.open("wb") as stdout, err.open("wb") as stderr:
        router = subprocess.Popen(
            [*CLI, "router", "--zenoh-listen", endpoint, "--zenoh-config",
             str(access.gateway_config()), "--count-denials", str(counts)],
            stdin=subprocess.DEVNULL, stdout=stdout, stderr=stderr, start_new_session=True,
            env={k: v for k, v in os.environ.items() if k != "UAVLINK_PARENT_PID"},
        )  # fmt: skip
    guest = access.credentials["guest"]
    options = ZenohOptions(swarm="s1", connect=(endpoint,), credentials=guest)
    sessions: list[zenoh.Session] = []
    try:
        _wait(lambda: "listening" in out.read_text(), 60.0, "the router's first line")
        watcher, writer = (zenoh.open(zenoh_config(options)) for _ in range(2))
        sessions += [watcher, writer]
        got: list[str] = []
        watcher.declare_subscriber("uavlink/s1/**", lambda s: got.append(str(s.key_expr)))
        time.sleep(0.5)  # (the subscription reaches the router)
        for n in range(8):
            writer.put(f"uavlink/s1/_flush/{n:032x}", b"forged")
        publisher = writer.declare_publisher("uavlink/s1/clock")
        for _ in range(3):
            publisher.put(b"forged")
        writer.delete("uavlink/s1/obstacles")
        writer.put("uavlink/s1/vehicle/2/mavlink/up", b"forged")
        writer.put("elsewhere/x y/\x1b[31mkey", b"forged")
        token = writer.liveliness().declare_token("uavlink/s1/alive/vehicle/9")
        expected = {
            "guest put _flush/*": 8,
            "guest put clock": 3,
            "guest delete obstacles": 1,
            "guest put vehicle/*/mavlink/up": 1,
            "guest put other": 1,
            "guest liveliness_token alive/*": 1,
        }
        _wait(lambda: _counts(counts) == expected, 30.0, f"{expected}, got {_counts(counts)}")
        token.undeclare()
        assert got == []  # denied at the router: the other guest received none of it
    finally:
        for session in sessions:
            session.close()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(router.pid, signal.SIGINT)
        try:
            code = router.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(router.pid, signal.SIGKILL)
            router.wait(10.0)  # (reaped: no process left behind for the next test)
            raise
    assert code == 0, err.read_text()[-2000:]
    assert _counts(counts) == expected  # its final write, at its stop
    lines = out.read_text().splitlines()
    assert len(lines) == 1 and lines[0].startswith("zenoh router "), lines[:5]
