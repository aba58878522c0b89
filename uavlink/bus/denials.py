"""Counting a Zenoh router's access-control denials from its trace lines (docs/security.md,
"Denials are counted").

Zenoh 1.10's access control has no counter and no callback: it writes each decision as a
Rust tracing line (target :data:`ACL_TRACE_TARGET`, level TRACE) on the process's stdout::

    … access_control: <zid> on Interface(lo)+Username(guest-1a2b3c)+Transport(Tcp)+<zid> is unauthorized to Put (ingress) on uavlink/s/_flush/…
    … access_control: Using cached result: <zid> is unauthorized to Put (ingress) on uavlink/s/clock

The second form is a message on a key expression its session declared; the first, a
message on a key given whole — or one of the checks Zenoh makes of every message kind when
a session declares a key expression (its cache, not messages: such a group always holds one
``Declare/Undeclare Queryable`` line, allowed or denied, after its ``Reply``, ``Put`` and
``Delete`` lines, whose denials are taken back when it comes).

:class:`DenialCounter` reads such lines, whatever else the stream holds (ANSI colours, lines
of other programs, a hostile key with spaces or escape sequences), and counts the denials
of messages sent *into* the router (``ingress``) by ``(role, message, key kind)``. Memory
is bounded: roles are the run's (:func:`uavlink.bus.trust.role_of_user`) or ``unknown``,
key kinds are the swarm's (:func:`key_kind`) or ``other``, at most :data:`MAX_ENTRIES` of
them, and at most :data:`MAX_SESSIONS` sessions' user names are remembered.
"""

from __future__ import annotations

import json
import os
import re
import threading
from collections import Counter
from pathlib import Path
from typing import BinaryIO

from uavlink.bus.channels import channel_kind
from uavlink.bus.keys import parse_key
from uavlink.bus.trust import role_of_user

__all__ = [
    "ACL_TRACE_TARGET",
    "MAX_ENTRIES",
    "MAX_LINE",
    "DenialCounter",
    "key_kind",
    "read_counts",
    "read_lines",
    "write_counts",
]

ACL_TRACE_TARGET = "zenoh::net::routing::interceptor::access_control"
MAX_LINE = 8192  # a line is read up to this many bytes; the rest of it is skipped
MAX_ENTRIES = 512  # (role, message, kind) counters; past them, (role, message, "other")
MAX_SESSIONS = 4096  # zid -> role remembered (the cached-result lines name no user)

_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
_LINE = re.compile(
    r"(?:Using cached result: )?(?P<zid>[0-9a-f]{1,64})(?: on (?P<subject>\S*))?"
    r" is (?P<un>un)?authorized to (?P<what>[A-Za-z/ ]{1,64}?) \((?P<flow>ingress|egress)\) on (?P<key>.*)$"
)
_SUBJECT = re.compile(r"(?:^|\+)Username\((?P<user>[^()+]{0,128})\)")
# Zenoh's names of the messages it checks -> the ACL's own names (docs/security.md).
_MESSAGES = {
    "Put": "put",
    "Delete": "delete",
    "Reply": "reply",
    "Query": "query",
    "Get": "query",
    "Declare Queryable": "declare_queryable",
    "Declare Subscriber": "declare_subscriber",
    "Liveliness Token": "liveliness_token",
    "Liveliness Query": "liveliness_query",
    "Declare Liveliness Subscriber": "declare_liveliness_subscriber",
}
_CACHE_MARK = "Declare/Undeclare Queryable"  # one per cache group
_TAKEN_BACK = ("reply", "put", "delete")  # the group's lines of those message names
# The run's own key families that are not log channels (docs/reference/zenoh-keys.md).
_CONTROL_FAMILIES = ("_flush/", "_recorded/", "alive/")


def key_kind(key: str, swarm: str | None = None) -> str:
    """What a denial's key is counted under: the kind of a key of ``swarm`` (any swarm if
    None) as the key tables name it (``clock``, ``lockstep/*``, ``vehicle/*/mavlink/up``,
    ``_flush/*``), else ``other``: never the key itself, whose text is the sender's."""
    parsed = parse_key(key) if key.startswith("uavlink/") else None
    if parsed is None or parsed.swarm is None or (swarm is not None and parsed.swarm != swarm):
        return "other"
    scope = "vehicle/*/" if parsed.sysid is not None else ""
    kind = parsed.kind
    if parsed.sysid is not None and kind == "link/set":
        return scope + kind
    for family in _CONTROL_FAMILIES:
        if parsed.sysid is None and kind.startswith(family) and len(kind) > len(family):
            return family + "*"
    entry = channel_kind(kind, per_vehicle=parsed.sysid is not None)
    return scope + entry.name if entry is not None and not entry.derived else "other"


