"""``uavlink ground formation NAME``: command one formation on a running swarm, and exit.

Learns the simulation time from the swarm's ``clock``, picks the next free command id
(above every id the station answers on ``ground/formation`` and every scheduled one),
publishes the command and waits for the station's ``ground/event`` about it: adopted
(exit 0) or refused (a usage error, exit 2). The protocol is docs/ground.md.
"""

from __future__ import annotations

import argparse
import json
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgspec

from uavlink.bus.keys import key
from uavlink.bus.messages import Clock, FormationCommand, GroundEvent, decode, encode
from uavlink.bus.session import (
    ZenohOptions,
    close_session,
    open_session,
    sim_time_attachment,
)
from uavlink.cli import exit_status_epilog
from uavlink.errors import UserError
from uavlink.ground.monitor import command_detail
from uavlink.ground.schedule import (
    DEFAULT_LEAD_S,
    add_ground_arguments,
    build_command,
    check_seconds,
)
from uavlink.scenario import Scenario, load_scenario

__all__ = [
    "FORMATION_EXIT_STATUS",
    "FormationRequest",
    "add_formation_parser",
    "run_formation",
    "send_formation",
]

FORMATION_EXIT_STATUS = (
    "0  the ground station adopted the command",
    "2  usage error (a bad option, an unknown formation); or no clock tick, no station"
    " answer within --timeout, or the station did not adopt the command",
)


@dataclass(frozen=True)
class FormationRequest:
    """What ``uavlink ground formation`` was asked to send (from its command line)."""

    scenario: Scenario
    zenoh: ZenohOptions
    name: str
    at_s: float | None = None  # absolute start time
    in_s: float | None = None  # start this long after the current sim time
    lead_s: float = DEFAULT_LEAD_S  # used when neither is given
    timeout_s: float = 5.0
    as_json: bool = False  # --json: the adopted command as one JSON object
    # The simulation time if the caller knows it (a held swarm, uavlink.testing, publishes
    # no tick to learn it from); None: the newest clock tick's.
    now_s: float | None = None


def _matches(ev: GroundEvent, ident: int) -> bool:
    return ev.detail.startswith(f"formation {ident} ")


