"""``uavlink scenarios``: list the bundled scenarios."""

from __future__ import annotations

import argparse

from uavlink.scenario import DEFAULT_SCENARIO, bundled_scenarios


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--names", action="store_true", help="print names only, one per line")


def run(args: argparse.Namespace) -> int:
    for name, description in bundled_scenarios().items():
        if args.names:
            print(name)
        else:
            default = " (default)" if name == DEFAULT_SCENARIO else ""
            print(f"{name}{default}\n    {description}")
    return 0
