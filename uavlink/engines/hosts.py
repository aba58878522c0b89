"""A host file: one scenario spread over several hosts (``uavlink run SCENARIO --hosts FILE
--host NAME``; docs/multihost.md).

A small TOML file that every host reads the same::

    swarm = "lab"            # the swarm name every host uses (keys under uavlink/lab/)
    port_base = 15000        # vehicle N listens on port_base + N, on its host's address

    [hosts.a]
    address = "169.254.10.1" # its vehicles listen here; the hosts of their agents reach it
    router = ["tcp/169.254.10.1:7447"]   # its router listens here (for the other routers)
    vehicles = "1"           # ids, as --sysid takes them: "1-4", "1-4,7"; or a list
    agents = "2-3"
    services = true          # the lockstep clock, ground station and recorder run here

    [hosts.b]
    address = "169.254.10.2"
    connect = ["tcp/169.254.10.1:7447"]  # the routers it joins (default: the services host's)
    vehicles = "2-3"
    agents = "1"

Every vehicle of the scenario runs on exactly one host, and so does its agent (on the same
host or another one); exactly one host runs the services. Mistakes are one
``FILE: hosts.NAME.KEY: problem`` line (a :class:`UserError`).
"""

from __future__ import annotations

import hashlib
import json
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uavlink.bus.keys import key, swarm_prefix
from uavlink.bus.session import check_endpoint
from uavlink.errors import UserError
from uavlink.process.addresses import parse_host, parse_ids

__all__ = [
    "HostFile",
    "HostPlan",
    "check_run_terms",
    "load_host_file",
    "run_terms",
    "serve_run_terms",
]


@dataclass(frozen=True)
class HostPlan:
    """What one host runs, and where the others find it."""

    name: str
    address: str  # its vehicles' sockets listen here (port_base + id)
    router: tuple[str, ...]  # its router's listen endpoints for the other hosts' routers
    connect: tuple[str, ...]  # the routers its router joins
    vehicles: tuple[int, ...]
    agents: tuple[int, ...]
    services: bool


@dataclass(frozen=True)
class HostFile:
    """A validated host file (:func:`load_host_file`)."""

    source: str
    swarm: str
    port_base: int
    hosts: tuple[HostPlan, ...]

    def host(self, name: str) -> HostPlan:
        """The plan of host ``name``; a UserError naming the hosts otherwise."""
        for plan in self.hosts:
            if plan.name == name:
                return plan
        names = ", ".join(p.name for p in self.hosts)
        raise UserError(f"--host {name!r}: not a host of {self.source} (hosts: {names})")

    def vehicle_address(self, sysid: int) -> str:
        """The address vehicle ``sysid`` listens on (its host's)."""
        return next(p.address for p in self.hosts if sysid in p.vehicles)


_HOST_KEYS = {"address", "router", "connect", "vehicles", "agents", "services"}


def _ids(source: str, where: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, str):
        return tuple(parse_ids(value, f"{source}: {where}")) if value.strip() else ()
    if isinstance(value, list) and all(
        isinstance(v, int) and not isinstance(v, bool) for v in value
    ):
        return tuple(parse_ids(",".join(map(str, value)), f"{source}: {where}")) if value else ()
    raise UserError(f'{source}: {where}: expected ids like "1-4,7" or a list of integers')