def send_formation(request: FormationRequest, out: Callable[[str], None] = print) -> int:
    """Learn the sim time, pick the next id, publish the command, wait for the station's event."""
    import zenoh

    swarm, sc, timeout = request.zenoh.swarm, request.scenario, request.timeout_s
    session = open_session(request.zenoh)
    cond = threading.Condition()
    latest: list[Clock] = []
    events: list[GroundEvent] = []

    def keep(payload_type: type[Any], store: Callable[[Any], None]) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:  # a payload that does not decode is passed over
            try:
                msg = decode(sample.payload.to_bytes(), payload_type)
            except msgspec.MsgspecError:
                return
            with cond:
                store(msg)
                cond.notify_all()

        return on_sample

    def newest_tick(tick: Clock) -> None:
        latest[:] = [tick]

    subs = [
        session.declare_subscriber(key(swarm, "clock"), keep(Clock, newest_tick)),
        session.declare_subscriber(key(swarm, "ground/event"), keep(GroundEvent, events.append)),
    ]
    if request.now_s is not None:
        latest.append(Clock(tick=0, t=request.now_s))
    try:
        with cond:
            if not cond.wait_for(lambda: latest, timeout=timeout):
                raise UserError(
                    f"no clock tick on {key(swarm, 'clock')} within {timeout:g} s: is the swarm running?"
                )
        ids = []
        replies = session.get(
            key(swarm, "ground/formation"),
            timeout=timeout,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                ids.append(decode(reply.ok.payload.to_bytes(), FormationCommand).id)
            except msgspec.MsgspecError:
                continue
        if not ids:
            raise UserError(
                f"no ground station answered on {key(swarm, 'ground/formation')} within {timeout:g} s"
            )
        ident = max(*ids, len(sc.schedule)) + 1
        with cond:
            now = latest[0].t
        if request.at_s is not None:
            if request.at_s < now:
                raise UserError(
                    f"--at {request.at_s:g}: the simulation is already at t = {now:.3f} s"
                )
            t_start = request.at_s
        else:
            t_start = now + (request.lead_s if request.in_s is None else request.in_s)
        command = build_command(sc, ident, request.name, t_start)
        publisher = session.declare_publisher(
            key(swarm, "ground/formation"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        subs.append(publisher)
        publisher.put(encode(command), attachment=sim_time_attachment(now))
        with cond:
            cond.wait_for(lambda: any(_matches(ev, ident) for ev in events), timeout=timeout)
            answer = next((ev for ev in events if _matches(ev, ident)), None)
        if answer is None:
            raise UserError(
                f"{command_detail(command)} sent, but no ground station confirmed it within {timeout:g} s"
            )
        if answer.kind != "command":
            raise UserError(f"{command_detail(command)} not adopted: {answer.detail}")
        if request.as_json:
            out(
                json.dumps(
                    {"adopted": True, "sim_time": now, "command": msgspec.to_builtins(command)}
                )
            )
        else:
            out(
                f"{command_detail(command)} from t = {t_start:.3f} s (sim time now {now:.3f} s): adopted by the ground station"
            )
        return 0
    finally:
        for entity in subs:
            entity.undeclare()
        close_session(session)


# -- command line -------------------------------------------------------------------------------


class _ActionParsers(argparse._SubParsersAction):
    """Hands a ``--scenario`` given before ``formation`` to the one-shot parser, which
    requires one (``uavlink ground --scenario X formation NAME`` as well as after NAME)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        scenario = getattr(namespace, "scenario", None)
        given_after = any(v == "--scenario" or v.startswith("--scenario=") for v in values[1:])
        if values and values[0] == "formation" and scenario is not None and not given_after:
            values = [*values, "--scenario", scenario]
        super().__call__(parser, namespace, values, option_string)


def add_formation_parser(parser: argparse.ArgumentParser) -> None:
    """The ``formation`` action of ``uavlink ground`` (``parser``: the station's)."""
    sub = parser.add_subparsers(dest="ground_action", metavar="ACTION", action=_ActionParsers)
    one_shot = sub.add_parser("formation", help="command formation NAME on a running swarm and exit",
                              description="Command formation NAME on a running swarm: learn the sim time from the clock, pick the next id, publish, wait for the station to adopt it.",
                              epilog=exit_status_epilog(FORMATION_EXIT_STATUS),
                              formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    one_shot.add_argument("name", metavar="NAME", help="a formation of the scenario")
    when = one_shot.add_mutually_exclusive_group()
    when.add_argument(
        "--at", type=float, dest="at_s", metavar="T", help="start at simulation time T (s)"
    )
    when.add_argument(
        "--in",
        type=float,
        dest="in_s",
        metavar="S",
        help="start S seconds of sim time from now (default: --lead)",
    )
    one_shot.add_argument(
        "--timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="wall-clock wait for the clock and the station (default 5)",
    )
    one_shot.add_argument(
        "--json", action="store_true", help="print the adopted command as one JSON object"
    )
    add_ground_arguments(one_shot, one_shot=True)
    # Options given before `formation` are parsed by the parent; keep them unless repeated
    # after it (argparse would otherwise overwrite them with the sub-parser's defaults).
    shared = {
        "lead",
        "quiet",
        "swarm",
        "zenoh_connect",
        "zenoh_listen",
        "zenoh_mode",
        "zenoh_config",
    }
    for action in one_shot._actions:
        if action.dest in shared:
            if action.help and "%(default)" in action.help:  # the help shows the real default
                action.help = action.help.replace("%(default)s", str(action.default))
            action.default = argparse.SUPPRESS


def run_formation(args: argparse.Namespace, zenoh_options: ZenohOptions, lead: float) -> int:
    """``uavlink ground formation NAME``: check the options, then :func:`send_formation`."""
    timeout = check_seconds(args.timeout, "--timeout", positive=True)
    if args.at_s is not None:
        check_seconds(args.at_s, "--at")
    if args.in_s is not None:
        check_seconds(args.in_s, "--in")
    scenario = load_scenario(args.scenario)
    if args.name not in scenario.formations:
        raise UserError(
            f"unknown formation {args.name!r}; {scenario.name} has: {', '.join(scenario.formations)}"
        )
    request = FormationRequest(
        scenario, zenoh_options, args.name, args.at_s, args.in_s, lead, timeout, args.json
    )
    return send_formation(request)
