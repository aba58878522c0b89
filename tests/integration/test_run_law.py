"""`uavlink run --law` with the swarm engine: the children fly the law the launcher was
given, the log records it, and `uavlink verify` re-flies it (docs/paper-notes.md «The
paper's law, side by side»)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from uavlink.analysis.verify import load_inputs, verify_log
from uavlink.scenario import with_law

CLI = [sys.executable, "-m", "uavlink.cli"]


@pytest.mark.slow
def test_swarm_flies_the_law_of_the_law_option(tmp_path: Path) -> None:
    log = tmp_path / "paper.mcap"
    proc = subprocess.run(
        [*CLI, "run", "paper-fig3", "--law", "paper", "--duration", "3", "--quiet", "--json",
         "--log", str(log)],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["problems"] == []
    inputs = load_inputs(log)
    assert inputs.scenario.gains.law == "paper"  # the recorded scenario text says so
    result = verify_log(log, inputs)
    assert result.ok and result.matched == result.compared == 3 * 150
    # The agents flew the paper's law, not the project's: the project's law, given the
    # same log, computes other controls (from t = 0.5 s, when samples arrive).
    ours = dataclasses.replace(inputs, scenario=with_law(inputs.scenario, "uavlink"))
    assert verify_log(log, ours).divergent > 0
