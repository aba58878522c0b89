"""``uavlink run [SCENARIO]``: fly a scenario, record it to MCAP, print a summary and the log.

Exit status (docs/swarm.md "Exit status"): 0 a clean run; 1 the run was not clean (a
participant lost, the recorder or ground station died, a child failed to start or did not
exit 0, the log unreadable); 2 a usage error; 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uavlink.cli import (
    SCENARIO_HELP,
    SCENARIO_METAVAR,
    add_force_argument,
    add_log_rate_argument,
    default_log_path,
    log_every_of,
    writable_log_path,
)
from uavlink.commands.flights import Flight, SwarmFlight, fly_batch, fly_swarm
from uavlink.core.laws import LAWS
from uavlink.errors import UserError
from uavlink.log.live import add_foxglove_argument, check_foxglove_port
from uavlink.scenario import DEFAULT_SCENARIO, Scenario, load_scenario, with_law

if TYPE_CHECKING:
    from rich.console import Console

ENGINES = ("swarm", "batch")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario", nargs="?", default=DEFAULT_SCENARIO, metavar=SCENARIO_METAVAR,
        help=f"{SCENARIO_HELP} (default {DEFAULT_SCENARIO})",
    )  # fmt: skip
    parser.add_argument(
        "--engine", choices=ENGINES, default="swarm",
        help="swarm: vehicles and agents as processes over MAVLink and Zenoh (default); batch: all in one process",
    )  # fmt: skip
    parser.add_argument(
        "--log", metavar="PATH", help="MCAP log to write (default logs/<scenario>-<time>.mcap)"
    )
    add_force_argument(parser)
    parser.add_argument(
        "--swarm", metavar="NAME",
        help="the run's swarm name, its Zenoh keys' uavlink/NAME/ and its log's metadata"
        " (default: the scenario's name; runs meet only on routers joined with --zenoh-*"
        " or --hosts, and a run refuses a name already flying there: docs/swarm.md)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument(
        "--law", choices=tuple(LAWS),
        help="override the scenario's control law: uavlink (the project's, the default) or"
        " paper (Eqs. 11-23 as printed: no prediction, look-ahead or limit; docs/paper-notes.md)",
    )  # fmt: skip
    parser.add_argument(
        "--duration", type=float, metavar="S", help="override the scenario's duration (s)"
    )
    add_pacing_arguments(
        parser, realtime_help="swarm engine: pace by the wall clock instead of lockstep"
    )
    parser.add_argument(
        "--vehicles-per-process", type=int, metavar="K",
        help="swarm engine: vehicles one vehicle process hosts, each still its own MAVLink"
        " endpoint, and agents one agent process runs (default: one process of each up to 24"
        " vehicles, else one of each per core; 1: a process per vehicle and per agent);"
        " results do not depend on it",
    )  # fmt: skip
    add_log_rate_argument(parser)
    parser.add_argument(
        "--no-mavlink", dest="mavlink", action="store_false",
        help="batch engine: log no MAVLink (by default its log has each vehicle's and agent's"
        " frames, as a swarm's has, at about 0.15 ms of CPU a vehicle-tick: docs/logs.md)",
    )  # fmt: skip
    parser.add_argument(
        "--external-agent", metavar="IDS", action="append", default=[],
        help="swarm engine: fly these vehicles (1-4, or 2,5; repeatable) without a uavlink agent:"
        " software of yours flies them over MAVLink (their address is printed at start) and the"
        " vehicle publishes its own state (docs/testing.md)",
    )  # fmt: skip
    parser.add_argument(
        "--gcs", metavar="udp:HOST:PORT", action="append", default=[],
        help="swarm engine: every vehicle's MAVLink to a ground station there, through the"
        " ground station's GCS bridge (repeatable; docs/bridge.md)",
    )  # fmt: skip
    parser.add_argument(
        "--monitor", action="store_true",
        help="swarm engine: the ground station's live table of the swarm on the terminal"
        " instead of the progress bar (one line per event when stderr is not a terminal)",
    )  # fmt: skip
    add_foxglove_argument(
        parser, "swarm engine: serve the log's channels live, as they are recorded,"
    )
    parser.add_argument(
        "--gcs-listen", metavar="udp:HOST:PORT",
        help="swarm engine, with --gcs: where the GCS bridge listens (default udp:127.0.0.1:0;"
        " docs/bridge.md)",
    )  # fmt: skip
    add_router_arguments(parser)
    from uavlink.process.signing import add_signing_key_argument

    add_signing_key_argument(
        parser,
        "swarm engine: every vehicle, agent and the GCS bridge sign with it and refuse"
        " what is not signed with it; the children get it in their environment",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--json",
        action="store_true",
        help="print the run's summary as one JSON document on stdout instead of text",
    )


def add_router_arguments(parser: argparse.ArgumentParser) -> None:
    """The swarm engine's router and hosts (docs/multihost.md)."""
    from uavlink.bus.session import add_endpoint_option

    group = parser.add_argument_group(
        "the run's Zenoh router, and one run over several hosts (docs/multihost.md)"
    )
    add_endpoint_option(
        group, "--zenoh-listen",
        "swarm engine: the run's router also listens here, for other hosts' routers (repeatable;"
        " it always listens on a free loopback port for its own processes)",
    )  # fmt: skip
    add_endpoint_option(
        group, "--zenoh-connect", "swarm engine: the run's router joins the router there (repeatable)"
    )  # fmt: skip
    group.add_argument(
        "--zenoh-config", metavar="FILE",
        help="swarm engine: a Zenoh JSON5 config for the run's router (TLS, auth, ACL); the"
        " endpoints above replace its own",
    )  # fmt: skip
    group.add_argument(
        "--hosts", metavar="FILE",
        help="swarm engine: a host file (TOML) spreading the scenario over hosts; needs --host",
    )  # fmt: skip
    group.add_argument(
        "--host", metavar="NAME",
        help="with --hosts: the host this is; it runs that host's vehicles and agents, and the"
        " clock, ground station and recorder if it is the services host",
    )  # fmt: skip


