"""``python -m vehicles [vehicle] ARGS``: start a vehicle-side process.

The first argument names the process, ``vehicle`` (the SITL vehicle) or ``agent`` (its
formation agent); without one, ``vehicle`` is assumed so ``python -m vehicles --sysid 1``
works.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

PROCESSES = {"vehicle": "vehicles.vehicle", "agent": "vehicles.agent"}


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    name = "vehicle"
    if args and args[0] in PROCESSES:
        name = args.pop(0)
    elif args and not args[0].startswith("-"):
        print(
            f"python -m vehicles: error: unknown process {args[0]!r}"
            f" (have: {', '.join(PROCESSES)})",
            file=sys.stderr,
        )
        return 2
    return int(importlib.import_module(PROCESSES[name]).main(args))


if __name__ == "__main__":
    sys.exit(main())