def _endpoints(source: str, where: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise UserError(f'{source}: {where}: expected Zenoh endpoints like ["tcp/HOST:7447"]')
    return tuple(check_endpoint(v, f"{source}: {where}") for v in value)


def _one_host(source: str, name: str, table: Any) -> tuple[HostPlan, bool]:
    """A host's plan, and whether its file named ``connect`` itself."""
    where = f"hosts.{name}"
    if not isinstance(table, dict):
        raise UserError(f"{source}: {where}: expected a table")
    unknown = sorted(set(table) - _HOST_KEYS)
    if unknown:
        raise UserError(
            f"{source}: {where}.{unknown[0]}: unknown key (known: {', '.join(sorted(_HOST_KEYS))})"
        )
    address = table.get("address", "127.0.0.1")
    if not isinstance(address, str):
        raise UserError(f"{source}: {where}.address: expected a HOST string")
    services = table.get("services", False)
    if not isinstance(services, bool):
        raise UserError(f"{source}: {where}.services: expected true or false")
    plan = HostPlan(
        name=name,
        address=parse_host(address, f"{source}: {where}.address"),
        router=_endpoints(source, f"{where}.router", table.get("router", [])),
        connect=_endpoints(source, f"{where}.connect", table.get("connect", [])),
        vehicles=_ids(source, f"{where}.vehicles", table.get("vehicles", [])),
        agents=_ids(source, f"{where}.agents", table.get("agents", [])),
        services=services,
    )
    return plan, "connect" in table


def load_host_file(
    path: str | Path, vehicle_ids: Sequence[int], external: Sequence[int] = ()
) -> HostFile:
    """Read and check the host file at ``path`` for a scenario of ``vehicle_ids``, the
    vehicles ``external`` flown by no uavlink agent (``--external-agent``)."""
    source = str(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UserError(f"--hosts {source}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{source}: not valid TOML: {exc}") from None
    unknown = sorted(set(data) - {"swarm", "port_base", "hosts"})
    if unknown:
        raise UserError(f"{source}: {unknown[0]}: unknown key (known: hosts, port_base, swarm)")
    swarm = data.get("swarm")
    try:
        swarm_prefix(swarm if isinstance(swarm, str) else "")
    except ValueError as exc:
        raise UserError(f"{source}: swarm: {exc}") from None
    assert isinstance(swarm, str)
    port_base = data.get("port_base")
    top = max(vehicle_ids, default=0)
    if not (
        isinstance(port_base, int)
        and not isinstance(port_base, bool)
        and port_base >= 1
        and port_base + top <= 65535
    ):
        raise UserError(
            f"{source}: port_base: expected a positive integer with port_base + {top} <= 65535"
        )
    hosts_table = data.get("hosts")
    if not isinstance(hosts_table, dict) or not hosts_table:
        raise UserError(f"{source}: hosts: expected one [hosts.NAME] table per host")
    parsed = [_one_host(source, name, table) for name, table in hosts_table.items()]
    services = [plan for plan, _ in parsed if plan.services]
    if len(services) != 1:
        raise UserError(
            f"{source}: exactly one host must have services = true, found {len(services)}"
        )
    hosts = []
    for plan, named_connect in parsed:
        if not plan.services and not named_connect:
            if not services[0].router:
                raise UserError(
                    f"{source}: hosts.{plan.name}.connect: give the routers it joins"
                    f" (hosts.{services[0].name}.router is empty)"
                )
            plan = HostPlan(**{**plan.__dict__, "connect": services[0].router})
        hosts.append(plan)
    for role in ("vehicles", "agents"):
        owner: dict[int, str] = {}
        for plan in hosts:
            for i in getattr(plan, role):
                if i in owner:
                    raise UserError(
                        f"{source}: hosts.{plan.name}.{role}: {i} runs on host {owner[i]} already"
                    )
                if i not in vehicle_ids:
                    raise UserError(
                        f"{source}: hosts.{plan.name}.{role}: {i} is not a vehicle of the"
                        f" scenario (ids {list(vehicle_ids)})"
                    )
                if role == "agents" and i in external:
                    raise UserError(
                        f"{source}: hosts.{plan.name}.agents: {i} has an external agent"
                        " (--external-agent), so no uavlink agent on any host"
                    )
                owner[i] = plan.name
        needed = [i for i in vehicle_ids if role == "vehicles" or i not in external]
        missing = [i for i in needed if i not in owner]
        if missing:
            raise UserError(f"{source}: {role} {missing[:5]} run on no host")
    return HostFile(source=source, swarm=swarm, port_base=port_base, hosts=tuple(hosts))


# -- every host flies the same run --------------------------------------------------------

TERMS_KIND = "run/terms"  # the services host's queryable: the terms of its run


def run_terms(
    scenario: Any,
    *,
    realtime: bool,
    signing_key: bytes | None,
    external: Sequence[int] = (),
) -> dict[str, str]:
    """What every host's processes must agree on, by name: the scenario they load (its
    text, as a digest; ``--law`` rewrites it), the law, the seed (``--seed`` or the
    scenario's), the clock, the vehicles with an external agent, and the signing key, as a
    digest so that it is never sent. (Not the duration: the services host's clock says
    which tick is the last.)"""

    def digest(data: bytes) -> str:
        return hashlib.sha256(data).hexdigest()[:16]

    key = "none" if signing_key is None else digest(b"uavlink run terms" + signing_key)
    return {
        "scenario": f"{scenario.name} ({digest(scenario.text.encode())})",
        "law": str(scenario.gains.law),
        "seed": str(scenario.seed),
        "clock": "real time" if realtime else "lockstep",
        "external agents": ",".join(map(str, sorted(external))) or "none",
        "signing key": key,
    }


def serve_run_terms(session: Any, swarm: str, terms: dict[str, str]) -> Any:
    """The services host answers :data:`TERMS_KIND` queries with ``terms`` (JSON); the
    queryable, to undeclare."""
    payload = json.dumps(terms, sort_keys=True)

    def reply(query: Any) -> None:
        query.reply(query.key_expr, payload)

    return session.declare_queryable(key(swarm, TERMS_KIND), reply)


def check_run_terms(
    session: Any, swarm: str, terms: dict[str, str], timeout_s: float, stop: Any
) -> bool:
    """Wait (up to ``timeout_s``, or until ``stop`` is set) for the services host's terms
    and compare them with this host's: True if they agree, a :class:`UserError` naming
    every difference if not, False if no services host answered."""
    deadline = time.monotonic() + timeout_s
    while not stop.is_set():
        for reply in session.get(key(swarm, TERMS_KIND), timeout=1.0):
            if reply.ok is None:
                continue
            try:
                theirs = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                continue
            if not isinstance(theirs, dict):
                continue
            names = [name for name, mine in terms.items() if theirs.get(name) != mine]
            if "law" in names:  # (--law rewrites the scenario's text: say the cause only)
                names.remove("scenario")
            differ = [
                f"{name} {terms[name]} here, {theirs.get(name, 'not said')} on the services host"
                for name in names
            ]
            if differ:
                raise UserError(
                    "this host's run differs from the services host's: " + "; ".join(differ)
                )
            return True
        if time.monotonic() > deadline:
            return False
        stop.wait(0.2)
    return False