def router_options_of(
    args: argparse.Namespace, scenario: Scenario, external: tuple[int, ...] = ()
) -> dict[str, Any]:
    """``--zenoh-*``, ``--hosts`` and ``--host`` checked (one line, exit 2): the
    :class:`~uavlink.engines.swarm.SwarmOptions` fields they give."""
    from uavlink.bus.session import check_endpoint
    from uavlink.engines.hosts import load_host_file

    given = [flag for flag, value in (
        ("--zenoh-listen", args.zenoh_listen), ("--zenoh-connect", args.zenoh_connect),
        ("--zenoh-config", args.zenoh_config), ("--hosts", args.hosts), ("--host", args.host),
    ) if value]  # fmt: skip
    if given and args.engine != "swarm":
        raise UserError(f"{given[0]} needs the swarm engine (--engine swarm)")
    for flag, endpoints in (("--zenoh-listen", args.zenoh_listen), ("--zenoh-connect", args.zenoh_connect)):  # fmt: skip
        for endpoint in endpoints:
            check_endpoint(endpoint, flag)
    if args.zenoh_config and not Path(args.zenoh_config).is_file():
        raise UserError(f"--zenoh-config {args.zenoh_config}: no such file")
    if bool(args.hosts) != bool(args.host):
        raise UserError("--hosts FILE and --host NAME go together")
    hosts = None
    if args.hosts:
        hosts = load_host_file(args.hosts, scenario.vehicle_ids, external)
        hosts.host(args.host)  # (a UserError for a name the file does not have)
        swarm = getattr(args, "swarm", None)
        if swarm is not None and swarm != hosts.swarm:
            raise UserError(
                f"--swarm {swarm}: the host file {args.hosts} names the swarm {hosts.swarm}"
            )
        check_router_auth(args.zenoh_config)
    return {
        "zenoh_listen": tuple(args.zenoh_listen),
        "zenoh_connect": tuple(args.zenoh_connect),
        "zenoh_config": args.zenoh_config,
        "hosts": hosts,
        "host": args.host,
    }


def check_router_auth(config_file: str | None) -> None:
    """A run over several hosts: every host's router authenticates the routers that join
    it, and presents its own user to those it joins (docs/multihost.md, "Router configs"),
    so ``--zenoh-config`` must give ``transport/auth/usrpwd`` a user, a password and a
    dictionary file (the same file on every host); a UserError line otherwise."""
    from uavlink.bus.trust import user_settings

    usrpwd = user_settings(config_file)[0] if config_file else {}
    missing = [k for k in ("user", "password", "dictionary_file") if not usrpwd.get(k)]
    if missing:
        raise UserError(
            "--hosts: the hosts' routers authenticate one another: give every host"
            " --zenoh-config FILE whose transport.auth.usrpwd has a user, a password and a"
            f" dictionary_file (missing: {', '.join(missing)}; docs/multihost.md, Router configs)"
        )


def add_pacing_arguments(parser: argparse.ArgumentParser, *, realtime_help: str) -> None:
    """``--realtime`` and ``--speed X``: how a swarm is paced (``uavlink run``'s, and
    ``uavlink clock``'s for a swarm started by hand)."""
    parser.add_argument("--realtime", action="store_true", help=realtime_help)
    parser.add_argument(
        "--speed",
        type=float,
        default=None,
        metavar="X",
        help="with --realtime: X times the wall clock (default 1); in lockstep: no faster"
        " than X times the wall clock, the same results at a pace one can watch"
        " (default: as fast as it goes)",
    )
    parser.add_argument(
        "--window", type=int, metavar="W",
        help="lockstep: ticks the clock grants at once (default: the scenario's smallest delay "
        "in ticks, at most 1 s; 1: a barrier every tick); results do not depend on it",
    )  # fmt: skip


