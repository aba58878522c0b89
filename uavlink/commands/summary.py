"""Human-readable run summary (rich), shared by ``uavlink run`` and ``uavlink report``."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.table import Table

__all__ = ["print_summary"]


def _fmt(x: float | None, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def print_summary(report: dict[str, Any], console: Console | None = None) -> None:
    """Per-vehicle speeds, final pair distances, shape/tracking error and safety figures."""
    console = console or Console()
    final = report["final"]
    header = (
        f"[bold]{report['scenario']}[/bold]  engine={report['engine']}  seed={report['seed']}  "
        f"duration={report['duration_s']:.1f} s  final formation={final['formation']}"
    )
    console.print(header)
    speeds = Table(title="final speed", show_edge=False)
    speeds.add_column("UAV", justify="right")
    speeds.add_column("speed (m/s)", justify="right")
    for sysid, speed in final["speed_mps"].items():
        speeds.add_row(sysid, _fmt(speed))
    console.print(speeds)
    pairs = Table(title="final pair distance", show_edge=False)
    pairs.add_column("pair", justify="right")
    pairs.add_column("distance (m)", justify="right")
    items = list(final["pair_distance_m"].items())
    for name, dist in items[:12]:
        pairs.add_row(name, _fmt(dist))
    if len(items) > 12:
        pairs.add_row("…", f"{len(items) - 12} more")
    console.print(pairs)
    facts = Table(show_header=False, show_edge=False)
    facts.add_column()
    facts.add_column(justify="right")
    facts.add_row("shape error (m)", _fmt(final["shape_error_m"], 3))
    facts.add_row("tracking error (m)", _fmt(final["tracking_error_m"], 3))
    facts.add_row("min separation (m)", _fmt(report["min_separation_m"]))
    facts.add_row("min obstacle clearance (m)", _fmt(report["min_obstacle_clearance_m"]))
    facts.add_row("saturated control samples", f"{100 * report['saturation_fraction']:.1f} %")
    facts.add_row("deadline misses", str(report["deadline_misses"]))
    for rec in report["reconfigurations"]:
        settle = rec["settle_time_s"]
        facts.add_row(
            f"{rec['formation']} @ {rec['t_s']:.1f} s settles in",
            "not settled" if settle is None else f"{settle:.1f} s",
        )
    console.print(facts)
    for warning in report.get("warnings", []):
        console.print(f"[yellow]warning:[/yellow] {warning}")
    for problem in report.get("damage", []):
        console.print(f"[red]damaged log:[/red] {problem}")
