"""What the benchmarks share: the host's CPU steal, and writing their JSON results."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["cpu_steal", "stolen_fraction", "write_result"]


def cpu_steal() -> tuple[int, int]:
    """(steal, total) CPU jiffies from /proc/stat: time the host took from this VM.

    This machine's two virtual cores are shared with their host, which takes back 5–40 %
    of the CPU when both are busy for more than a second or two; the benchmarks print how
    much it took while they ran, since their figures depend on it."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields)


def stolen_fraction(before: tuple[int, int], after: tuple[int, int]) -> float:
    """The share of CPU time the host took between two :func:`cpu_steal` readings."""
    return (after[0] - before[0]) / max(1, after[1] - before[1])


def write_result(path: str | Path, result: dict[str, Any]) -> None:
    """Write a benchmark's figures as JSON (creating the folder) and say where."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {out}", flush=True)