def lockstep_window_of(args: argparse.Namespace, scenario: Scenario) -> int:
    """``--window`` if given and at least 1 (else a UserError), or the scenario's default."""
    from uavlink.engines.swarm import lockstep_window

    if args.window is None:
        return lockstep_window(scenario)
    if args.window < 1:
        raise UserError(f"--window must be at least 1 tick, got {args.window}")
    return int(args.window)


def external_agents_of(args: argparse.Namespace, scenario: Scenario) -> tuple[int, ...]:
    """``--external-agent`` ids (vehicles of the scenario, the swarm engine only)."""
    from uavlink.process.addresses import parse_ids

    ids = [i for text in args.external_agent for i in parse_ids(text, "--external-agent")]
    if ids and args.engine != "swarm":
        raise UserError("--external-agent needs the swarm engine (--engine swarm)")
    unknown = [i for i in ids if i not in scenario.vehicle_ids]
    if unknown:
        raise UserError(
            f"--external-agent {unknown[0]}: not a vehicle of {scenario.name} (ids {list(scenario.vehicle_ids)})"
        )
    return tuple(sorted(set(ids)))


def gcs_addresses_of(args: argparse.Namespace) -> tuple[str, ...]:
    """``--gcs`` addresses, checked here (one line, exit 2) rather than by the station."""
    from uavlink.process.addresses import parse_udp

    if args.gcs and args.engine != "swarm":
        raise UserError("--gcs needs the swarm engine (--engine swarm)")
    for address in args.gcs:
        parse_udp(address, "--gcs")
    gcs_listen = getattr(args, "gcs_listen", None)
    if gcs_listen:
        if not args.gcs:
            raise UserError("--gcs-listen needs --gcs udp:HOST:PORT")
        parse_udp(gcs_listen, "--gcs-listen", listen=True)
    return tuple(args.gcs)


def signing_key_of(args: argparse.Namespace) -> bytes | None:
    """``--signing-key`` (or ``$UAVLINK_SIGNING_KEY``) for a swarm run; the option with the
    batch engine is a UserError (the variable is ignored there: it has no MAVLink)."""
    from uavlink.process.signing import signing_key_from_args

    value = getattr(args, "signing_key", None)
    if args.engine != "swarm":
        if value is not None:
            raise UserError("--signing-key needs the swarm engine (--engine swarm)")
        return None
    return signing_key_from_args(value)


def check_speed(speed: float | None) -> float | None:
    """``--speed`` if positive or not given; else a UserError."""
    if speed is not None and not speed > 0:
        raise UserError(f"--speed must be positive, got {speed:g}")
    return speed


def apply_overrides(scenario: Scenario, seed: int | None, duration: float | None) -> Scenario:
    """``scenario`` with ``--seed`` and ``--duration`` applied (UserError for a bad value)."""
    if seed is not None:
        if seed < 0:
            raise UserError(f"--seed must not be negative, got {seed}")
        scenario = scenario.replace(seed=seed)
    if duration is not None:
        if not duration >= scenario.control_period_s:
            raise UserError(
                f"--duration must be at least one control period ({scenario.control_period_s:g} s)"
            )
        scenario = scenario.replace(duration_s=duration)
    return scenario


def _scenario_of(args: argparse.Namespace, err: Console) -> Scenario:
    """The scenario to fly: ``--seed``, ``--duration`` and ``--law`` applied, its warnings said."""
    scenario = apply_overrides(load_scenario(args.scenario), args.seed, args.duration)
    if args.law is not None:
        scenario = with_law(scenario, args.law)
    for warning in scenario.warnings:
        err.print(f"[yellow]warning:[/yellow] {scenario.source}: {warning}")
    return scenario


def swarm_name_of(given: str | None, scenario: Scenario) -> str:
    """``--swarm NAME`` checked (one line, exit 2), or the default: the scenario's name
    (:func:`~uavlink.bus.keys.scenario_swarm`)."""
    from uavlink.bus.keys import scenario_swarm, swarm_prefix

    if given is None:
        return scenario_swarm(scenario.name)
    try:
        swarm_prefix(given)
    except ValueError as exc:
        raise UserError(f"--swarm: {exc}") from None
    return given


