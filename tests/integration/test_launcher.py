"""The launcher's process lifecycle: `uavlink run` as a user runs it.

Real launchers, real children, real Zenoh routers: a seed override that reaches only the
processes taking one, children that die at start-up or mid-run, a killed launcher, a
killed router, the exit status, ``--json`` and the process folder. The printed summary is
tested in ``tests/unit/test_run_summary.py``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from process_helpers import children_of

from uavlink.analysis.report import load_run
from uavlink.bus.keys import key
from uavlink.bus.session import ZenohOptions, zenoh_config
from uavlink.engines.batch import run_batch
from uavlink.engines.children import Child
from uavlink.engines.swarm import SwarmError, SwarmHandles, SwarmOptions, run_swarm
from uavlink.log.reader import read_run_metadata
from uavlink.process.ports import free_tcp_port, free_udp_base
from uavlink.scenario import load_scenario

CLI = [sys.executable, "-m", "uavlink.cli"]


# --- processes, seen from outside -------------------------------------------------------


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _wait_for(predicate, timeout_s: float, what: str, poll_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"not within {timeout_s:g} s: {what}")


def _kill_all(pids) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pid, signal.SIGKILL)


def _option(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


# paper-fig3 with --vehicles-per-process 1: the recorder, the guest gateway, 3 vehicles, 3
# agents, the ground station.
LAUNCHER_CHILDREN = 9


def _launcher_children(launcher: subprocess.Popen, count: int) -> dict[int, list[str]]:
    def all_there() -> dict[int, list[str]] | None:
        if launcher.poll() is not None:
            raise AssertionError(f"the launcher exited ({launcher.returncode}) too early")
        kids = children_of(launcher.pid)
        return kids if len(kids) == count else None

    return _wait_for(all_there, 120.0, f"{count} children of the launcher")


@contextlib.contextmanager
def _client(endpoint: str, config: str | None = None) -> Iterator[object]:
    options = ZenohOptions(swarm="t", mode="client", connect=(endpoint,), config_file=config)
    session = zenoh.open(zenoh_config(options))
    try:
        yield session
    finally:
        session.close()


def _guest_config(err: Path) -> str:
    """The client config of the run's guest (watch only), which the launcher prints on
    stderr once its processes are started: its router takes only the run's credentials."""
    found = _wait_for(
        lambda: re.search(r"watch with --zenoh-config (\S+);", err.read_text()), 120.0,
        "the launcher's guest config",
    )  # fmt: skip
    return found.group(1)


def _wait_tick(endpoint: str, swarm: str, tick: int, err: Path, timeout_s: float = 120.0) -> None:
    """Block until the swarm's clock has published ``tick`` (seen on its router, as the
    run's guest)."""
    seen = threading.Event()

    def on_clock(sample) -> None:
        if json.loads(sample.payload.to_bytes())["tick"] >= tick:
            seen.set()

    with _client(endpoint, _guest_config(err)) as session:
        sub = session.declare_subscriber(key(swarm, "clock"), on_clock)
        assert seen.wait(timeout_s), f"tick {tick} not seen"
        sub.undeclare()


def _launch(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, Path, Path]:
    out, err = tmp_path / "stdout", tmp_path / "stderr"
    with out.open("wb") as stdout, err.open("wb") as stderr:
        proc = subprocess.Popen(
            [*CLI, "run", *args, "--quiet", "--json", "--log", str(tmp_path / "run.mcap")],
            stdin=subprocess.DEVNULL,
            stdout=stdout,
            stderr=stderr,
            start_new_session=True,
        )
    return proc, out, err


# --- --seed -----------------------------------------------------------------------------


