"""The run's guest gateway: where guests connect, and where their denials are counted.

Zenoh's access control counts nothing; it traces each decision (:mod:`uavlink.bus.denials`).
Tracing the run's own router would trace every message of the swarm, so guests do not
connect to it: the launcher starts a second router, a child (``uavlink router
--count-denials``), on a fresh loopback port, joined to the run's router as the ``gateway``
role (which may watch and ask what a guest may, docs/security.md). Its own list denies a
guest every message that writes (:func:`uavlink.bus.trust.gateway_access_control`) and
looks only at what guests send, so its trace costs what guests do, never the swarm's
traffic; it writes the counts to a file of the run's process folder, which the launcher
reads (:meth:`Gateway.counts`).

It is no participant: nobody waits for it, it publishes nothing (its close waits for no
recorder), and it is stopped by its id with the other children. If it exits mid-run the
run flies on (a warning; guests can no longer watch).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from uavlink.bus.denials import read_counts
from uavlink.bus.trust import RunAccess
from uavlink.engines.children import Child, stop_all
from uavlink.process.ports import free_tcp_port

__all__ = ["Gateway"]

log = logging.getLogger("uavlink.engines.swarm")
UP_TIMEOUT_S = 15.0  # how long the launcher waits for the gateway to join its router


class Gateway:
    """The guest gateway child: ``endpoint`` (where guests connect), :meth:`counts`."""

    def __init__(
        self, access: RunAccess, run_endpoint: str, proc_dir: Path, env: dict[str, str]
    ) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.counts_path = proc_dir / "gateway-denials.json"
        argv = [
            "router", "--zenoh-listen", self.endpoint, "--zenoh-connect", run_endpoint,
            "--zenoh-config", str(access.gateway_config()),
            "--count-denials", str(self.counts_path),
        ]  # fmt: skip
        self.child = Child("gateway", argv, proc_dir, env=env)
        self.exit_code: int | None = None

    def wait_up(self, session: Any, routers_before: set[str]) -> bool:
        """Wait (bounded) until a router that was not joined to ``session`` before is: the
        gateway; False (with a warning) if it did not come, or exited."""
        deadline = time.monotonic() + UP_TIMEOUT_S
        while time.monotonic() < deadline and self.child.alive():
            if {str(z) for z in session.info.routers_zid()} - routers_before:
                return True
            time.sleep(0.05)
        log.warning(
            "the guest gateway did not join the run's router (%s); guests cannot watch:\n%s",
            "exited" if not self.child.alive() else f"not within {UP_TIMEOUT_S:g} s",
            self.child.tail(),
        )
        return False

    def counts(self) -> dict[str, int]:
        """What it denied so far: ``{"guest put _flush/*": 8, …}``."""
        return read_counts(self.counts_path)

    def stop(self) -> dict[str, int]:
        """Stop it (SIGINT, then harder) and return its final counts."""
        if self.exit_code is None:
            self.exit_code = stop_all([self.child], grace_s=5.0).get("gateway")
            if self.exit_code not in (0, None) and not self.child.stopped_as_asked():
                log.warning("the guest gateway exited (%s):\n%s", self.exit_code, self.child.tail())
        return self.counts()
