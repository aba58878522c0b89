"""``python -m ground [record|station] ARGS``: start a ground-side process.

The first argument names the process; without a known one, the ground ``station`` is
assumed, so ``python -m ground --swarm S`` starts the station. Each module exposes
``configure(parser)`` and ``run(args) -> int``, as the ``uavlink`` sub-commands do.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from uavlink.errors import UserError

# first argv word -> module with configure(parser) / run(args)
PROCESSES = {"record": "ground.recorder", "station": "ground.station", "replay": "ground.replay"}
DEFAULT = "station"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    name = args.pop(0) if args and args[0] in PROCESSES else DEFAULT
    try:
        module = importlib.import_module(PROCESSES[name])
    except ModuleNotFoundError as exc:
        if exc.name != PROCESSES[name]:
            raise
        print(f"python -m ground: error: {name!r} is not available yet", file=sys.stderr)
        return 2
    from uavlink.cli import EXIT_STATUS, exit_status_epilog

    parser = argparse.ArgumentParser(
        prog=f"python -m ground {name}",
        epilog=exit_status_epilog(EXIT_STATUS["ground" if name == "station" else name]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    module.configure(parser)
    parsed = parser.parse_args(args)
    try:
        return int(module.run(parsed))
    except UserError as exc:
        print(f"python -m ground {name}: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print(f"python -m ground {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
