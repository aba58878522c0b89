"""``uavlink router``: a Zenoh router (in Python) that joins processes and machines."""

from __future__ import annotations

import argparse
import threading

from uavlink.bus.session import ZenohOptions, open_session
from uavlink.errors import UserError
from uavlink.process.signals import install_stop_signals


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
        help="endpoint to listen on, repeatable (default tcp/127.0.0.1:7447)",
    )  # fmt: skip
    parser.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="another router to join, repeatable",
    )
    parser.add_argument(
        "--zenoh-config", metavar="FILE", help="a full Zenoh JSON5 config (TLS, auth, ACL)"
    )


DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)


def router_options(args: argparse.Namespace) -> ZenohOptions:
    """The router's Zenoh options from its command line (UserError for a bad endpoint)."""
    from uavlink.bus.session import ENDPOINT_RE

    listen = tuple(args.zenoh_listen) or DEFAULT_LISTEN
    for endpoint in (*listen, *args.zenoh_connect):
        if not ENDPOINT_RE.match(endpoint):
            raise UserError(f"{endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    return ZenohOptions(
        swarm="router",
        listen=listen,
        connect=tuple(args.zenoh_connect),
        mode="router",
        config_file=args.zenoh_config,
    )


def run(args: argparse.Namespace) -> int:
    options = router_options(args)
    listen = options.listen
    session = open_session(options)
    stop = threading.Event()
    install_stop_signals(stop)
    print(f"zenoh router {session.zid()} listening on {', '.join(listen)}", flush=True)
    stop.wait()
    session.close()
    return 0
