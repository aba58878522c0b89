"""``uavlink scenarios``: list the bundled scenarios."""

from __future__ import annotations

import argparse
import json
import sys

from uavlink.scenario import DEFAULT_SCENARIO, bundled_scenarios


def configure(parser: argparse.ArgumentParser) -> None:
    shape = parser.add_mutually_exclusive_group()
    shape.add_argument("--names", action="store_true", help="print names only, one per line")
    shape.add_argument(
        "--json", action="store_true", help="print a JSON list of {name, description, default}"
    )


def run(args: argparse.Namespace) -> int:
    if args.json:
        rows = [
            {"name": name, "description": description, "default": name == DEFAULT_SCENARIO}
            for name, description in bundled_scenarios().items()
        ]
        json.dump(rows, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    for name, description in bundled_scenarios().items():
        if args.names:
            print(name)
        else:
            default = " (default)" if name == DEFAULT_SCENARIO else ""
            print(f"{name}{default}\n    {description}")
    return 0
