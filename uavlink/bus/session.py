"""Zenoh sessions: explicit config, loopback defaults, the common options.

Keys, payloads and the options: docs/reference/zenoh-keys.md.

Every process that opens a session takes ``--swarm``, ``--zenoh-connect``,
``--zenoh-listen`` (repeatable), ``--zenoh-mode`` and ``--zenoh-config FILE``. Multicast
scouting is off unless the user's own config file turns it on; with no endpoint given a process connects to
``tcp/127.0.0.1:7447`` (a router, e.g. ``uavlink router``, or ``uavlink run``'s own).
The default mode is ``client``: with Zenoh 1.10, two ``peer`` sessions that only connect
to a router (and listen on nothing) do not see each other's liveliness tokens.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import re
import secrets
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavlink.bus.keys import swarm_prefix
from uavlink.bus.trust import Credentials, credentials_from_env
from uavlink.errors import UserError
from uavlink.process.signals import StopRequest, install_stop_signals

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_ENDPOINT",
    "ZenohOptions",
    "add_endpoint_option",
    "add_zenoh_arguments",
    "attachment_sim_time_ns",
    "check_endpoint",
    "close_session",
    "config_dict",
    "declare_publisher",
    "file_enables_scouting",
    "flush_marker_key",
    "open_session",
    "options_from_args",
    "process_session",
    "recorded_key",
    "sim_time_attachment",
    "sim_time_attachment_ns",
    "wait_recorded",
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
    # Username/password for the router (a `uavlink run` child's, from UAVLINK_ZENOH_AUTH).
    credentials: Credentials | None = None

    def child_args(self) -> list[str]:
        """Command-line options that give a child process the same session setup."""
        args = ["--swarm", self.swarm, "--zenoh-mode", self.mode]
        for endpoint in self.connect:
            args += ["--zenoh-connect", endpoint]
        if self.config_file:
            args += ["--zenoh-config", self.config_file]
        return args


def add_endpoint_option(parser: argparse._ActionsContainer, flag: str, help_text: str) -> None:
    """A repeatable ``flag ENDPOINT`` option (``--zenoh-connect``, ``--zenoh-listen``)."""
    parser.add_argument(flag, action="append", default=[], metavar="ENDPOINT", help=help_text)


def check_endpoint(endpoint: str, flag: str = "") -> str:
    """``endpoint`` if it is ``PROTOCOL/ADDRESS``; else a UserError (naming ``flag``, if given)."""
    if not ENDPOINT_RE.match(endpoint):
        where = f"{flag} " if flag else ""
        raise UserError(f"{where}{endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    return endpoint


def add_zenoh_arguments(
    parser: argparse.ArgumentParser, *, swarm_default: str | None = "default"
) -> None:
    group = parser.add_argument_group("Zenoh (docs/reference/zenoh-keys.md)")
    group.add_argument(
        "--swarm", default=swarm_default, required=swarm_default is None,
        help="swarm name: every key lives under uavlink/<swarm>/ (default %(default)s)",
    )  # fmt: skip
    add_endpoint_option(
        group, "--zenoh-connect", f"endpoint to connect to, repeatable (default {DEFAULT_ENDPOINT})"
    )
    add_endpoint_option(group, "--zenoh-listen", "endpoint to listen on, repeatable")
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
            check_endpoint(endpoint, flag)
    if args.zenoh_config and not Path(args.zenoh_config).is_file():
        raise UserError(f"--zenoh-config {args.zenoh_config}: no such file")
    return ZenohOptions(
        swarm=args.swarm,
        connect=tuple(args.zenoh_connect),
        listen=tuple(args.zenoh_listen),
        mode=args.zenoh_mode,
        config_file=args.zenoh_config,
        credentials=credentials_from_env(),
    )


def config_dict(options: ZenohOptions) -> dict[str, Any]:
    """The settings uavlink applies to a Zenoh config (also inspected by the tests).

    Endpoints: the command line's; with none given, a ``--zenoh-config`` file's own; with
    neither, a connection to ``tcp/127.0.0.1:7447``. Multicast scouting is off unless the
    user's ``--zenoh-config`` file turns it on itself (:func:`file_enables_scouting`).
    Credentials (``UAVLINK_ZENOH_AUTH``, docs/security.md) authenticate the session.
    """
    settings: dict[str, Any] = {"mode": options.mode}
    if not (options.config_file and file_enables_scouting(options.config_file)):
        settings["scouting/multicast/enabled"] = False
        settings["scouting/multicast/autoconnect"] = {"router": [], "peer": []}
    connect = list(options.connect)
    listen = list(options.listen)
    if connect or listen or not options.config_file:
        if not connect and not listen and options.mode != "router":
            connect = [DEFAULT_ENDPOINT]
        settings["connect/endpoints"] = connect
        settings["listen/endpoints"] = listen
    if options.credentials is not None:
        settings.update(options.credentials.config())
    settings.update(options.extra)
    return settings


_SCOUTING_ON = re.compile(
    r"""\bmulticast["']?\s*:\s*\{[^{}]*\benabled["']?\s*:\s*true\b""", re.IGNORECASE
)