class DenialCounter:
    """Counts the ingress denials in a router's ACL trace lines (see the module's
    docstring); thread-safe: one thread feeds, another reads :meth:`counts`."""

    def __init__(self, swarm: str | None = None) -> None:
        self.swarm = swarm
        self._counts: Counter[tuple[str, str, str]] = Counter()
        self._roles: dict[str, str] = {}  # zid -> role, from the lines that name its user
        self._lock = threading.Lock()
        self.lines = 0  # lines read (any)
        self.unreadable = 0  # lines whose reading failed (none expected)

    def feed(self, raw: bytes | str) -> None:
        """One line of the router's output (at most :data:`MAX_LINE` of it is looked at)."""
        self.lines += 1
        text = raw[:MAX_LINE].decode("utf-8", "replace") if isinstance(raw, bytes) else raw
        at = text.find(ACL_TRACE_TARGET)
        if at < 0:
            return
        text = _ANSI.sub("", text[at + len(ACL_TRACE_TARGET) :][:MAX_LINE]).lstrip(": ")
        m = _LINE.match(text)
        if m is None:
            return
        self._learn(m)
        what = m.group("what")
        if m.group("flow") != "ingress" or (not m.group("un") and what != _CACHE_MARK):
            return
        role = self._roles.get(m.group("zid"), "unknown")
        kind = key_kind(m.group("key").rstrip("\r\n"), self.swarm)
        with self._lock:
            if what == _CACHE_MARK:  # a declared key expression's checks, not messages
                for message in _TAKEN_BACK:
                    entry = self._entry(role, message, kind)
                    if self._counts[entry] > 0:
                        self._counts[entry] -= 1
                return
            if what.startswith("Declare/Undeclare "):
                return
            self._counts[self._entry(role, _MESSAGES.get(what, "other"), kind)] += 1

    def _learn(self, m: re.Match[str] | None) -> None:
        if m is None or not m.group("subject"):
            return
        found = _SUBJECT.search(m.group("subject"))
        if found is None:
            return
        zid = m.group("zid")
        if zid not in self._roles and len(self._roles) >= MAX_SESSIONS:
            return
        self._roles[zid] = role_of_user(found.group("user")) or "unknown"

    def _entry(self, role: str, message: str, kind: str) -> tuple[str, str, str]:
        entry = (role, message, kind)
        if entry in self._counts or len(self._counts) < MAX_ENTRIES:
            return entry
        return (role, message, "other")

    def counts(self) -> dict[str, int]:
        """``{"guest put _flush/*": 8, …}``: each (role, message, key kind) denied, sorted."""
        with self._lock:
            items = sorted((k, n) for k, n in self._counts.items() if n > 0)
        return {" ".join(k): n for k, n in items}


def read_lines(stream: BinaryIO, counter: DenialCounter) -> None:
    """Feed ``counter`` every line of ``stream`` (binary, blocking) until its end; a line
    longer than :data:`MAX_LINE` is fed its first :data:`MAX_LINE` bytes, the rest skipped."""
    skipping = False
    while True:
        chunk = stream.readline(MAX_LINE)
        if not chunk:
            return
        if not skipping:
            try:
                counter.feed(chunk)
            except Exception:  # never stop draining: Zenoh would block on a full pipe
                counter.unreadable += 1
        skipping = not chunk.endswith(b"\n")


def write_counts(path: Path, counter: DenialCounter) -> None:
    """``{"denied": {...}, "lines": N}`` to ``path``, replaced whole (a reader never sees
    half of it)."""
    text = json.dumps({"denied": counter.counts(), "lines": counter.lines})
    partial = path.with_name(path.name + ".partial")
    partial.write_text(text)
    os.replace(partial, path)


def read_counts(path: Path) -> dict[str, int]:
    """The counts :func:`write_counts` wrote to ``path``; empty if it wrote none (or
    something else is there: this is the launcher reading its own child's file)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    denied = data.get("denied") if isinstance(data, dict) else None
    if not isinstance(denied, dict):
        return {}
    return {
        str(k)[:256]: v
        for k, v in list(denied.items())[:1024]
        if isinstance(v, int) and not isinstance(v, bool) and v > 0
    }
