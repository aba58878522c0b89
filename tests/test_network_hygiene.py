"""Every Zenoh session has multicast scouting off and loopback endpoints; nothing binds
beyond 127.0.0.1 by default (docs/reference/conventions.md, "Network hygiene")."""

from __future__ import annotations

import argparse
import importlib
import json
import re
from pathlib import Path

import pytest

from uavlink.bus import ZenohOptions, config_dict, options_from_args, zenoh_config
from uavlink.cli import COMMANDS
from uavlink.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [p for d in ("uavlink", "vehicles", "ground") for p in (ROOT / d).rglob("*.py")]
LOOPBACK = re.compile(r"^(tcp|udp)/127\.0\.0\.1:\d+$")


def _zenoh_commands() -> list[str]:
    names = []
    for name, (module, _) in COMMANDS.items():
        if name == "router":  # no swarm: checked on its own below
            continue
        parser = argparse.ArgumentParser()
        importlib.import_module(module).configure(parser)
        if any(a.dest == "zenoh_connect" for a in parser._actions):
            names.append(name)
    return names


def test_every_process_with_a_session_takes_the_zenoh_options() -> None:
    names = _zenoh_commands()
    assert {"agent", "clock"} <= set(names)
    router = (ROOT / "uavlink" / "commands" / "router.py").read_text()
    assert '("tcp/127.0.0.1:7447",)' in router  # the router's default listen endpoint
    for name in ("ground", "record", "replay"):
        if name in COMMANDS:
            assert name in names, name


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


def test_user_config_file_cannot_turn_multicast_back_on(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text(
        '{ scouting: { multicast: { enabled: true } }, connect: { endpoints: ["tcp/127.0.0.1:7999"] } }'
    )
    config = zenoh_config(ZenohOptions(swarm="x", config_file=str(path)))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7999"]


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


def test_sessions_are_only_opened_through_bus() -> None:
    offenders = [
        str(p.relative_to(ROOT))
        for p in SOURCES
        if "zenoh.open(" in p.read_text() and p.name != "bus.py"
    ]
    assert offenders == []


def test_sockets_bind_to_loopback_or_a_configured_address() -> None:
    binds = []
    for path in SOURCES:
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            if ".bind(" in line:
                binds.append((path.relative_to(ROOT), lineno, line.strip()))
    assert binds, "expected to find the project's socket binds"
    for where, lineno, line in binds:
        assert "0.0.0.0" not in line, f"{where}:{lineno}: {line}"  # allow: the check
        assert '""' not in line, f"{where}:{lineno}: {line}"


def test_swarm_children_connect_to_loopback_only() -> None:
    source = (ROOT / "uavlink" / "swarm.py").read_text()
    assert 'f"tcp/127.0.0.1:{port}"' in source
    assert "0.0.0.0" not in source  # allow: the check
