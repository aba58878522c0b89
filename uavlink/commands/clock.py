"""``uavlink clock``: the swarm's clock owner, for swarms started process by process."""

from __future__ import annotations

import argparse
import sys

from uavlink.bus.lockstep import LockstepClock
from uavlink.bus.session import add_zenoh_arguments, options_from_args, process_session
from uavlink.cli import SCENARIO_HELP, SCENARIO_METAVAR
from uavlink.commands.run import (
    add_pacing_arguments,
    apply_overrides,
    check_speed,
    lockstep_window_of,
)
from uavlink.errors import UserError
from uavlink.scenario import load_scenario


def _expected(text: str, vehicle_ids: list[int]) -> set[tuple[str, int]]:
    if text == "auto":
        return (
            {("vehicle", i) for i in vehicle_ids}
            | {("agent", i) for i in vehicle_ids}
            | {("ground", 0)}
        )
    out = set()
    for item in text.split(","):
        role, _, ident = item.partition(":")
        if not role or not ident.isdigit():
            raise UserError(f"--expect: expected ROLE:ID[,ROLE:ID...] or auto, got {item!r}")
        out.add((role, int(ident)))
    return out


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scenario", required=True, metavar=SCENARIO_METAVAR,
        help=f"{SCENARIO_HELP}: the period and duration (required)",
    )  # fmt: skip
    parser.add_argument(
        "--duration", type=float, metavar="S", help="override the scenario's duration"
    )
    parser.add_argument(
        "--expect",
        default="auto",
        help="participants to wait for: auto (every vehicle, agent and the ground) or ROLE:ID,...",
    )
    add_pacing_arguments(parser, realtime_help="pace by the wall clock instead of lockstep")
    parser.add_argument(
        "--start-timeout", type=float, default=120.0, metavar="S",
        help="wall seconds to wait for every expected participant before giving up (default 120)",
    )  # fmt: skip
    add_zenoh_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Wait for every expected participant, then publish the ticks (UserError if one is missing)."""
    scenario = apply_overrides(load_scenario(args.scenario), None, args.duration)
    check_speed(args.speed)
    with process_session(options_from_args(args)) as (session, stop):
        clock = LockstepClock(
            session, args.swarm, period_ms=scenario.period_ms, ticks=scenario.ticks,
            expected=_expected(args.expect, scenario.vehicle_ids), realtime=args.realtime,
            speed=args.speed, start_timeout_s=args.start_timeout,
            window=lockstep_window_of(args, scenario),
        )  # fmt: skip
        stop.then(lambda _name: clock.stop())
        try:
            missing = clock.wait_for_participants()
            if missing:
                names = ", ".join(f"{r} {i}" for r, i in sorted(missing))
                raise UserError(
                    f"not every participant came up within {args.start_timeout:g} s: missing {names}"
                )
            stats = clock.run()
            print(
                f"clock: {stats.ticks_published} ticks in {stats.wall_s:.1f} s, {stats.deadline_misses} deadline misses"
                + (f", lost {stats.lost}" if stats.lost else ""),
                file=sys.stderr,
            )
        finally:
            clock.close()
    return 0
