"""Lockstep is lockstep: a stopped process delays a run, it never changes it silently
(docs/swarm.md, "Determinism" and "Faults").

A short ``paper-fig3`` run is flown undisturbed, then with a vehicle, an agent and the ground
station each stopped (SIGSTOP) for twice the tick timeout (the agents' ``--tick-timeout``,
2 s, that once made a swarm fly on without a late input) and continued: each run logs the
undisturbed run's ``state`` and ``control`` payloads byte for byte and says it is a clean
deterministic run. Stopped for longer than its Zenoh lease (10 s), a vehicle is lost: the
run says it is not clean, naming the vehicle and its tick, and so do ``log info`` and
``verify``. No timing is asserted: however loaded the machine, each run either is identical
or says it is not.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from log_helpers import state_control_payloads

from uavlink.engines.swarm import SwarmHandles, SwarmOptions, SwarmResult, run_swarm
from uavlink.log.reader import read_metadata
from uavlink.scenario import load_scenario

pytestmark = pytest.mark.slow

DURATION_S = 3.0
STOP_TICK = 50
TICK_TIMEOUT_S = 2.0  # the agents' default --tick-timeout; also the clock's, for its notes
LEASE_S = 10.0  # Zenoh's default lease: a process stopped longer loses its session


def _fly(path: Path, stop: tuple[str, float] | None = None) -> SwarmResult:
    sc = load_scenario("paper-fig3").replace(duration_s=DURATION_S)
    stopped: list[threading.Timer] = []

    def hook(tick: int, h: SwarmHandles) -> None:
        if stop is not None and tick >= STOP_TICK and not stopped:
            child = h.children[stop[0]]
            child.signal(signal.SIGSTOP)
            stopped.append(threading.Timer(stop[1], child.signal, (signal.SIGCONT,)))
            stopped[0].start()

    options = SwarmOptions(  # a process per vehicle and per agent: one of them is stopped
        scenario_ref="paper-fig3", tick_timeout_s=TICK_TIMEOUT_S, vehicles_per_process=1
    )
    try:
        result = run_swarm(sc, path, options, hook=hook)
    finally:
        for timer in stopped:
            timer.join()
    if result.process_logs is not None:
        shutil.rmtree(result.process_logs, ignore_errors=True)
    assert stop is None or stopped, "the hook never stopped anybody"
    return result


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory: pytest.TempPathFactory) -> dict:
    path = tmp_path_factory.mktemp("stall") / "undisturbed.mcap"
    result = _fly(path)
    assert result.clean, (result.lost, result.failure)
    return state_control_payloads(path)


@pytest.mark.parametrize("child", ["vehicle-2", "agent-2", "ground"])
def test_a_process_stopped_for_twice_the_tick_timeout_delays_the_run_and_changes_nothing(
    child: str, undisturbed: dict, tmp_path: Path
) -> None:
    path = tmp_path / f"{child}.mcap"
    result = _fly(path, (child, 2 * TICK_TIMEOUT_S))
    clock = read_metadata(path)["uavlink.clock"]
    if result.clean:
        assert clock["deterministic"] == "true" and json.loads(clock["faults"]) == []
        assert state_control_payloads(path) == undisturbed
    else:  # a machine so loaded that it lost its session: said, with who and when
        assert clock["deterministic"] == "false"
        assert any(entry.startswith(child.replace("-", " ")) for entry in result.lost), result.lost


def test_a_vehicle_stopped_past_its_lease_is_lost_and_the_run_says_so(
    undisturbed: dict, tmp_path: Path
) -> None:
    path = tmp_path / "lost.mcap"
    result = _fly(path, ("vehicle-2", LEASE_S + 3.0))
    assert not result.clean
    (lost,) = result.lost
    assert re.fullmatch(r"vehicle 2 at tick \d+", lost), lost
    clock = read_metadata(path)["uavlink.clock"]
    assert clock["deterministic"] == "false"
    faults = json.loads(clock["faults"])
    assert any(re.fullmatch(r"vehicle 2 lost at tick \d+", f) for f in faults), faults
    assert state_control_payloads(path) != undisturbed
    info = subprocess.run([sys.executable, "-m", "uavlink", "log", "info", str(path)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert info.returncode == 1
    assert re.search(r"^  - not a clean deterministic run: vehicle 2 lost at tick \d+$",
                     info.stdout, re.M), info.stdout[-2000:]  # fmt: skip
    verify = subprocess.run([sys.executable, "-m", "uavlink", "verify", str(path)],
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert verify.returncode == 1 and "exact" not in verify.stdout
    assert re.search(r"^  fault: vehicle 2: \d+ ticks without a state", verify.stderr, re.M)
