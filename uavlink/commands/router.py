"""``uavlink router``: a Zenoh router (in Python) that joins processes and machines.

``--count-denials FILE``: the router counts what its access-control list denies (Zenoh
traces each decision on the process's stdout, :mod:`uavlink.bus.denials`): its stdout
becomes a pipe that a thread of its own reads, and FILE holds the counts, rewritten as they
change and once more when the router stops. ``uavlink run``'s guest gateway is such a
router (docs/security.md "Denials are counted").
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from uavlink.bus.session import ZenohOptions, add_endpoint_option, check_endpoint, process_session
from uavlink.bus.trust import credentials_from_env

DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
WRITE_EVERY_S = 0.5  # how often --count-denials rewrites its file, when the counts changed


def configure(parser: argparse.ArgumentParser) -> None:
    add_endpoint_option(
        parser, "--zenoh-listen", "endpoint to listen on, repeatable (default tcp/127.0.0.1:7447)"
    )
    add_endpoint_option(parser, "--zenoh-connect", "another router to join, repeatable")
    parser.add_argument(
        "--zenoh-config", metavar="FILE", help="a full Zenoh JSON5 config (TLS, auth, ACL)"
    )
    parser.add_argument(
        "--count-denials",
        metavar="FILE",
        help="count what the config's access_control denies, by role, message and key kind,"
        " into FILE (JSON)",
    )


def router_options(args: argparse.Namespace) -> ZenohOptions:
    """The router's Zenoh options from its command line (UserError for a bad endpoint); the
    credentials in ``UAVLINK_ZENOH_AUTH`` are what it presents to the routers it joins."""
    listen = tuple(args.zenoh_listen) or DEFAULT_LISTEN
    for endpoint in (*listen, *args.zenoh_connect):
        check_endpoint(endpoint)
    return ZenohOptions(
        swarm="router",
        listen=listen,
        connect=tuple(args.zenoh_connect),
        mode="router",
        config_file=args.zenoh_config,
        credentials=credentials_from_env(),
    )


@contextlib.contextmanager
def counting_denials(path: Path) -> Iterator[Callable[[], None]]:
    """Trace Zenoh's access-control decisions into a pipe on fd 1 and count the denials
    into ``path`` (:mod:`uavlink.bus.denials`); Python's own stdout keeps the old fd 1.
    Yields ``end()``: the tracing stops going into the pipe, the pipe is read to its end
    and the final counts written (also on leaving). Call it before the session closes:
    what Zenoh traces while it closes then goes nowhere, so a full pipe that nobody reads
    at that moment can never hold the close up."""
    import zenoh

    from uavlink.bus.denials import ACL_TRACE_TARGET, DenialCounter, read_lines, write_counts

    counter = DenialCounter()
    write_counts(path, counter)
    sys.stdout.flush()
    sys.stdout = os.fdopen(os.dup(1), "w", buffering=1)
    read_end, write_end = os.pipe()
    os.dup2(write_end, 1)
    os.close(write_end)
    os.environ.pop("RUST_LOG", None)  # this filter, not the user's: one line per decision
    zenoh.init_log_from_env_or(f"{ACL_TRACE_TARGET}=trace")
    done = threading.Event()

    def read() -> None:
        with os.fdopen(read_end, "rb") as stream:
            read_lines(stream, counter)
        done.set()

    def write() -> None:
        written = -1
        while not done.wait(WRITE_EVERY_S):
            if counter.lines != written:
                written = counter.lines
                write_counts(path, counter)

    threads = [threading.Thread(target=f, name=f"denials-{f.__name__}", daemon=True) for f in (read, write)]  # fmt: skip
    for thread in threads:
        thread.start()
    ended = False

    def end() -> None:
        nonlocal ended
        if ended:
            return
        ended = True
        # What Zenoh traced is in the pipe. Pointing fd 1 elsewhere closes its write end.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)
        deadline = time.monotonic() + 2.0
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()))
        write_counts(path, counter)

    try:
        yield end
    finally:
        end()


def run(args: argparse.Namespace) -> int:
    """Route until SIGINT/SIGTERM (a router publishes nothing: its session closes plainly)."""
    options = router_options(args)
    counting = counting_denials(Path(args.count_denials)) if args.count_denials else None
    with (
        counting or contextlib.nullcontext(lambda: None) as end_counting,
        process_session(options, flush=False) as (session, stop),
    ):
        print(f"zenoh router {session.zid()} listening on {', '.join(options.listen)}", flush=True)
        stop.event.wait()
        end_counting()  # (before the session closes)
    return 0
