"""``uavlink router``: a Zenoh router (in Python) that joins processes and machines."""

from __future__ import annotations

import argparse

from uavlink.bus.session import ZenohOptions, add_endpoint_option, check_endpoint, process_session

DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)


def configure(parser: argparse.ArgumentParser) -> None:
    add_endpoint_option(
        parser, "--zenoh-listen", "endpoint to listen on, repeatable (default tcp/127.0.0.1:7447)"
    )
    add_endpoint_option(parser, "--zenoh-connect", "another router to join, repeatable")
    parser.add_argument(
        "--zenoh-config", metavar="FILE", help="a full Zenoh JSON5 config (TLS, auth, ACL)"
    )


def router_options(args: argparse.Namespace) -> ZenohOptions:
    """The router's Zenoh options from its command line (UserError for a bad endpoint)."""
    listen = tuple(args.zenoh_listen) or DEFAULT_LISTEN
    for endpoint in (*listen, *args.zenoh_connect):
        check_endpoint(endpoint)
    return ZenohOptions(
        swarm="router",
        listen=listen,
        connect=tuple(args.zenoh_connect),
        mode="router",
        config_file=args.zenoh_config,
    )


def run(args: argparse.Namespace) -> int:
    """Route until SIGINT/SIGTERM (a router publishes nothing: its session closes plainly)."""
    options = router_options(args)
    with process_session(options, flush=False) as (session, stop):
        print(f"zenoh router {session.zid()} listening on {', '.join(options.listen)}", flush=True)
        stop.event.wait()
    return 0