def _check_engine_options(args: argparse.Namespace, scenario: Scenario) -> None:
    """The options only the swarm engine takes, and those checked for either engine."""
    check_speed(args.speed)
    if args.vehicles_per_process is not None:
        from uavlink.engines.swarm import vehicles_per_process

        vehicles_per_process(scenario, args.vehicles_per_process)
    if not args.mavlink and args.engine != "batch":
        raise UserError("--no-mavlink needs the batch engine (--engine batch)")
    for flag, given in (
        ("--monitor", args.monitor),
        ("--foxglove", args.foxglove is not None),
        ("--realtime", args.realtime),
        ("--speed", args.speed is not None),
    ):
        if given and args.engine != "swarm":
            raise UserError(f"{flag} needs the swarm engine (--engine swarm)")
    check_foxglove_port(args.foxglove)
    if args.foxglove == 0 and args.engine == "swarm":  # any free port: this one, said below
        from uavlink.process.ports import free_tcp_port

        args.foxglove = free_tcp_port()


def _print_outcome(flight: Flight, log_path: Path, member: bool, args: argparse.Namespace) -> None:
    """The summary (or its JSON), the flight line, the log's path, then on stderr each
    problem and the last output of every child that did not exit 0."""
    from rich.console import Console

    from uavlink.commands.summary import print_summary

    summary, report = flight.summary, flight.summary["report"]
    if getattr(args, "json", False):
        print(json.dumps(summary, indent=2))
    else:
        if report is not None:
            print_summary(report, Console())
        print(flight.flown)
        if member:
            print(f"log and report: on the services host of {args.hosts}")
        else:
            print(f"log: {log_path}")
    sys.stdout.flush()
    for problem in flight.problems:  # plain text: a child's output may hold anything
        print(f"uavlink run: error: {problem}", file=sys.stderr)
    for name, tail in flight.tails.items():
        print(
            f"--- {name} (exit {summary['processes'].get(name)}), its last output:", file=sys.stderr
        )
        print(tail or "(nothing)", file=sys.stderr)
    if summary.get("process_logs"):
        print(f"uavlink run: process logs kept in {summary['process_logs']}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from uavlink.analysis.report import compute_report, load_run

    err = Console(stderr=True)
    scenario = _scenario_of(args, err)
    log_every = log_every_of(getattr(args, "log_rate", None), scenario.period_ms)
    log_path = Path(args.log or default_log_path(scenario.name))
    _check_engine_options(args, scenario)
    window = lockstep_window_of(args, scenario)
    external = external_agents_of(args, scenario)
    gcs = gcs_addresses_of(args)
    router = router_options_of(args, scenario, external)
    hosts = router["hosts"]
    # (with a host file, its name: router_options_of refused a --swarm that differs)
    args.swarm = hosts.swarm if hosts is not None else swarm_name_of(args.swarm, scenario)
    plan = hosts.host(args.host) if hosts is not None else None
    member = plan is not None and not plan.services
    if member and (args.log or args.foxglove is not None or args.gcs or args.monitor):
        raise UserError(
            f"--host {args.host} runs no services: --log, --foxglove, --gcs and --monitor belong"
            " on the services host"
        )
    if not member:
        log_path = writable_log_path(log_path, args.force)
    signing_key = signing_key_of(args)
    with Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[sim]}"),
        TimeElapsedColumn(), console=err, transient=True,
        disable=args.quiet or args.monitor or not err.is_terminal,
    ) as progress:  # fmt: skip
        task = progress.add_task(f"{scenario.name} ({args.engine})", total=scenario.ticks, sim="")

        def on_progress(tick: int, total: int) -> None:
            t = tick * scenario.control_period_s
            progress.update(task, completed=tick, sim=f"t = {t:6.1f} / {scenario.duration_s:g} s")

        if args.engine == "batch":
            flight = fly_batch(args, scenario, log_path, log_every, on_progress, err)
        else:
            swarm = SwarmFlight(window, external, gcs, router, plan, signing_key)
            flight = fly_swarm(args, scenario, log_path, log_every, swarm, on_progress, progress)
    flight.summary = {"scenario": scenario.name, "engine": args.engine, **flight.summary}
    report: dict[str, Any] | None = None
    try:
        # The batch engine kept what its log holds; a swarm's log is read back; a host
        # without the services has neither (the services host writes and reports the run).
        if not member:
            report = compute_report(flight.kept if flight.kept is not None else load_run(log_path))
    except (OSError, ValueError) as exc:  # nothing flown was logged (the recorder died early)
        flight.problems.append(f"no report: {log_path}: {exc}")
    status = 1 if flight.problems else 0
    flight.summary.update(
        report=report,
        deadline_misses=None if report is None else report["deadline_misses"],
        log=None if member else str(log_path),
        host=args.host,
        problems=flight.problems,
        exit_status=status,
    )
    _print_outcome(flight, log_path, member, args)
    return status