@pytest.mark.slow
def test_run_with_a_seed_flies_and_matches_the_batch_engine(tmp_path: Path) -> None:
    """`uavlink run paper-fig3 --seed 3` (README): vehicles took `--seed` and exited 2, and
    the launcher waited out its 90 s start timeout. Now: a clean run, seed 3 in the log,
    headings drawn from seed 3 as in the batch engine, the process folder removed."""
    log_path = tmp_path / "seeded.mcap"
    # (a swarm is named after its scenario: other runs' kept folders may share the prefix)
    before = {p.name for p in Path("/tmp").glob("uavlink-*")}
    proc = subprocess.run(
        [
            *CLI,
            "run",
            "paper-fig3",
            "--seed",
            "3",
            "--duration",
            "1",
            "--quiet",
            "--json",
            "--log",
            str(log_path),
        ],
        capture_output=True,
        text=True,
        timeout=80,  # less than the old start timeout: waiting it out fails here
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["exit_status"] == 0
    assert summary["report"]["seed"] == 3
    assert summary["lost"] == [] and summary["problems"] == []
    assert summary["ticks"] == 50
    assert set(summary["processes"].values()) == {0}
    assert summary["process_logs"] is None
    after = {p.name for p in Path("/tmp").glob(f"uavlink-{summary['swarm']}-*")} - before
    assert after == set(), "the process folder of a clean run is removed"
    batch_path = tmp_path / "batch.mcap"
    run_batch(load_scenario("paper-fig3").replace(seed=3, duration_s=1.0), str(batch_path))
    swarm_run, batch_run = load_run(log_path), load_run(batch_path)
    assert np.abs(swarm_run.p[0] - batch_run.p[0]).max() < 1e-6  # same seeded start
    assert np.abs(swarm_run.p[-1] - batch_run.p[-1]).max() < 5.0  # float32 MAVLink only


# --- children that exit -----------------------------------------------------------------


def _fly(tmp_path: Path, duration: float, hook, **options) -> object:
    sc = load_scenario("paper-fig3").replace(duration_s=duration)
    return run_swarm(
        sc,
        tmp_path / "run.mcap",
        SwarmOptions(scenario_ref="paper-fig3", vehicles_per_process=1, **options),  # (one each)
        hook=hook,
    )


@pytest.mark.slow
def test_a_child_that_dies_during_start_up_ends_the_start_at_once(tmp_path: Path) -> None:
    """A child that exits before tick 0 ends the start (not the start timeout, here 10
    minutes): the error names it and its exit, shows its output, keeps the folder."""

    def hook(tick: int, h: SwarmHandles) -> None:
        if tick == -1:  # every child started, the swarm not up yet
            h.children["vehicle-2"].signal(signal.SIGKILL)

    outcome: dict[str, object] = {}

    def fly() -> None:
        try:
            outcome["result"] = _fly(tmp_path, 2.0, hook, start_timeout_s=600.0)
        except BaseException as exc:  # handed to the test thread
            outcome["error"] = exc

    thread = threading.Thread(target=fly)
    thread.start()
    thread.join(timeout=120.0)
    assert not thread.is_alive(), "the launcher waited for a child that had exited"
    error = outcome.get("error")
    assert isinstance(error, SwarmError), outcome
    assert error.exit_status == 1
    message = str(error)
    assert "vehicle-2 exited (-9) during start-up" in message
    folder = Path(message.rsplit("process logs: ", 1)[1].strip())
    assert (folder / "vehicle-2.log").exists() and (folder / "exit-codes.json").exists()
    shutil.rmtree(folder)


@pytest.mark.slow
def test_a_dead_ground_station_ends_the_run_and_is_reported(tmp_path: Path) -> None:
    def hook(tick: int, h: SwarmHandles) -> None:
        if tick == 50:
            h.children["ground"].signal(signal.SIGKILL)

    result = _fly(tmp_path, 30.0, hook)
    assert result.failure is not None and result.failure.startswith("ground exited (-9) at tick")
    assert result.ticks < 1500  # it ended early, not after 30 s of flight
    assert not result.clean
    assert result.process_logs is not None and (result.process_logs / "ground.log").exists()
    assert "ground" in result.tails  # its last output, for the error message
    shutil.rmtree(result.process_logs)


@pytest.mark.slow
def test_a_killed_agent_makes_run_exit_1_and_is_in_the_json_summary(tmp_path: Path) -> None:
    """kill -9 of an agent mid-run: the others fly to the end (docs/swarm.md "Faults"),
    and `uavlink run` reports it and exits 1 (it exited 0 and said nothing). Paced at the
    wall clock (the same run, 8 s long), the kill at tick 100 has 6 s of margin before
    the end (unpaced, about 2 s: a test slow to see the tick could kill a finished agent)."""
    launcher, out, err = _launch(
        tmp_path, "paper-fig3", "--vehicles-per-process", "1", "--duration", "8", "--speed", "1"
    )
    try:
        kids = _launcher_children(launcher, LAUNCHER_CHILDREN)
        (agent,) = [p for p, a in kids.items() if "agent" in a and _option(a, "--sysid") == "2"]
        argv = kids[agent]
        _wait_tick(_option(argv, "--zenoh-connect"), _option(argv, "--swarm"), 100, err)
        os.kill(agent, signal.SIGKILL)
        launcher.wait(timeout=180)
    finally:
        _kill_all([launcher.pid, *children_of(launcher.pid)])
    stderr = err.read_text()
    assert launcher.returncode == 1, stderr
    summary = json.loads(out.read_text())
    assert summary["exit_status"] == 1
    assert summary["ticks"] == 400  # the others flew on to the end
    assert summary["processes"]["agent-2"] == -9
    assert [entry.split(" at ")[0] for entry in summary["lost"]] == ["agent 2"]
    assert "(exit -9)" in summary["lost"][0]
    assert "lost participants: agent 2" in stderr
    assert "--- agent-2 (exit -9), its last output:" in stderr
    folder = Path(summary["process_logs"])
    assert f"process logs kept in {folder}" in stderr
    assert (folder / "agent-2.log").exists()
    shutil.rmtree(folder)


@pytest.mark.slow
def test_a_killed_launcher_takes_its_children_with_it(tmp_path: Path) -> None:
    launcher, _, _ = _launch(
        tmp_path, "paper-fig3", "--vehicles-per-process", "1", "--duration", "120"
    )
    kids: dict[int, list[str]] = {}
    try:
        kids = _launcher_children(launcher, LAUNCHER_CHILDREN)
        os.kill(launcher.pid, signal.SIGKILL)
        launcher.wait(timeout=10)
        _wait_for(
            lambda: not any(_alive(p) for p in kids),
            30.0,
            f"children of the killed launcher to exit: {[p for p in kids if _alive(p)]}",
        )
    finally:
        _kill_all(kids)
        for argv in [a for a in kids.values() if "--swarm" in a][:1]:  # (not the gateway)
            for folder in Path("/tmp").glob(f"uavlink-{_option(argv, '--swarm')}-*"):
                shutil.rmtree(folder, ignore_errors=True)  # nobody left to remove it


@pytest.mark.slow
def test_a_child_whose_launcher_died_before_it_was_watched_stops(tmp_path: Path) -> None:
    """The race PR_SET_PDEATHSIG leaves open: the launcher died between fork and prctl, so
    the child's parent is not the launcher it was told of. It stops by itself."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    log = tmp_path / "router.log"
    with log.open("wb") as stderr:
        proc = subprocess.Popen(
            [*CLI, "router", "--zenoh-listen", endpoint],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=stderr,
            start_new_session=True,
            env=dict(os.environ, UAVLINK_PARENT_PID="1"),  # a launcher that is not its parent
        )
    try:
        assert proc.wait(timeout=60) == 0
    finally:
        _kill_all([proc.pid])
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=5)
    assert "the launcher (pid 1) is gone; stopping" in log.read_text()


@pytest.mark.slow
def test_ctrl_c_stops_the_run_with_130_and_keeps_the_process_logs(tmp_path: Path) -> None:
    launcher, out, err = _launch(
        tmp_path, "paper-fig3", "--vehicles-per-process", "1", "--duration", "120"
    )
    kids: dict[int, list[str]] = {}
    try:
        kids = _launcher_children(launcher, LAUNCHER_CHILDREN)
        argv = next(a for a in kids.values() if "--swarm" in a)  # (not the gateway)
        _wait_tick(_option(argv, "--zenoh-connect"), _option(argv, "--swarm"), 20, err)
        os.kill(launcher.pid, signal.SIGINT)
        assert launcher.wait(timeout=180) == 130
        assert not any(_alive(p) for p in kids)
    finally:
        _kill_all([launcher.pid, *kids])
    stderr = err.read_text()
    assert "interrupted" in stderr
    (line,) = [x for x in stderr.splitlines() if x.startswith("process logs: ")]
    folder = Path(line.split(": ", 1)[1])
    assert (folder / "exit-codes.json").exists()
    shutil.rmtree(folder)
    assert out.read_text() == ""


def _hand_started(args: list[str], log: Path) -> subprocess.Popen:
    """A process started as a user would (no launcher, no lifeline variable)."""
    env = {k: v for k, v in os.environ.items() if k != "UAVLINK_PARENT_PID"}
    with log.open("wb") as stderr:
        return subprocess.Popen(
            [*CLI, *args],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=stderr,
            start_new_session=True,
            env=env,
        )


@pytest.mark.slow
def test_processes_started_by_hand_exit_when_their_router_dies(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    swarm = f"hand-{os.getpid()}-{time.monotonic_ns() % 10**6}"
    zargs = ["--swarm", swarm, "--zenoh-connect", endpoint]
    base = str(free_udp_base([1]))
    router = _hand_started(["router", "--zenoh-listen", endpoint], tmp_path / "router.log")
    procs: dict[str, subprocess.Popen] = {}
    try:
        with _client_when_up(endpoint, router) as session:
            procs["vehicle"] = _hand_started(
                [
                    "vehicle",
                    "--sysid",
                    "1",
                    "--port-base",
                    base,
                    "--scenario",
                    "paper-fig3",
                    "--mode",
                    "OFFBOARD",
                    "--clock",
                    "lockstep",
                    "--quiet",
                    *zargs,
                ],
                tmp_path / "vehicle.log",
            )
            procs["agent"] = _hand_started(
                [
                    "agent",
                    "--sysid",
                    "1",
                    "--port-base",
                    base,
                    "--scenario",
                    "paper-fig3",
                    "--quiet",
                    *zargs,
                ],
                tmp_path / "agent.log",
            )
            procs["recorder"] = _hand_started(
                ["record", "--log", str(tmp_path / "hand.mcap"), "--quiet", *zargs],
                tmp_path / "recorder.log",
            )
            procs["ground"] = _hand_started(
                ["ground", "--scenario", "paper-fig3", "--quiet", *zargs], tmp_path / "ground.log"
            )

            def tokens() -> bool:
                for name, proc in procs.items():
                    assert proc.poll() is None, (name, (tmp_path / f"{name}.log").read_text())
                replies = session.liveliness().get(key(swarm, "alive/**"), timeout=1.0)
                return len([r for r in replies if r.ok is not None]) >= 4

            _wait_for(tokens, 90.0, "vehicle, agent, recorder and ground alive on the router")
        router.kill()  # kill -9: no goodbye to anybody
        router.wait(timeout=10)
        _wait_for(
            lambda: all(p.poll() is not None for p in procs.values()),
            60.0,
            f"the router's clients to exit: {[n for n, p in procs.items() if p.poll() is None]}",
        )
        for name in procs:
            assert "no Zenoh router for" in (tmp_path / f"{name}.log").read_text(), name
        assert procs["recorder"].returncode == 0  # its normal stop: the log closed
        assert read_run_metadata(tmp_path / "hand.mcap")
    finally:
        _kill_all([router.pid, *(p.pid for p in procs.values())])
        for proc in [router, *procs.values()]:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=5)


@contextlib.contextmanager
def _client_when_up(endpoint: str, router: subprocess.Popen) -> Iterator[object]:
    def up():
        assert router.poll() is None, "the router exited"
        try:
            return zenoh.open(
                zenoh_config(ZenohOptions(swarm="t", mode="client", connect=(endpoint,)))
            )
        except zenoh.ZError:
            return None

    session = _wait_for(up, 60.0, "the router to listen", poll_s=0.3)
    try:
        yield session
    finally:
        session.close()


def test_a_child_that_dies_of_its_one_stop_signal_stopped_as_asked(tmp_path: Path) -> None:
    """A child already exiting on its own when the launcher's SIGINT comes has reset its
    handlers (CPython does, while it finalises) and dies of it: -2 with no output (seen in a
    documented `run --realtime` when agent 3 ended with the final tick as the stop came).
    That is the stop the launcher asked for; anything else that is not exit 0 is not."""
    child = Child("version", ["--version"], tmp_path)
    assert child.wait(60) == 0
    assert child.stopped_as_asked()
    cases = [
        (-signal.SIGINT, [signal.SIGINT], True),
        (-signal.SIGINT, [], False),  # a SIGINT from someone else
        (-signal.SIGTERM, [signal.SIGINT, signal.SIGTERM], False),  # did not stop on SIGINT
        (-signal.SIGKILL, [signal.SIGKILL], False),
        (1, [signal.SIGINT], False),
    ]
    for code, sent, expected in cases:
        child.proc.returncode, child.signals_sent = code, sent
        assert child.stopped_as_asked() is expected, (code, sent)
