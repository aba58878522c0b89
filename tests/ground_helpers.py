"""The ground station tests' scenario: paper-fig3 shortened, its line formation early."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PERIOD_S = 0.1
LINE_AT_S = 4.0


def short_fig3_text() -> str:
    """paper-fig3 with a 0.1 s period, the line at 4 s, 100 s long and one obstacle."""
    text = (REPO / "uavlink/scenario/bundled/paper-fig3.toml").read_text()
    for old, new in (
        ("duration_s = 200.0", "duration_s = 100.0"),
        ("control_period_s = 0.02", f"control_period_s = {PERIOD_S}"),
        ("t_s = 120.0", f"t_s = {LINE_AT_S}"),
    ):
        assert old in text
        text = text.replace(old, new)
    return text + "\n[[obstacles]]\ncentre = [9000.0, 900.0, 3000.0]\nradius_m = 80.0\n"