def file_enables_scouting(path: str) -> bool:
    """Whether the Zenoh config file at ``path`` itself says ``scouting: { multicast: {
    enabled: true } }`` (JSON/JSON5 spelling; Zenoh's own default, on, does not count, and
    neither does a file that cannot be read: uavlink then turns multicast scouting off)."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return False
    text = re.sub(r"//[^\n]*|/\*.*?\*/", "", text, flags=re.DOTALL)  # JSON5 comments
    return bool(_SCOUTING_ON.search(text))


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

    config = zenoh_config(options)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        tried = config_dict(options)  # what was really asked of Zenoh, defaults included
        connect = tried.get("connect/endpoints", list(options.connect))
        listen = tried.get("listen/endpoints", list(options.listen))
        reason = re.sub(r"\s+at \S+\.rs:\d+\.?$", "", str(exc).strip())  # no Rust source path
        raise UserError(
            f"cannot open a Zenoh session ({options.mode}, connect {connect or 'none'}, listen {listen or 'none'}): {reason}"
        ) from None
    if not _only_watches(config):  # a guest puts nothing (its router denies it): no flush
        _remember_swarm(session, options.swarm)
    from uavlink.process.lifeline import watch  # stop with the launcher, and with the router

    watch(session, options.mode)
    return session


def _only_watches(config: Any) -> bool:
    """The session authenticates as a run's guest (docs/security.md), which may put nothing."""
    from uavlink.bus.trust import role_of_user

    try:
        user = json.loads(config.get_json("transport/auth/usrpwd/user") or "null")
    except Exception:  # no such setting in this build
        return False
    return isinstance(user, str) and role_of_user(user) == "guest"


# -- nothing lost on close (docs/logs.md "Nothing lost on close") --------------------------
# Zenoh orders the samples of one session on one link (same priority), but not a query behind
# them, and ``close`` does not wait for the transmit queue. So the end-to-end guarantee for
# what gets logged is a marker: a closing publisher puts ``_flush/<zid>`` = a fresh nonce
# behind what it published (the recorder receives it after all of them, in order), and
# polls the recorder's queryable ``_recorded/<zid>`` until it answers that nonce, i.e. has
# written everything before it. Bounded: no recorder, or a recorder gone, ends the wait.

_session_swarms: dict[str, str] = {}  # zid of a session opened by open_session -> its swarm
_swarms_lock = threading.Lock()


def _remember_swarm(session: Any, swarm: str) -> Any:
    with _swarms_lock:
        _session_swarms[str(session.zid())] = swarm
    return session


def flush_marker_key(swarm: str, zid: str) -> str:
    return f"{swarm_prefix(swarm)}/_flush/{zid}"


def recorded_key(swarm: str, zid: str) -> str:
    return f"{swarm_prefix(swarm)}/_recorded/{zid}"


def _recorders(session: Any, swarm: str) -> int:
    replies = session.liveliness().get(f"{swarm_prefix(swarm)}/alive/recorder/*", timeout=2.0)
    return sum(reply.ok is not None for reply in replies)


def wait_recorded(session: Any, swarm: str, timeout_s: float = 10.0) -> bool:
    """Wait until every running recorder of ``swarm`` has written what ``session`` published
    so far (True), or ``timeout_s`` passed or the recorders went away (False). No recorder
    running: True at once."""
    import zenoh

    if _recorders(session, swarm) == 0:
        return True
    zid = str(session.zid())
    nonce = secrets.token_hex(8)
    session.put(
        flush_marker_key(swarm, zid), nonce, congestion_control=zenoh.CongestionControl.BLOCK
    )
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        replies = session.get(recorded_key(swarm, zid), timeout=min(1.0, remaining))
        acks = [r.ok.payload.to_bytes().split() for r in replies if r.ok is not None]
        if acks and all(nonce.encode() in ack for ack in acks):  # (its last few markers)
            return True
        if not acks and _recorders(session, swarm) == 0:
            return False  # the recorder has gone: nobody to wait for
        time.sleep(0.02)
    log.warning("the recorder did not confirm this process's last samples within %.0f s", timeout_s)
    return False


