"""The host file of a multi-host run (uavlink/engines/hosts.py, docs/multihost.md): what it
means, and one line naming the key for each mistake."""

from __future__ import annotations

from pathlib import Path

import pytest

from uavlink.engines.hosts import HostFile, load_host_file, run_terms
from uavlink.errors import UserError
from uavlink.scenario import load_scenario
from uavlink.scenario.parser import with_law

GOOD = """
swarm = "lab"
port_base = 15000

[hosts.a]
address = "169.254.10.1"
router = ["tcp/169.254.10.1:7447"]
vehicles = "1"
agents = "2-3"
services = true

[hosts.b]
address = "169.254.10.2"
vehicles = [2, 3]
agents = "1"

[hosts.c]
address = "169.254.11.2"
connect = "tcp/169.254.10.2:7447"
"""


def _load(tmp_path: Path, text: str, ids: tuple[int, ...] = (1, 2, 3)) -> HostFile:
    path = tmp_path / "hosts.toml"
    path.write_text(text)
    return load_host_file(path, ids)


def test_a_host_file_says_what_each_host_runs(tmp_path: Path) -> None:
    hosts = _load(tmp_path, GOOD)
    assert (hosts.swarm, hosts.port_base) == ("lab", 15000)
    a, b, c = (hosts.host(n) for n in "abc")
    assert a.services and not b.services and not c.services
    assert (a.vehicles, a.agents, b.vehicles, b.agents) == ((1,), (2, 3), (2, 3), (1,))
    assert (c.vehicles, c.agents) == ((), ())
    assert a.connect == () and b.connect == a.router  # by default: the services host's router
    assert c.connect == ("tcp/169.254.10.2:7447",)  # its own
    assert hosts.vehicle_address(1) == "169.254.10.1"
    assert hosts.vehicle_address(3) == "169.254.10.2"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("port_base = 15000", "port_base = 65534"), "port_base: expected a positive integer"),
        (('swarm = "lab"', 'swarm = "a/b"'), "swarm:"),
        (('swarm = "lab"', 'swarm = "lab"\nspeed = 2'), "speed: unknown key"),
        (("services = true", "services = true\nvehicle = 1"), "hosts.a.vehicle: unknown key"),
        (('agents = "1"', 'agents = "1,2"'), "hosts.b.agents: 2 runs on host a already"),
        (('agents = "1"', 'agents = ""'), "agents [1] run on no host"),
        (('vehicles = "1"', 'vehicles = "1,4"'), "hosts.a.vehicles: 4 is not a vehicle"),
        (("services = true", "services = false"), "exactly one host must have services = true"),
        (
            ('address = "169.254.10.2"', 'address = "udp:1.2.3.4:5"'),
            "hosts.b.address: expected a HOST",
        ),
        (
            ('router = ["tcp/169.254.10.1:7447"]', 'router = ["169.254.10.1:7447"]'),
            "hosts.a.router",
        ),
        (
            ('router = ["tcp/169.254.10.1:7447"]', "router = []"),
            "hosts.b.connect: give the routers",
        ),
        (("[hosts.c]", "[hosts.c]\nservices = 1"), "hosts.c.services: expected true or false"),
        (("port_base = 15000", "port_base = [1"), "not valid TOML"),
    ],
)
def test_each_mistake_is_one_line_naming_its_key(
    tmp_path: Path, change: tuple[str, str], message: str
) -> None:
    old, new = change
    assert old in GOOD
    with pytest.raises(UserError) as info:
        _load(tmp_path, GOOD.replace(old, new, 1))
    text = str(info.value)
    assert message in text and "\n" not in text
    assert text.startswith(str(tmp_path / "hosts.toml"))


def test_an_unknown_host_names_the_hosts(tmp_path: Path) -> None:
    hosts = _load(tmp_path, GOOD)
    with pytest.raises(UserError, match=r"--host 'd': not a host of .* \(hosts: a, b, c\)"):
        hosts.host("d")


def test_an_external_agent_runs_on_no_host(tmp_path: Path) -> None:
    """`--external-agent 2`: vehicle 2 still runs on a host, its agent on none."""
    path = tmp_path / "hosts.toml"
    path.write_text(GOOD.replace('agents = "2-3"', 'agents = "3"'))
    hosts = load_host_file(path, (1, 2, 3), external=(2,))
    assert hosts.host("a").agents == (3,) and hosts.vehicle_address(2) == "169.254.10.2"
    with pytest.raises(UserError, match=r"agents \[2\] run on no host"):
        load_host_file(path, (1, 2, 3))  # without it, agent 2 is missing
    path.write_text(GOOD)
    with pytest.raises(UserError) as raised:
        load_host_file(path, (1, 2, 3), external=(2,))
    assert str(raised.value) == (
        f"{path}: hosts.a.agents: 2 has an external agent (--external-agent),"
        " so no uavlink agent on any host"
    )


# -- the terms every host must share -------------------------------------------------------


def test_run_terms_name_what_every_host_must_share_and_never_the_key() -> None:
    scenario = load_scenario("paper-fig3")
    key = bytes(range(32))
    terms = run_terms(scenario, realtime=False, signing_key=key)
    assert sorted(terms) == ["clock", "external agents", "law", "scenario", "seed", "signing key"]
    assert terms["law"] == "uavlink" and terms["clock"] == "lockstep"
    assert terms["seed"] == str(scenario.seed)
    assert terms["scenario"].startswith("paper-fig3 (")
    assert key.hex() not in "".join(terms.values())
    same = run_terms(load_scenario("paper-fig3"), realtime=False, signing_key=key)
    assert same == terms  # what another host with the same run says
    others = [
        run_terms(scenario.replace(seed=scenario.seed + 1), realtime=False, signing_key=key),
        run_terms(with_law(scenario, "paper"), realtime=False, signing_key=key),
        run_terms(scenario, realtime=True, signing_key=key),
        run_terms(scenario, realtime=False, signing_key=bytes(32)),
        run_terms(scenario, realtime=False, signing_key=None),
        run_terms(scenario.replace(duration_s=5.0), realtime=False, signing_key=key),
        run_terms(scenario, realtime=False, signing_key=key, external=(2,)),
    ]
    assert [sorted(n for n in terms if other[n] != terms[n]) for other in others] == [
        ["seed"],
        ["law", "scenario"],
        ["clock"],
        ["signing key"],
        ["signing key"],
        [],
        ["external agents"],
    ]
