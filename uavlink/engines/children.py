"""Child processes of a launcher (the swarm engine) and of tests.

Children start in their own process group with stderr captured to a file, so a launcher
can stop a whole subtree (SIGINT, then SIGTERM, then SIGKILL) and show what a failed
child said. They die with their launcher: on Linux the kernel sends them SIGTERM when it
dies (``PR_SET_PDEATHSIG``), and :mod:`uavlink.process.lifeline` covers the moment before that
was set (and systems without it) by watching ``os.getppid()``.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from uavlink.process.lifeline import PARENT_ENV

__all__ = ["SELF_STOP_WAIT_S", "Child", "stop_all"]

# After the final tick of a run: how long a launcher waits for the children that end by
# themselves (agents, the ground station) before it stops them.
SELF_STOP_WAIT_S = 5.0


PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _load_prctl() -> Any:
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()  # resolved here: between fork and exec only the call itself runs


def _die_with_parent() -> None:
    """``preexec_fn``: ask the kernel for SIGTERM when the parent dies (Linux; else a no-op).

    The "parent" is the thread that started the child: start children from a thread that
    outlives them (a launcher starts and stops them from the same thread)."""
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


class Child:
    """A ``python -m uavlink.cli ...`` child in its own process group, stderr to a file."""

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        log_dir: Path,
        *,
        env: dict[str, str] | None = None,
        terminal: bool = False,
    ) -> None:
        """``terminal``: its stderr is the launcher's (``uavlink run --monitor``: the ground
        station draws on the terminal), so its log file stays empty."""
        self.name = name
        self.argv = [sys.executable, "-m", "uavlink.cli", *argv]
        self.log_path = log_dir / f"{name}.log"
        self.signals_sent: list[int] = []  # what signal() sent, in order
        self._log = open(self.log_path, "wb")  # noqa: SIM115 (closed in wait())
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=None if terminal else subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_die_with_parent,  # noqa: PLW1509 (one foreign call, no Python locks)
            env=dict(
                os.environ, PYTHONUNBUFFERED="1", **{PARENT_ENV: str(os.getpid())}, **(env or {})
            ),
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, signum: int) -> None:
        if self.alive():
            self.signals_sent.append(signum)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signum)

    def stopped_as_asked(self) -> bool:
        """Exited 0, or died of the one SIGINT it was sent to stop. A Python process that is
        already exiting on its own has reset its handlers to the default while it finalises
        (CPython does so before the process ends), so a stop request in that window ends it
        with -SIGINT instead of a clean exit: it stopped, as it was asked to."""
        code = self.proc.returncode
        return code == 0 or (code == -signal.SIGINT and self.signals_sent == [signal.SIGINT])

    def wait(self, timeout_s: float) -> int | None:
        try:
            code = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None
        self._log.close()
        return code

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


def stop_all(children: Sequence[Child], *, grace_s: float = 5.0) -> dict[str, int | None]:
    """SIGINT every child, then SIGTERM, then SIGKILL what is left; exit codes by name."""
    codes: dict[str, int | None] = {}
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
        live = [c for c in children if c.name not in codes or codes[c.name] is None]
        if not live:
            break
        for child in live:
            child.signal(sig)
        deadline = time.monotonic() + wait_s
        for child in live:
            codes[child.name] = child.wait(max(0.0, deadline - time.monotonic()))
    return codes