def close_session(session: Any, flush_timeout_s: float = 10.0) -> None:
    """Close a session once a running recorder has written what it published.

    ``put`` returns when a sample is queued and ``close`` does not wait for the queue, so a
    process that publishes and exits could lose its tail. A session opened by
    :func:`open_session` knows its swarm: :func:`wait_recorded` (bounded by
    ``flush_timeout_s``) makes sure the swarm's recorder has what it sent. Other
    subscribers get what Zenoh gives them: reliable, blocking publishers (:func:`declare_publisher`),
    and, best effort, a query on ``uavlink/_flush/<zid>`` (answered by nobody) before closing.
    """
    import zenoh

    try:
        zid = str(session.zid())
    except zenoh.ZError:  # closed already
        zid = ""
    with _swarms_lock:
        swarm = _session_swarms.pop(zid, None)
    try:
        if swarm is not None and not session.is_closed():
            wait_recorded(session, swarm, flush_timeout_s)
        # Best effort for subscribers other than the recorder (a replay's GCS bridge, a
        # monitor): a query that the router answers once it has routed it, which in
        # practice is behind the samples queued before it (Zenoh does not promise that).
        for _ in session.get(f"uavlink/_flush/{zid}", timeout=min(flush_timeout_s, 5.0)):
            pass
    except zenoh.ZError:
        log.debug("flush failed", exc_info=True)  # closed already: nothing queued
    session.close()


# -- simulation time on every sample ----------------------------------------------------
# Every sample a uavlink process publishes carries its simulation time as a Zenoh
# attachment: 8 bytes, little-endian signed nanoseconds. The recorder uses it for MCAP
# log_time (raw MAVLink frames have no time field of their own).


def sim_time_attachment(t_s: float) -> bytes:
    return sim_time_attachment_ns(round(t_s * 1e9))


def sim_time_attachment_ns(t_ns: int) -> bytes:
    """The attachment of a sample at simulation time ``t_ns`` (8 bytes, little-endian)."""
    return t_ns.to_bytes(8, "little", signed=True)


def attachment_sim_time_ns(sample: Any) -> int | None:
    """The simulation time of a sample from its attachment, or None if absent/malformed."""
    attachment = getattr(sample, "attachment", None)
    if attachment is None:
        return None
    raw = attachment.to_bytes()
    if len(raw) != 8:  # (a peer's attachment of any other size: not a time)
        return None
    return int.from_bytes(raw, "little", signed=True)


def declare_publisher(session: Any, key_expr: str) -> Any:
    """A reliable publisher that blocks instead of dropping under congestion: a recorded
    run must have no gaps (Zenoh's default for ``put`` is to drop)."""
    import zenoh

    return session.declare_publisher(
        key_expr,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


# -- a process's session ----------------------------------------------------------------


@contextlib.contextmanager
def process_session(
    options: ZenohOptions, stop: threading.Event | None = None, *, flush: bool = True
) -> Iterator[tuple[Any, StopRequest]]:
    """The wiring every uavlink process has around its work on Zenoh; yields the session
    and the process's :class:`~uavlink.process.signals.StopRequest`.

    SIGINT/SIGTERM become the stop request (set ``stop``, when given) before the session
    opens, so a lifeline that fires while it opens stops the process through its handler;
    then the session opens (:func:`open_session`: a :class:`UserError` if it cannot). When
    the work ends, by returning or raising, the session closes with :func:`close_session`
    (a running recorder has written what this process published; ``flush=False``, a
    router, publishes nothing: a plain close) and the handlers from before are put back.
    Errors are the caller's: ``uavlink.cli.main`` turns them into the exit status.
    """
    request = StopRequest(stop)
    restore = install_stop_signals(request.event, request)
    try:
        session = open_session(options)
        try:
            yield session, request
        finally:
            if flush:
                close_session(session)
            else:
                session.close()
    finally:
        restore()
