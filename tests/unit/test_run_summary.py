"""The run's summary as `uavlink run` prints it: a lost vehicle's run, a large swarm's."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from rich.console import Console

from uavlink.analysis.report import compute_report, load_run
from uavlink.bus.messages import State, Status
from uavlink.commands.summary import print_summary
from uavlink.log.writer import LogWriter, run_metadata


def _write_log_with_a_lost_vehicle(path: Path) -> None:
    """Vehicle 2 logs states until t = 2 s, vehicle 1 to t = 6 s; agent 1 reports 7 misses."""
    with LogWriter(path, epoch_ns=1_000_000_000) as log:
        log.metadata(
            "uavlink.run",
            run_metadata(
                scenario_name="lost", scenario_text="", seed=1, engine="swarm", swarm="k",
                epoch_ns=log.epoch_ns,
            ),
        )  # fmt: skip
        for k in range(13):
            t = k * 0.5
            for sysid in (1, 2):
                if sysid == 2 and t > 2.0:
                    continue
                state = State(
                    sysid=sysid, seq=k, t=t, p=[0.0, 100.0 * t, 50.0 * sysid], v=[0, 100, 0]
                )
                log.write(f"uavlink/k/vehicle/{sysid}/state", state, t)  # fmt: skip
            status = Status(sysid=1, seq=k, t=t, formation_id=0, mode="OFFBOARD", deadline_misses=min(k, 7))  # fmt: skip
            log.write("uavlink/k/vehicle/1/status", status, t)


def test_summary_duration_is_the_run_not_the_last_common_sample(tmp_path: Path) -> None:
    """A vehicle lost at t = 2 s of a 6 s run: the summary said "duration = 2.0 s"."""
    path = tmp_path / "lost.mcap"
    _write_log_with_a_lost_vehicle(path)
    report = compute_report(load_run(path))
    assert report["duration_s"] == pytest.approx(6.0)
    assert report["final"]["t_s"] == pytest.approx(2.0)
    assert report["deadline_misses"] == 7
    buffer = io.StringIO()
    print_summary(report, Console(file=buffer, width=120))
    text = buffer.getvalue()
    assert "duration=6.0 s" in text
    assert "final figures at t = 2.0 s" in text
    assert "agent deadline misses" in text


def test_summary_of_a_large_swarm_is_short() -> None:
    ids = list(range(1, 101))
    speeds = {str(i): 100.0 + (i == 57) * 40.0 for i in ids}
    pairs = {f"{a}-{b}": float(a + b) for a in ids for b in ids if a < b}
    pairs["13-14"] = 3.5
    report = {
        "scenario": "big", "engine": "swarm", "seed": 0, "duration_s": 10.0, "t_end_s": 10.0,
        "final": {"t_s": 10.0, "formation": "grid", "speed_mps": speeds, "pair_distance_m": pairs,
                  "shape_error_m": 0.1, "tracking_error_m": 0.2},
        "min_separation_m": 3.5, "min_obstacle_clearance_m": None, "saturation_fraction": 0.0,
        "deadline_misses": 0, "reconfigurations": [], "warnings": [f"w{i}" for i in range(50)],
        "damage": [],
    }  # fmt: skip
    buffer = io.StringIO()
    print_summary(report, Console(file=buffer, width=120))
    lines = buffer.getvalue().splitlines()
    text = "\n".join(lines)
    assert len(lines) < 45, text
    assert "median of 100" in text and "median of 4950" in text
    assert "UAV 57" in text and "140.00" in text  # the odd one out
    assert "closest 13-14" in text and "3.50" in text
    assert "… and 45 more" in text
