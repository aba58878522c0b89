"""Hosts for multi-host runs on one machine: Linux network namespaces joined by veth pairs
(tests/integration/test_multihost.py and bench/multihost.py; docs/multihost.md).

A :class:`Lab` of N namespaces is a chain: host i and host i+1 are joined by a veth pair
whose two ends are 169.254.(10+i).1/30 and .2/30, link-local addresses that exist only on
that pair (nothing else routes them; a namespace has no other interface but its own
loopback). Every name (namespaces, veths) is unique per lab, and :meth:`Lab.close` removes
them all, and the processes the lab started, by pid, whatever happened.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Lab", "LabHost", "host_file_text", "netns_unavailable", "router_auth_config"]


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    probe = f"uavl-probe-{secrets.token_hex(3)}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


@dataclass(frozen=True)
class LabHost:
    name: str  # the namespace
    addresses: tuple[str, ...]  # its veth ends' addresses, link by link


def host_file_text(swarm: str, port_base: int, hosts: Sequence[dict[str, object]]) -> str:
    """A host file (docs/multihost.md) for ``hosts``: each a dict with ``name`` and the
    host keys (``address``, ``router``, ``connect``, ``vehicles``, ``agents``, ``services``)."""
    lines = [f'swarm = "{swarm}"', f"port_base = {port_base}"]
    for host in hosts:
        lines.append(f"\n[hosts.{host['name']}]")
        for field, value in host.items():
            if field == "name":
                continue
            value = list(value) if isinstance(value, tuple) else value
            lines.append(f"{field} = {json.dumps(value)}")  # (TOML's strings, lists, booleans)
    return "\n".join(lines) + "\n"


def router_auth_config(folder: Path) -> Path:
    """The ``--zenoh-config`` every host's ``uavlink run`` takes (docs/multihost.md, "Router
    configs"): a fresh user and password that the hosts' routers present to one another,
    and the dictionary that accepts it (a ``peer`` of each run's access control)."""
    user, password = f"lab-{secrets.token_hex(3)}", secrets.token_urlsafe(18)
    users = folder / "lab-users.txt"
    users.write_text(f"{user}:{password}\n")
    users.chmod(0o600)
    config = folder / "lab-routers.json5"
    auth = {"usrpwd": {"user": user, "password": password, "dictionary_file": str(users)}}
    config.write_text(json.dumps({"transport": {"auth": auth}}, indent=2) + "\n")
    config.chmod(0o600)
    return config


class Lab:
    """``count`` namespaces in a chain (module docstring)."""

    def __init__(self, count: int) -> None:
        tag = secrets.token_hex(3)
        self.hosts: list[LabHost] = []
        self.links: list[tuple[str, str]] = []  # veth names, link by link (host i's, i+1's)
        self.processes: list[subprocess.Popen[bytes]] = []
        self._names = [f"uavl-{tag}-{i}" for i in range(count)]
        try:
            for name in self._names:
                _ip("netns", "add", name)
                _ip("-n", name, "link", "set", "lo", "up")
            addresses: list[list[str]] = [[] for _ in range(count)]
            for i in range(count - 1):
                ends = (f"uv{tag}{i}a", f"uv{tag}{i}b")
                _ip("link", "add", ends[0], "netns", self._names[i], "type", "veth",
                    "peer", "name", ends[1], "netns", self._names[i + 1])  # fmt: skip
                for side, (ns, end) in enumerate(((self._names[i], ends[0]), (self._names[i + 1], ends[1]))):  # fmt: skip
                    address = f"169.254.{10 + i}.{side + 1}"
                    _ip("-n", ns, "addr", "add", f"{address}/30", "dev", end)
                    _ip("-n", ns, "link", "set", end, "up")
                    addresses[i + side].append(address)
                self.links.append(ends)
            self.hosts = [LabHost(n, tuple(a)) for n, a in zip(self._names, addresses, strict=True)]
        except BaseException:
            self.close()
            raise

    def popen(self, host: int, argv: Sequence[str], log: Path) -> subprocess.Popen[bytes]:
        """``argv`` in namespace ``host`` (its own process group), output to ``log``; with
        this interpreter's environment (PATH first to its venv), so the code run inside is
        the code under test."""
        env = dict(os.environ)
        env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
        with open(log, "wb") as out:
            proc = subprocess.Popen(
                ["ip", "netns", "exec", self.hosts[host].name, *argv],
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
            )
        self.processes.append(proc)
        return proc

    def netem(self, link: int, delay_ms: float) -> str | None:
        """Delay every packet on both ends of ``link`` by ``delay_ms`` (tc netem); the
        reason it cannot (None: done)."""
        if shutil.which("tc") is None:
            return "no `tc` command (iproute2)"
        for ns, end in zip(
            (self._names[link], self._names[link + 1]), self.links[link], strict=True
        ):
            done = subprocess.run(
                ["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", end, "root",
                 "netem", "delay", f"{delay_ms:g}ms"],
                capture_output=True, text=True, timeout=30, check=False,
            )  # fmt: skip
            if done.returncode != 0:
                return f"tc netem: {done.stderr.strip() or done.returncode}"
        return None

    def close(self) -> None:
        """Stop the lab's processes (SIGINT, then SIGKILL, by process group), then remove
        the namespaces (their veths go with them)."""
        for proc in self.processes:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGINT)
        deadline = time.monotonic() + 20.0
        for proc in self.processes:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5.0)
        for name in self._names:
            _ip("netns", "del", name, check=False)
