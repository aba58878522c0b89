"""Zenoh sessions (DESIGN §6, §11): explicit config, loopback defaults, the common options.

Every process that opens a session takes ``--swarm``, ``--zenoh-connect``,
``--zenoh-listen`` (repeatable), ``--zenoh-mode`` and ``--zenoh-config FILE``. Multicast
scouting is always off; with no endpoint given a process connects to
``tcp/127.0.0.1:7447`` (a router, e.g. ``uavlink router``, or ``uavlink run``'s own).
The default mode is ``client``: with Zenoh 1.10, two ``peer`` sessions that only connect
to a router (and listen on nothing) do not see each other's liveliness tokens.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavlink.errors import UserError
from uavlink.keys import swarm_prefix

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_ENDPOINT",
    "ZenohOptions",
    "add_zenoh_arguments",
    "attachment_sim_time_ns",
    "close_session",
    "config_dict",
    "declare_publisher",
    "open_session",
    "options_from_args",
    "sim_time_attachment",
    "zenoh_config",
]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+$")
MODES = ("peer", "client", "router")


@dataclass(frozen=True)
class ZenohOptions:
    """What a process was told about its Zenoh session."""

    swarm: str
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    mode: str = "client"
    config_file: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def child_args(self) -> list[str]:
        """Command-line options that give a child process the same session setup."""
        args = ["--swarm", self.swarm, "--zenoh-mode", self.mode]
        for endpoint in self.connect:
            args += ["--zenoh-connect", endpoint]
        if self.config_file:
            args += ["--zenoh-config", self.config_file]
        return args


def add_zenoh_arguments(
    parser: argparse.ArgumentParser, *, swarm_default: str | None = "default"
) -> None:
    group = parser.add_argument_group("Zenoh (DESIGN §6)")
    group.add_argument(
        "--swarm", default=swarm_default, required=swarm_default is None,
        help="swarm name: every key lives under uavlink/<swarm>/ (default %(default)s)",
    )  # fmt: skip
    group.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default {DEFAULT_ENDPOINT})",
    )
    group.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, repeatable",
    )
    group.add_argument(
        "--zenoh-mode", choices=MODES, default="client",
        help="Zenoh mode (default client: join a router, e.g. `uavlink router` or `uavlink run`'s own)",
    )  # fmt: skip
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="a full Zenoh JSON5 config (TLS, auth, ACL); the options above apply on top",
    )


def options_from_args(args: argparse.Namespace) -> ZenohOptions:
    """Validate the Zenoh options of a parsed command line (UserError on mistakes)."""
    try:
        swarm_prefix(args.swarm)
    except ValueError as exc:
        raise UserError(f"--swarm: {exc}") from None
    for flag, endpoints in (
        ("--zenoh-connect", args.zenoh_connect),
        ("--zenoh-listen", args.zenoh_listen),
    ):
        for endpoint in endpoints:
            if not ENDPOINT_RE.match(endpoint):
                raise UserError(
                    f"{flag} {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
                )
    if args.zenoh_config and not Path(args.zenoh_config).is_file():
        raise UserError(f"--zenoh-config {args.zenoh_config}: no such file")
    return ZenohOptions(
        swarm=args.swarm,
        connect=tuple(args.zenoh_connect),
        listen=tuple(args.zenoh_listen),
        mode=args.zenoh_mode,
        config_file=args.zenoh_config,
    )


def config_dict(options: ZenohOptions) -> dict[str, Any]:
    """The settings uavlink applies to a Zenoh config (also inspected by the tests).

    Endpoints: the command line's; with none given, a ``--zenoh-config`` file's own; with
    neither, a connection to ``tcp/127.0.0.1:7447``. Multicast scouting is always off.
    """
    settings: dict[str, Any] = {
        "mode": options.mode,
        "scouting/multicast/enabled": False,
        "scouting/multicast/autoconnect": {"router": [], "peer": []},
    }
    connect = list(options.connect)
    listen = list(options.listen)
    if connect or listen or not options.config_file:
        if not connect and not listen and options.mode != "router":
            connect = [DEFAULT_ENDPOINT]
        settings["connect/endpoints"] = connect
        settings["listen/endpoints"] = listen
    settings.update(options.extra)
    return settings


def zenoh_config(options: ZenohOptions) -> Any:
    """A ``zenoh.Config``: the user's file (if any), then :func:`config_dict` on top."""
    import zenoh

    if options.config_file:
        try:
            config = zenoh.Config.from_file(options.config_file)
        except Exception as exc:  # zenoh raises ZError with its own message
            raise UserError(f"--zenoh-config {options.config_file}: {exc}") from None
    else:
        config = zenoh.Config()
    for key, value in config_dict(options).items():
        config.insert_json5(key, json.dumps(value))
    return config


def open_session(options: ZenohOptions) -> Any:
    """Open a Zenoh session with :func:`zenoh_config` (UserError if it cannot be opened)."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(options))
    except zenoh.ZError as exc:
        tried = config_dict(options)  # what was really asked of Zenoh, defaults included
        connect = tried.get("connect/endpoints", list(options.connect))
        listen = tried.get("listen/endpoints", list(options.listen))
        reason = re.sub(r"\s+at \S+\.rs:\d+\.?$", "", str(exc).strip())  # no Rust source path
        raise UserError(
            f"cannot open a Zenoh session ({options.mode}, connect {connect or 'none'}, listen {listen or 'none'}): {reason}"
        ) from None


def close_session(session: Any, flush_timeout_s: float = 5.0) -> None:
    """Close a session once what it published has left this process.

    ``put`` returns when a sample is queued, and ``close`` does not wait for the queue:
    a process that publishes fast and exits (a replay, a final status) could lose its
    last samples when its transmit thread was starved of CPU (a replay's tail went
    missing on a loaded machine). A query is queued behind them on the same link and is
    answered by the router only after it has routed them, so its final reply is a
    barrier. Nobody answers the key; in peer mode without a router this is a no-op.
    """
    import zenoh

    try:
        for _ in session.get(f"uavlink/_flush/{session.zid()}", timeout=flush_timeout_s):
            pass  # ends with the final reply (or the timeout)
    except zenoh.ZError:
        log.debug("flush query failed", exc_info=True)  # closed already: nothing queued
    session.close()


# -- simulation time on every sample ----------------------------------------------------
# Every sample a uavlink process publishes carries its simulation time as a Zenoh
# attachment: 8 bytes, little-endian signed nanoseconds. The recorder uses it for MCAP
# log_time (raw MAVLink frames have no time field of their own).


def sim_time_attachment(t_s: float) -> bytes:
    return round(t_s * 1e9).to_bytes(8, "little", signed=True)


def attachment_sim_time_ns(sample: Any) -> int | None:
    """The simulation time of a sample from its attachment, or None if absent/malformed."""
    attachment = getattr(sample, "attachment", None)
    if attachment is None:
        return None
    raw = attachment.to_bytes()
    if len(raw) != 8:
        return None
    return int.from_bytes(raw, "little", signed=True)


def declare_publisher(session: Any, key_expr: str) -> Any:
    """A reliable publisher that blocks instead of dropping under congestion: a recorded
    run must have no gaps (Zenoh's default for ``put`` is to drop)."""
    import zenoh

    return session.declare_publisher(key_expr, congestion_control=zenoh.CongestionControl.BLOCK)
