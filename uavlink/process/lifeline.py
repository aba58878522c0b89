"""A process's lifelines: it stops when its launcher or its Zenoh router is gone.

Two watchdogs, started by :func:`uavlink.bus.session.open_session` right after a session opens
(:func:`watch`), each ending the process the way Ctrl-C would: one line on stderr, then
SIGTERM to the own process, so its normal stop path runs (every uavlink process stops
cleanly on SIGINT/SIGTERM).

* **Parent.** A launcher (:class:`uavlink.engines.children.Child`) starts its children with
  ``PR_SET_PDEATHSIG`` (Linux: the kernel sends SIGTERM when the parent dies) and names
  itself in ``UAVLINK_PARENT_PID``. A parent that died before the child's ``prctl`` ran is
  caught here: the child polls ``os.getppid()`` and stops once it is not that pid any more
  (also the whole mechanism where ``prctl`` does not exist).
* **Router.** A ``client`` session lives through its router: when the session has had no
  router for :data:`ROUTER_GRACE_S` (Zenoh reconnects within that window if the router
  comes back), the process stops instead of hanging on a swarm that cannot reach it.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
from typing import Any

__all__ = ["PARENT_ENV", "POLL_S", "ROUTER_GRACE_S", "watch", "watch_parent", "watch_router"]

log = logging.getLogger(__name__)

PARENT_ENV = "UAVLINK_PARENT_PID"
ROUTER_GRACE_S = 5.0  # a client session this long without a router stops its process
POLL_S = 0.5

_parent_watched = threading.Event()
_lock = threading.Lock()


HANDLER_WAIT_S = 5.0  # how long a stop waits for the process to install its SIGTERM handler


def _terminate(reason: str) -> None:
    """Stop this process as SIGTERM would, through its own handler: a lifeline can fire
    right after the session opened, before the process has installed its handler (the
    default action would kill it with -15 instead of letting it close cleanly), so wait
    for the handler a little (bounded), then signal."""
    print(f"uavlink: {reason}; stopping", file=sys.stderr, flush=True)
    deadline = time.monotonic() + HANDLER_WAIT_S
    while signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        if time.monotonic() >= deadline:
            break
        time.sleep(0.05)
    os.kill(os.getpid(), signal.SIGTERM)


def watch_parent() -> None:
    """Stop this process when the launcher named in ``UAVLINK_PARENT_PID`` is gone.

    The variable is taken out of the environment, so this process's own children do not
    inherit a parent that is not theirs. Once per process; a no-op without the variable.
    """
    with _lock:
        if _parent_watched.is_set():
            return
        _parent_watched.set()
    raw = os.environ.pop(PARENT_ENV, None)
    if raw is None:
        return
    try:
        parent = int(raw)
    except ValueError:
        return

    def poll() -> None:
        while os.getppid() == parent:
            time.sleep(POLL_S)
        _terminate(f"the launcher (pid {parent}) is gone")

    threading.Thread(target=poll, name="uavlink-parent-watch", daemon=True).start()


def watch_router(session: Any, grace_s: float = ROUTER_GRACE_S) -> threading.Thread:
    """Stop this process when ``session`` (client mode) has had no router for ``grace_s``."""

    def routers() -> int | None:
        try:
            if session.is_closed():  # this process is stopping anyway
                return None
            return len(list(session.info.routers_zid()))
        except Exception:
            return None

    def poll() -> None:
        gone_since: float | None = None
        while True:
            count = routers()
            if count is None:
                return
            now = time.monotonic()
            if count:
                gone_since = None
            elif gone_since is None:
                gone_since = now
            elif now - gone_since >= grace_s:
                _terminate(f"no Zenoh router for {grace_s:g} s")
                return
            time.sleep(POLL_S)

    thread = threading.Thread(target=poll, name="uavlink-router-watch", daemon=True)
    thread.start()
    return thread


def _is_command_process() -> bool:
    """True in a uavlink process (``uavlink ...``, ``python -m uavlink.cli|vehicles|ground``),
    false where a library user (a test, a notebook) opened the session: ending the caller's
    process is not a library's business."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    name = getattr(spec, "name", "") or ""
    if name.split(".")[0] in ("uavlink", "vehicles", "ground"):
        return True
    return os.path.basename(sys.argv[0] if sys.argv else "") == "uavlink"


def watch(session: Any, mode: str) -> None:
    """Both lifelines of a uavlink process that has just opened ``session`` in ``mode``."""
    if not _is_command_process():
        return
    watch_parent()
    if mode == "client":
        watch_router(session)
