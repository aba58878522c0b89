"""Human-readable run summary (rich), shared by ``uavlink run`` and ``uavlink report``."""

from __future__ import annotations

import statistics
from typing import Any

from rich.console import Console
from rich.table import Table

__all__ = ["FULL_ROWS", "WORST", "print_summary"]

FULL_ROWS = 8  # a table lists every vehicle or pair up to this many rows
WORST = 3  # beyond, the worst few after min/median/max
WARNINGS = 5  # warnings printed, then how many more


def _fmt(x: float | None, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _spread(values: list[float]) -> list[tuple[str, float]]:
    ordered = sorted(values)
    return [("min", ordered[0]), ("median", statistics.median(ordered)), ("max", ordered[-1])]


def print_summary(report: dict[str, Any], console: Console | None = None) -> None:
    """Final speeds, pair distances, shape/tracking error and safety figures.

    Up to :data:`FULL_ROWS` rows a table lists every vehicle (pair); beyond, it gives the
    min/median/max and the :data:`WORST` worst: the speeds farthest from the median, the
    closest pairs.
    """
    console = console or Console()
    final = report["final"]
    header = (
        f"[bold]{report['scenario']}[/bold]  engine={report['engine']}  seed={report['seed']}  "
        f"duration={report['duration_s']:.1f} s  final formation={final['formation']}"
    )
    console.print(header)
    t_final = final.get("t_s")
    span_end = report.get("t_end_s")
    if t_final is not None and span_end is not None and t_final < span_end - 1e-6:
        console.print(
            f"[yellow]final figures at t = {t_final:.1f} s[/yellow]: the last time every vehicle"
            " has a state (a vehicle's states end there)"
        )
    speed_items = list(final["speed_mps"].items())
    speeds = Table(title="final speed", show_edge=False)
    speeds.add_column("UAV", justify="right")
    speeds.add_column("speed (m/s)", justify="right")
    if len(speed_items) <= FULL_ROWS:
        for sysid, speed in speed_items:
            speeds.add_row(sysid, _fmt(speed))
    else:
        values = [speed for _, speed in speed_items]
        middle = statistics.median(values)
        for name, value in _spread(values):
            speeds.add_row(f"{name} of {len(values)}", _fmt(value))
        worst = sorted(speed_items, key=lambda item: -abs(item[1] - middle))[:WORST]
        for sysid, speed in worst:
            speeds.add_row(f"UAV {sysid}", _fmt(speed))
    console.print(speeds)
    pair_items = list(final["pair_distance_m"].items())
    pairs = Table(title="final pair distance", show_edge=False)
    pairs.add_column("pair", justify="right")
    pairs.add_column("distance (m)", justify="right")
    if len(pair_items) <= FULL_ROWS:
        for name, dist in pair_items:
            pairs.add_row(name, _fmt(dist))
    elif pair_items:
        for name, value in _spread([dist for _, dist in pair_items]):
            pairs.add_row(f"{name} of {len(pair_items)}", _fmt(value))
        for name, dist in sorted(pair_items, key=lambda item: item[1])[:WORST]:
            pairs.add_row(f"closest {name}", _fmt(dist))
    console.print(pairs)
    facts = Table(show_header=False, show_edge=False)
    facts.add_column()
    facts.add_column(justify="right")
    facts.add_row("shape error (m)", _fmt(final["shape_error_m"], 3))
    facts.add_row("tracking error (m)", _fmt(final["tracking_error_m"], 3))
    facts.add_row("min separation (m)", _fmt(report["min_separation_m"]))
    facts.add_row("min obstacle clearance (m)", _fmt(report["min_obstacle_clearance_m"]))
    facts.add_row("saturated control samples", f"{100 * report['saturation_fraction']:.1f} %")
    facts.add_row("agent deadline misses", str(report["deadline_misses"]))
    for rec in report["reconfigurations"]:
        settle = rec["settle_time_s"]
        facts.add_row(
            f"{rec['formation']} @ {rec['t_s']:.1f} s settles in",
            "not settled" if settle is None else f"{settle:.1f} s",
        )
    console.print(facts)
    warnings = report.get("warnings", [])
    for warning in warnings[:WARNINGS]:
        console.print(f"[yellow]warning:[/yellow] {warning}")
    if len(warnings) > WARNINGS:
        console.print(f"[yellow]warning:[/yellow] … and {len(warnings) - WARNINGS} more")
    for problem in report.get("damage", []):
        console.print(f"[red]damaged log:[/red] {problem}")
