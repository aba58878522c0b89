"""Processes seen from outside, through /proc: what a test that starts a launcher needs
to know of the processes it started in turn."""

from __future__ import annotations

import os
from pathlib import Path


def children_of(pid: int) -> dict[int, list[str]]:
    """Live (not zombie) processes whose parent is ``pid``: their argv."""
    out: dict[int, list[str]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        if fields[0] != "Z" and int(fields[1]) == pid:
            out[int(entry)] = [a.decode(errors="replace") for a in argv if a]
    return out
