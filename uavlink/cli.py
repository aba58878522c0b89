"""The ``uavlink`` console script: one sub-command per process or tool (DESIGN §9).

Each sub-command lives in its own module exposing ``configure(parser)`` and
``run(args) -> int``; only the chosen module is imported, so ``uavlink vehicle`` does
not pay for matplotlib and ``uavlink report`` does not pay for Zenoh.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

from uavlink import __version__
from uavlink.errors import UserError

__all__ = ["COMMANDS", "main", "process_main"]

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("uavlink.commands.run", "fly a scenario, record it, print a summary"),
    "scenarios": ("uavlink.commands.scenarios", "list the bundled scenarios"),
    "report": ("uavlink.commands.report", "metrics and figures of a run, from its MCAP log"),
    "vehicle": ("vehicles.vehicle", "one SITL vehicle behind a MAVLink 2 endpoint"),
    "ground": (
        "ground.station",
        "the ground station: schedule, obstacles, live monitor; `formation NAME` commands one",
    ),
    "record": ("ground.recorder", "record every sample of a live swarm to an MCAP log"),
    "replay": (
        "ground.replay",
        "republish a log on Zenoh (and its MAVLink on UDP) with the original timing",
    ),
    "agent": ("vehicles.agent", "one formation agent (the companion computer of one vehicle)"),
    "clock": (
        "uavlink.commands.clock",
        "the swarm's clock (lockstep or real time), for swarms started by hand",
    ),
    "router": ("uavlink.commands.router", "a Zenoh router that joins processes and machines"),
    "log": ("uavlink.commands.log", "look into a log: `log info|cat|export LOG`"),
    "verify": (
        "uavlink.commands.verify",
        "re-run the control law on a log; report where it diverges",
    ),
}


def _build_parser(selected: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uavlink",
        description="MAVLink/SITL-style flight stack bridge for multi-UAV formation reconfiguration",
    )
    parser.add_argument("--version", action="version", version=f"uavlink {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        if name == selected:
            importlib.import_module(module_name).configure(sub_parser)
    return parser


def process_main(
    prog: str,
    description: str,
    configure: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace], int],
    argv: Sequence[str] | None = None,
) -> int:
    """``main(argv) -> int`` of a process module (``python -m vehicles``, ``python -m ground``):
    parse, run, and turn a :class:`UserError` into one line and its exit status."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    configure(parser)
    args = parser.parse_args(argv)
    try:
        return int(run(args))
    except UserError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return exc.exit_status


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse ``argv`` (default ``sys.argv[1:]``), run the command, return status."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in args_list if not a.startswith("-")), None)
    parser = _build_parser(selected if selected in COMMANDS else None)
    args = parser.parse_args(args_list)
    if args.command is None:
        parser.print_help()
        return 2
    module = importlib.import_module(COMMANDS[args.command][0])
    try:
        return int(module.run(args))
    except UserError as exc:
        print(f"uavlink {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except BrokenPipeError:  # `uavlink report --json | head`: the reader went away, fine
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"uavlink {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
