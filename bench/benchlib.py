"""What the benchmarks share: the host's CPU steal, writing their JSON results, and the
ring scenario the swarm and batch benchmarks fly."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["VARYING_DELAY", "cpu_steal", "ring_text", "stolen_fraction", "write_result"]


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


# The swarm issue's ring: τ(t) a sinusoid between 0.3 and 0.7 s (per-link phase), 5 % loss.
VARYING_DELAY = ('profile = "sinusoid"', "tau_s = 0.5", "amplitude_s = 0.2", "period_s = 10.0",
                 "loss = 0.05")  # fmt: skip


def ring_text(n: int, duration_s: float, delay: tuple[str, ...] = ("tau_s = 0.5",)) -> str:
    """A ring of ``n`` on a 300 m grid flying north at 3 km, Eq. 21 between all pairs,
    ``delay``'s ``[delay]`` lines (a constant 0.5 s; :data:`VARYING_DELAY`); a V, then a
    line abreast from ``duration_s / 2``."""
    columns = max(1, int(np.ceil(np.sqrt(n))))
    lines = [
        'name = "bench-ring"', f"duration_s = {duration_s}", "control_period_s = 0.02",
        "physics_substeps = 2", "seed = 1", "[topology]", 'graph = "ring"',
        "[gains]", 'collision_scope = "all"', "sigma_m = 150.0", "accel_limit_mps2 = 40.0",
        "[delay]", *delay, "[reference]", "p0 = [0.0, 0.0, 3000.0]",
        "v0 = [150.0, 0.0, 0.0]", "[formations.v]", 'shape = "v"', "spacing_m = 300.0",
        "[formations.line]", 'shape = "line"', "spacing_m = 300.0", "[[schedule]]", "t_s = 0.0",
        'formation = "v"', "[[schedule]]", f"t_s = {duration_s / 2}", 'formation = "line"',
    ]  # fmt: skip
    for i in range(n):
        x, y = -(i // columns) * 300.0, (i % columns - columns / 2) * 300.0
        lines += ["[[vehicles]]", f"id = {i + 1}", f"position = [{x}, {y}, 3000.0]",
                  "speed_mps = 150.0", "heading_deg = 0.0"]  # fmt: skip
    return "\n".join(lines) + "\n"
