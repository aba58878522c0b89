"""One UDP address syntax for every option (docs/reference/cli.md, "UDP addresses").

A table of what :func:`uavlink.process.addresses.parse_udp` takes and refuses (the inputs the four
parsers it replaced accepted, and those they got wrong), then the options of every command
that takes an address, through the real CLI: one line naming the option, exit status 2.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from uavlink.cli import main
from uavlink.errors import UserError
from uavlink.process.addresses import ids_text, parse_host, parse_ids, parse_udp
from uavlink.process.ports import free_tcp_port

VALID = [
    ("udp:127.0.0.1:14550", ("127.0.0.1", 14550)),
    ("udp:localhost:5", ("localhost", 5)),
    ("localhost:5", ("localhost", 5)),  # the udp: may be left out
    ("127.0.0.1:65535", ("127.0.0.1", 65535)),
    ("udp::14551", ("127.0.0.1", 14551)),  # an empty HOST is 127.0.0.1
    ("udp:14552", ("127.0.0.1", 14552)),
    ("udp:10.0.0.5:1", ("10.0.0.5", 1)),
    ("udp:gcs.example:14550", ("gcs.example", 14550)),  # a name, resolved where it is used
]

INVALID = [
    "",
    "udp:",
    "udp:127.0.0.1",  # no port
    "udp:127.0.0.1:",
    "udp:nowhere",
    "127.0.0.1",
    "14550",  # a bare port needs the udp:
    "udp:127.0.0.1:x",
    "udp:127.0.0.1:-1",
    "udp:127.0.0.1:+5",
    "udp:127.0.0.1:0",  # port 0 only where the option listens
    "udp:127.0.0.1:70000",
    "udp:h:70000",
    "udp:127.0.0.1:000014550",
    "udp:127.0.0.1:١٤٥٥٠",  # non-ASCII digits
    "tcp:127.0.0.1:5760",  # another scheme
    "tcp:1.2.3.4:x",
    "udpin:127.0.0.1:14550",  # MAVProxy's syntax, not ours
    "udpout:127.0.0.1:14550",
    "udp:[::1]:14550",  # IPv6: every uavlink socket is IPv4
    "udp:::1:14550",
    "udp:a b:14550",
    "udp://127.0.0.1:14550",
]


@pytest.mark.parametrize(("text", "expected"), VALID)
def test_valid_addresses(text: str, expected: tuple[str, int]) -> None:
    assert parse_udp(text, "--out") == expected
    assert parse_udp(text, "--listen", listen=True) == expected


@pytest.mark.parametrize("text", INVALID)
def test_invalid_addresses_are_one_user_error(text: str) -> None:
    with pytest.raises(UserError) as info:
        parse_udp(text, "--gcs")
    message = str(info.value)
    assert message.startswith("--gcs: expected udp:HOST:PORT with PORT 1-65535")
    assert message.endswith(f"got {text!r}")
    assert "\n" not in message


def test_port_zero_only_where_the_option_listens() -> None:
    assert parse_udp("udp:127.0.0.1:0", "--listen", listen=True) == ("127.0.0.1", 0)
    assert parse_udp("udp::0", "--gcs-listen", listen=True) == ("127.0.0.1", 0)
    with pytest.raises(UserError, match=r"^--listen: expected udp:HOST:PORT with PORT 0-65535"):
        parse_udp("udp:127.0.0.1:65536", "--listen", listen=True)


VEHICLE = [
    "vehicle",
    "--sysid",
    "1",
    "--listen",
    "udp:127.0.0.1:0",
    "--clock",
    "free",
    "--duration",
    "0.1",
]
AGENT = ["agent", "--scenario", "paper-fig3", "--sysid", "1", "--zenoh-connect", "DEAD"]
BRIDGE = ["ground", "--bridge-only", "--zenoh-connect", "DEAD"]


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        ([*VEHICLE, "--out", "tcp:127.0.0.1:5760"], "--out"),
        ([*VEHICLE, "--out", "udp:127.0.0.1:0"], "--out"),
        ([*VEHICLE, "--listen", "udp:[::1]:0"], "--listen"),
        ([*AGENT, "--vehicle", "udp:1:x"], "--vehicle"),
        ([*BRIDGE, "--gcs", "udpin:127.0.0.1:14550"], "--gcs"),
        ([*BRIDGE, "--gcs", "udp::1", "--gcs-listen", "udp:h"], "--gcs-listen"),
        (["replay", "no-such.mcap", "--no-zenoh", "--mavlink", "udp:[::1]:14550"], "--mavlink"),
    ],
)
def test_every_address_option_says_the_same_in_one_line(
    argv: list[str], option: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each command refuses a bad address before it opens anything: exit 2, one line.

    (Where an old parser took the address, the command is bounded: a short free-running
    vehicle, a Zenoh endpoint where nothing listens.)"""
    dead = f"tcp/127.0.0.1:{free_tcp_port()}"
    assert main([dead if a == "DEAD" else a for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert f"{option}: expected udp:HOST:PORT with PORT " in err, err
    assert "docs/reference/cli.md" in err


@pytest.mark.parametrize(
    ("text", "ids"),
    [("3", [3]), ("1-4", [1, 2, 3, 4]), ("1-4,7,9", [1, 2, 3, 4, 7, 9]), (" 2 , 5-6", [2, 5, 6]),
     ("255", [255])],
)  # fmt: skip
def test_vehicle_id_lists(text: str, ids: list[int]) -> None:
    assert parse_ids(text, "--sysid") == ids
    assert parse_ids(ids_text(ids), "--sysid") == ids  # the launcher's spelling reads back


@pytest.mark.parametrize(
    "text", ["", "0", "256", "1-256", "4-1", "1,1", "1-3,2", "a", "1-", "-3", "1.5"]
)
def test_bad_vehicle_id_lists_are_one_line(text: str) -> None:
    with pytest.raises(UserError, match="--sysid") as caught:
        parse_ids(text, "--sysid")
    assert "\n" not in str(caught.value)


def test_a_port_range_is_picked_below_the_kernels_ephemeral_ports() -> None:
    """A swarm's vehicle ports are found free, then bound seconds later, while its agents
    bind sockets to port 0: picked among the ephemeral ports, one could be taken meanwhile
    (a 100-vehicle run once failed to start so)."""
    from uavlink.process.ports import ephemeral_ports, free_udp_base

    low, high = ephemeral_ports()
    assert 1024 <= low <= high <= 65535
    for _ in range(20):
        base = free_udp_base(range(1, 101))
        assert 20000 <= base and base + 100 < low


@pytest.mark.parametrize("text", ["127.0.0.1", "169.254.10.1", "0.0.0.0", "host-a.lab"])
def test_a_bare_host(text: str) -> None:
    assert parse_host(text, "--bind") == text


@pytest.mark.parametrize("text", ["", "udp:1.2.3.4", "1.2.3.4:5", "::1", "a b", "tcp/1.2.3.4"])
def test_a_bad_bare_host_is_one_user_error(text: str) -> None:
    with pytest.raises(UserError, match=r"^--bind: expected a HOST \(an IPv4 address"):
        parse_host(text, "--bind")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            [
                "vehicle",
                "--sysid",
                "1-2",
                "--bind",
                "udp:1.2.3.4:5",
                "--clock",
                "free",
                "--duration",
                "0.1",
            ],
            "--bind: expected a HOST",
        ),
        ([*AGENT, "--bind", "1.2.3.4:5"], "--bind: expected a HOST"),
        ([*AGENT, "--vehicle-host", "udp:h:1"], "--vehicle-host: expected a HOST"),
        (
            ["run", "--zenoh-listen", "127.0.0.1:7447"],
            "--zenoh-listen '127.0.0.1:7447': expected PROTOCOL/ADDRESS",
        ),
        (["run", "--hosts", "hosts.toml"], "--hosts FILE and --host NAME go together"),
        (
            ["run", "--hosts", str(Path(__file__).with_name("hosts-example.toml")), "--host", "b"],
            "--hosts: the hosts' routers authenticate one another",
        ),
        (
            ["run", "--engine", "batch", "--zenoh-connect", "tcp/127.0.0.1:7447"],
            "--zenoh-connect needs the swarm engine",
        ),
        (["run", "--gcs-listen", "udp:127.0.0.1:0"], "--gcs-listen needs --gcs"),
    ],
)
def test_the_multihost_options_refuse_bad_values_in_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    dead = f"tcp/127.0.0.1:{free_tcp_port()}"
    assert main([dead if a == "DEAD" else a for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert message in err, err
