"""Every Zenoh session has multicast scouting off and loopback endpoints; nothing binds
beyond 127.0.0.1 by default (docs/reference/conventions.md, "Network hygiene").

Checked on running processes: a swarm run (launcher with its router and clock, recorder,
vehicles, agents, ground station) and a standalone router; every TCP/UDP socket they hold
is read from ``/proc/<pid>/fd`` and ``/proc/<pid>/net/*``, and each child's Zenoh settings
are those its real command line (``/proc/<pid>/cmdline``) gives.
"""

from __future__ import annotations

import argparse
import importlib
import ipaddress
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uavlink.bus.session import ZenohOptions, config_dict, options_from_args, zenoh_config
from uavlink.cli import COMMANDS
from uavlink.commands.router import router_options
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, run_swarm
from uavlink.errors import UserError
from uavlink.process.ports import free_tcp_port
from uavlink.scenario import load_scenario

LOOPBACK = re.compile(r"^(tcp|udp)/127\.0\.0\.1:\d+$")


def _zenoh_commands() -> list[str]:
    names = []
    for name, (module, _) in COMMANDS.items():
        # router: no swarm, checked on its own below; run: the options are its router's,
        # whose sockets the running swarm below checks
        if name in ("router", "run"):
            continue
        parser = argparse.ArgumentParser()
        importlib.import_module(module).configure(parser)
        if any(a.dest == "zenoh_connect" for a in parser._actions):
            names.append(name)
    return names


def test_every_process_with_a_session_takes_the_zenoh_options() -> None:
    names = _zenoh_commands()
    assert {"agent", "clock"} <= set(names)
    for name in ("ground", "record", "replay"):
        if name in COMMANDS:
            assert name in names, name


def test_the_routers_default_config_listens_on_loopback_without_multicast() -> None:
    parser = argparse.ArgumentParser()
    importlib.import_module(COMMANDS["router"][0]).configure(parser)
    settings = config_dict(router_options(parser.parse_args([])))
    assert settings["scouting/multicast/enabled"] is False
    assert settings["listen/endpoints"] == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize("command", _zenoh_commands())
def test_default_session_config_is_loopback_without_multicast(command: str) -> None:
    module = importlib.import_module(COMMANDS[command][0])
    parser = argparse.ArgumentParser()
    module.configure(parser)
    required = {"agent": ["--sysid", "1", "--scenario", "paper-fig3"], "clock": ["--scenario", "paper-fig3"],
                "ground": ["--scenario", "paper-fig3"], "record": ["--log", "x.mcap"], "vehicle": ["--sysid", "1"], "replay": ["x.mcap", "--swarm", "replayed"]}  # fmt: skip
    try:
        args = parser.parse_args(required.get(command, []))
    except SystemExit:  # pragma: no cover - a command with other required options
        pytest.skip(f"{command} needs more options to parse")
    options = options_from_args(args)
    settings = config_dict(options)
    assert settings["scouting/multicast/enabled"] is False
    assert settings["connect/endpoints"] or settings["listen/endpoints"]
    assert all(
        LOOPBACK.match(e) for e in settings["connect/endpoints"] + settings["listen/endpoints"]
    )
    config = zenoh_config(options)  # the real zenoh.Config the process opens
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert all(LOOPBACK.match(e) for e in json.loads(config.get_json("connect/endpoints")))


def test_only_the_users_own_config_file_turns_multicast_on(tmp_path: Path) -> None:
    """A file that says nothing of scouting (Zenoh's default: on) leaves it off; a file
    that turns it on, on purpose, is the user's choice."""
    silent = tmp_path / "auth.json5"
    silent.write_text('{ connect: { endpoints: ["tcp/127.0.0.1:7999"] } }')
    config = zenoh_config(ZenohOptions(swarm="x", config_file=str(silent)))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7999"]
    commented = tmp_path / "commented.json5"
    commented.write_text("{ scouting: { multicast: { /* enabled: true */ enabled: false } } }")
    config = zenoh_config(ZenohOptions(swarm="x", config_file=str(commented)))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    scouting = tmp_path / "scouting.json5"
    scouting.write_text(
        '{ scouting: { multicast: { enabled: true } }, connect: { endpoints: ["tcp/127.0.0.1:7999"] } }'
    )
    assert "scouting/multicast/enabled" not in config_dict(
        ZenohOptions(swarm="x", config_file=str(scouting))
    )
    config = zenoh_config(ZenohOptions(swarm="x", config_file=str(scouting)))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is True


def test_bad_zenoh_options_are_user_errors() -> None:
    ns = argparse.Namespace(
        swarm="ok",
        zenoh_connect=["127.0.0.1:7447"],
        zenoh_listen=[],
        zenoh_mode="peer",
        zenoh_config=None,
    )
    with pytest.raises(UserError, match="PROTOCOL/ADDRESS"):
        options_from_args(ns)
    ns = argparse.Namespace(
        swarm="a/b", zenoh_connect=[], zenoh_listen=[], zenoh_mode="peer", zenoh_config=None
    )
    with pytest.raises(UserError, match="swarm"):
        options_from_args(ns)


# --- running processes ---------------------------------------------------------------------

_TABLES = ("tcp", "tcp6", "udp", "udp6", "raw", "raw6")


def _address(hex_addr: str) -> tuple[ipaddress.IPv4Address | ipaddress.IPv6Address, int]:
    """An address of /proc/net/{tcp,udp}[6]: host-order 32-bit words, then the port."""
    host, port = hex_addr.split(":")
    raw = bytes.fromhex(host)
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
    ip = ipaddress.IPv4Address(words) if len(words) == 4 else ipaddress.IPv6Address(words)
    return ip, int(port, 16)


