"""Human-readable run summary (rich), shared by ``uavlink run`` and ``uavlink report``."""

from __future__ import annotations

import statistics
from collections.abc import Callable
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


def _farthest_from_median(items: list[tuple[str, float]]) -> list[tuple[str, float]]:
    middle = statistics.median(value for _, value in items)
    return sorted(items, key=lambda item: -abs(item[1] - middle))[:WORST]


def _figure_table(
    title: str,
    columns: tuple[str, str],
    items: list[tuple[str, float]],
    *,
    worst: Callable[[], list[tuple[str, float]]],
    label: str,
) -> Table:
    """A two-column table of ``(name, value)`` items: every one up to :data:`FULL_ROWS`;
    beyond, their min/median/max and then ``worst()``, each named ``label.format(name)``."""
    table = Table(title=title, show_edge=False)
    for column in columns:
        table.add_column(column, justify="right")
    if len(items) <= FULL_ROWS:
        for name, value in items:
            table.add_row(name, _fmt(value))
        return table
    for name, value in _spread([value for _, value in items]):
        table.add_row(f"{name} of {len(items)}", _fmt(value))
    for name, value in worst():
        table.add_row(label.format(name), _fmt(value))
    return table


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
    speeds = list(final["speed_mps"].items())
    console.print(
        _figure_table(
            "final speed", ("UAV", "speed (m/s)"), speeds,
            worst=lambda: _farthest_from_median(speeds), label="UAV {}",
        )
    )  # fmt: skip
    pairs = list(final["pair_distance_m"].items())
    console.print(
        _figure_table(
            "final pair distance", ("pair", "distance (m)"), pairs,
            worst=lambda: sorted(pairs, key=lambda item: item[1])[:WORST], label="closest {}",
        )
    )  # fmt: skip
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
