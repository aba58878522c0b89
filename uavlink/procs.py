"""Child processes and loopback ports for launchers and tests.

Ports are free ports on 127.0.0.1, fresh for every run and test
(docs/reference/conventions.md, "Network hygiene").

Children start in their own process group with stderr captured to a file, so a launcher
can stop a whole subtree (SIGINT, then SIGTERM, then SIGKILL) and show what a failed
child said. They die with their launcher: on Linux the kernel sends them SIGTERM when it
dies (``PR_SET_PDEATHSIG``), and :mod:`uavlink.lifeline` covers the moment before that
was set (and systems without it) by watching ``os.getppid()``.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from uavlink.lifeline import PARENT_ENV

__all__ = ["Child", "free_tcp_port", "free_udp_base", "free_udp_port", "stop_all"]


def _free_port(kind: socket.SocketKind) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_STREAM)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    return _free_port(socket.SOCK_DGRAM)


def free_udp_base(offsets: Iterable[int], *, start: int = 20000, stop: int = 60000) -> int:
    """A base B such that every UDP port B + offset is free on 127.0.0.1 (randomised start)."""
    offsets = list(offsets)
    span = max(offsets) + 1
    first = start + (os.getpid() * 97 + time.monotonic_ns() // 1000) % (stop - start - span)
    for base in range(first, stop - span, span):
        socks = []
        try:
            for off in offsets:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(sock)
                sock.bind(("127.0.0.1", base + off))
            return base
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
    raise RuntimeError("no free UDP port range on 127.0.0.1")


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
        self, name: str, argv: Sequence[str], log_dir: Path, *, env: dict[str, str] | None = None
    ) -> None:
        self.name = name
        self.argv = [sys.executable, "-m", "uavlink.cli", *argv]
        self.log_path = log_dir / f"{name}.log"
        self.signals_sent: list[int] = []  # what signal() sent, in order
        self._log = open(self.log_path, "wb")  # noqa: SIM115 (closed in wait())
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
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