def sockets_of(pid: int) -> list[tuple[str, tuple, tuple]]:
    """Every internet socket ``pid`` holds: (table, (local ip, port), (remote ip, port))."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:  # closed meanwhile
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    found = []
    for table in _TABLES:
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] in inodes:
                found.append((table, _address(fields[1]), _address(fields[2])))
    return found


_HOME = ipaddress.IPv4Address("127.0.0.1")


def _is_loopback(ip: ipaddress.IPv4Address | ipaddress.IPv6Address) -> bool:
    """127.0.0.1 itself (as IPv4 or IPv4-mapped IPv6): what the project binds and dials."""
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip == _HOME


def assert_loopback_only(name: str, pid: int, found: list | None = None) -> list:
    """Every socket of ``pid`` (or ``found``, read from it before) is bound to loopback
    and, if connected, connected to loopback."""
    found = sockets_of(pid) if found is None else found
    for table, (lip, lport), (rip, rport) in found:
        assert _is_loopback(lip), f"{name} (pid {pid}): {table} socket bound to {lip}:{lport}"
        assert (rip.is_unspecified and rport == 0) or _is_loopback(rip), (
            f"{name} (pid {pid}): {table} socket {lip}:{lport} connected to {rip}:{rport}"
        )
    return found


def _zenoh_settings_of(pid: int) -> dict:
    """The Zenoh settings a running ``python -m uavlink.cli COMMAND ...`` opened its session
    with: its real argv, parsed by that command's own parser."""
    argv = Path(f"/proc/{pid}/cmdline").read_bytes().rstrip(b"\0").decode().split("\0")
    command, rest = argv[3], argv[4:]
    assert argv[1:3] == ["-m", "uavlink.cli"], argv
    parser = argparse.ArgumentParser()
    importlib.import_module(COMMANDS[command][0]).configure(parser)
    return config_dict(options_from_args(parser.parse_args(rest)))


@pytest.mark.slow
def test_a_running_swarm_holds_loopback_sockets_only(tmp_path: Path) -> None:
    seen: dict[str, list] = {}
    settings: dict[str, dict] = {}
    pids: dict[str, int] = {}

    def hook(tick: int, h: SwarmHandles) -> None:
        if tick != 100 or seen:  # 2 s in: every participant up and flying
            return
        # Read here (the clock's thread, mid-run); checked below, in the test's thread.
        seen["launcher"] = sockets_of(os.getpid())
        pids["launcher"] = os.getpid()
        for name, child in h.children.items():
            seen[name] = sockets_of(child.pid)
            pids[name] = child.pid
            settings[name] = _zenoh_settings_of(child.pid)
        seen["endpoint"] = [h.zenoh_endpoint, h.port_base]

    sc = load_scenario("paper-fig3").replace(duration_s=3.0)
    options = SwarmOptions(scenario_ref="paper-fig3", vehicles_per_process=1)  # each on its own
    result = run_swarm(sc, tmp_path / "h.mcap", options, hook=hook)
    if result.process_logs is not None:
        shutil.rmtree(result.process_logs, ignore_errors=True)
    assert result.failure is None, result.failure
    endpoint, port_base = seen.pop("endpoint")
    for name, found in seen.items():
        assert_loopback_only(name, pids[name], found)
    router_port = int(endpoint.rsplit(":", 1)[1])
    names = {"recorder", "ground"} | {f"{r}-{i}" for r in ("vehicle", "agent") for i in (1, 2, 3)}
    assert set(settings) == names
    for name in names:  # each child: a client of the launcher's router, nothing else
        assert settings[name]["scouting/multicast/enabled"] is False, name
        assert settings[name]["mode"] == "client", name
        assert settings[name]["connect/endpoints"] == [endpoint], name
        assert settings[name]["listen/endpoints"] == [], name
        tcp = [s for s in seen[name] if s[0].startswith("tcp")]
        assert any(remote[1] == router_port for _, _, remote in tcp), (name, seen[name])
    for i in (1, 2, 3):  # the vehicles' MAVLink sockets, where the launcher put them
        assert any(
            t.startswith("udp") and local[1] == port_base + i
            for t, local, _ in seen[f"vehicle-{i}"]
        ), seen[f"vehicle-{i}"]
    launcher_tcp = [local for t, local, _ in seen["launcher"] if t.startswith("tcp")]
    assert router_port in {port for _, port in launcher_tcp}  # the router listens here


@pytest.mark.slow
def test_a_standalone_router_holds_loopback_sockets_only(tmp_path: Path) -> None:
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    errors = tmp_path / "router.err"
    with (
        errors.open("w") as err,
        subprocess.Popen(
            [sys.executable, "-m", "uavlink.cli", "router", "--zenoh-listen", endpoint],
            stdout=subprocess.PIPE, stderr=err, text=True,
        ) as proc,
    ):  # fmt: skip
        try:
            assert proc.stdout is not None
            line = proc.stdout.readline()  # printed once the session is open
            assert "listening on" in line, (line, proc.poll(), errors.read_text())
            found: list = []
            deadline = time.monotonic() + 30.0
            while not any(loc[1] == port for _, loc, _ in found) and time.monotonic() < deadline:
                found = assert_loopback_only("router", proc.pid)
                time.sleep(0.1)
            assert any(t.startswith("tcp") and loc[1] == port for t, loc, _ in found), found
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
