"""Ground station (``uavlink ground``) as a real process (its in-memory books are in
``tests/unit/test_ground_view.py``).

These tests start a Zenoh router in this process (loopback, a free port,
multicast off), run the station as a subprocess in client mode on a unique swarm, and
drive it by publishing ``clock`` ticks and reading its ``lockstep/ground/0`` reports, so
every step happens at a known tick.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
from ground_helpers import LINE_AT_S, PERIOD_S, REPO, short_fig3_text

from uavlink.bus.messages import (
    Clock,
    FormationCommand,
    GroundEvent,
    LockstepDone,
    Obstacles,
    State,
    Status,
    decode,
    encode,
)
from uavlink.bus.session import attachment_sim_time_ns, sim_time_attachment
from uavlink.process.ports import free_tcp_port
from uavlink.scenario import load_scenario

zenoh = pytest.importorskip("zenoh")

LEAD_S = 1.0


# -- in memory ---------------------------------------------------------------------------
# -- real processes ------------------------------------------------------------------------


def _config(mode: str, *, listen: str | None = None, connect: str | None = None) -> Any:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    config.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return config


class Bus:
    """The test's side: a router session that records what the station publishes."""

    def __init__(self, swarm: str) -> None:
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.swarm = swarm
        self.session = zenoh.open(_config("router", listen=self.endpoint))
        self.cond = threading.Condition()
        self.commands: list[FormationCommand] = []
        self.events: list[GroundEvent] = []
        self.done: list[int] = []
        self.unstamped = 0
        self._entities = [
            self.session.declare_subscriber(
                self.key("ground/formation"), self._record(FormationCommand, self.commands)
            ),
            self.session.declare_subscriber(
                self.key("ground/event"), self._record(GroundEvent, self.events)
            ),
            self.session.declare_subscriber(self.key("lockstep/ground/0"), self._on_done),
        ]
        self._clock = self.session.declare_publisher(self.key("clock"))
        self.tick = -1

    def key(self, kind: str) -> str:
        return f"uavlink/{self.swarm}/{kind}"

    def _stamped(self, sample: Any) -> None:
        if attachment_sim_time_ns(sample) is None:
            self.unstamped += 1

    def _record(self, payload_type: type[Any], into: list[Any]) -> Callable[[Any], None]:
        def callback(sample: Any) -> None:
            self._stamped(sample)
            with self.cond:
                into.append(decode(sample.payload.to_bytes(), payload_type))
                self.cond.notify_all()

        return callback

    def _on_done(self, sample: Any) -> None:
        self._stamped(sample)
        done = decode(sample.payload.to_bytes(), LockstepDone)
        with self.cond:
            self.done.append(done.tick)
            self.cond.notify_all()

    def wait(self, predicate: Callable[[], Any], timeout: float = 5.0) -> Any:
        with self.cond:
            return self.cond.wait_for(predicate, timeout=timeout)

    def put(self, kind: str, payload: bytes | msgspec.Struct, t: float = 0.0) -> None:
        data = payload if isinstance(payload, bytes) else encode(payload)
        self.session.put(self.key(kind), data, attachment=sim_time_attachment(t))

    def step(self, *, final: bool = False) -> None:
        """Publish the next tick and wait for the station's done report of it."""
        k = self.tick + 1
        self._clock.put(
            encode(Clock(tick=k, t=k * PERIOD_S, final=final)),
            attachment=sim_time_attachment(k * PERIOD_S),
        )
        assert self.wait(lambda: k in self.done), f"no lockstep/ground/0 done for tick {k}"
        self.tick = k

    def advance_to(self, k: int) -> None:
        while self.tick < k:
            self.step()

    def query(self, kind: str, payload_type: type[Any]) -> list[Any]:
        replies = self.session.get(
            self.key(kind), timeout=3.0, consolidation=zenoh.ConsolidationMode.NONE
        )
        out = []
        for reply in replies:
            assert reply.ok is not None
            assert attachment_sim_time_ns(reply.ok) is not None
            out.append(decode(reply.ok.payload.to_bytes(), payload_type))
        return out

    def alive(self, role: str, ident: int) -> bool:
        return any(
            r.ok is not None
            for r in self.session.liveliness().get(self.key(f"alive/{role}/{ident}"), timeout=1.0)
        )

    def events_of(self, kind: str, sysid: int | None = None) -> list[GroundEvent]:
        with self.cond:
            return [
                e for e in self.events if e.kind == kind and (sysid is None or e.sysid == sysid)
            ]

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        self.session.close()


def _uavlink(bus: Bus, *args: str, **popen: Any) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "uavlink.cli", "ground", *args]
    argv += ["--swarm", bus.swarm, "--zenoh-mode", "client", "--zenoh-connect", bus.endpoint]
    return subprocess.Popen(argv, cwd=REPO, text=True, start_new_session=True, **popen)


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5.0)


class Station:
    def __init__(self, proc: subprocess.Popen[str], stderr_path: Path) -> None:
        self.proc = proc
        self.stderr_path = stderr_path

    def stderr(self) -> str:
        return self.stderr_path.read_text()


@pytest.fixture(scope="module")
def bus() -> Iterator[Bus]:
    bus = Bus(f"gs-{uuid.uuid4().hex[:10]}")
    yield bus
    bus.close()


@pytest.fixture(scope="module")
def scenario_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ground") / "short.toml"
    path.write_text(short_fig3_text())
    load_scenario(path)  # valid
    return path


@pytest.fixture(scope="module")
def station(
    bus: Bus, scenario_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Station]:
    err = tmp_path_factory.mktemp("station") / "stderr.txt"
    with err.open("w") as err_file:
        proc = _uavlink(
            bus,
            "--scenario",
            str(scenario_path),
            "--lead",
            str(LEAD_S),
            "--quiet",
            stdout=subprocess.DEVNULL,
            stderr=err_file,
        )
    station = Station(proc, err)
    try:
        deadline = time.monotonic() + 15.0
        while not bus.alive("ground", 0):
            assert proc.poll() is None, f"station exited early:\n{station.stderr()}"
            assert time.monotonic() < deadline, (
                f"station never declared alive/ground/0:\n{station.stderr()}"
            )
            time.sleep(0.1)
        yield station
    finally:
        _stop(proc)
        print("station stderr:\n" + station.stderr())


def test_command_1_and_obstacles_by_query_before_tick_0(bus: Bus, station: Station) -> None:
    assert bus.tick == -1
    commands = bus.query("ground/formation", FormationCommand)
    assert [(c.id, c.name, c.t_start) for c in commands] == [(1, "triangle", 0.0)]
    (obstacles,) = bus.query("obstacles", Obstacles)
    assert [(s.c, s.r) for s in obstacles.spheres] == [([9000.0, 900.0, 3000.0], 80.0)]


def test_scheduled_command_published_lead_ahead(bus: Bus, station: Station) -> None:
    due_tick = round((LINE_AT_S - LEAD_S) / PERIOD_S)
    bus.advance_to(due_tick - 1)
    time.sleep(0.1)
    assert [c.id for c in bus.commands if c.id == 2] == []
    bus.step()
    assert bus.tick == due_tick
    assert bus.wait(lambda: any(c.id == 2 for c in bus.commands)), (
        "command 2 not published at t_start - lead"
    )
    line = next(c for c in bus.commands if c.id == 2)
    assert (line.name, line.t_start) == ("line", LINE_AT_S)
    assert [c.id for c in bus.query("ground/formation", FormationCommand)] == [1, 2]
    assert bus.wait(
        lambda: any(e.detail.startswith("formation 2 line") for e in bus.events_of("command"))
    )
    assert bus.unstamped == 0


def test_status_ack_events(bus: Bus, station: Station) -> None:
    bus.put(
        "vehicle/1/status",
        Status(sysid=1, seq=0, t=bus.tick * PERIOD_S, formation_id=1, mode="OFFBOARD"),
    )
    assert bus.wait(lambda: bus.events_of("ack", 1))
    bus.put(
        "vehicle/1/status",
        Status(sysid=1, seq=1, t=bus.tick * PERIOD_S, formation_id=1, mode="OFFBOARD"),
    )
    bus.put(
        "vehicle/1/status",
        Status(sysid=1, seq=2, t=bus.tick * PERIOD_S, formation_id=2, mode="OFFBOARD"),
    )
    assert bus.wait(lambda: len(bus.events_of("ack", 1)) >= 2)
    bus.step()
    assert [e.detail for e in bus.events_of("ack", 1)] == [
        "formation 1 triangle",
        "formation 2 line",
    ]


def test_garbage_payloads_are_survived(bus: Bus, station: Station) -> None:
    bad_state = json.dumps(
        {"sysid": 2, "seq": 0, "t": 1.0, "p": [1.0, 2.0], "v": [0, 0, 0]}
    ).encode()
    for kind, payload in (
        ("vehicle/2/status", b"not json"),
        ("vehicle/2/status", b'{"sysid": "two", "seq": 0}'),
        (
            "vehicle/2/status",
            encode(Status(sysid=3, seq=0, t=0.0, formation_id=7, mode="X")),
        ),  # sysid mismatch
        ("vehicle/2/state", b"\xff\xfe"),
        ("vehicle/2/state", bad_state),
        ("vehicle/2/state", b"[]"),
        ("vehicle/2/link", b'{"sysid": 2, "neighbours": 5}'),
        ("ground/formation", b'{"id": "x"}'),
        ("ground/formation", b"{}"),
    ):
        bus.put(kind, payload)
    bus.step()
    bus.step()
    assert station.proc.poll() is None, station.stderr()
    assert [c.id for c in bus.query("ground/formation", FormationCommand)] == [1, 2]
    assert bus.events_of("ack", 3) == []  # the mismatched status was not taken
    bus.put("vehicle/2/status", Status(sysid=2, seq=0, t=0.0, formation_id=2, mode="OFFBOARD"))
    assert bus.wait(lambda: bus.events_of("ack", 2))
    assert "Traceback" not in station.stderr()
    assert "ignoring a bad payload on status" in station.stderr()


def test_hostile_input_is_refused_and_counted(bus: Bus, station: Station) -> None:
    """Forged ticks, duplicate and unknown states, malformed formations: refused, counted
    (reported at the final tick, see test_final_tick_stops_the_station), never obeyed."""
    hostile = zenoh.open(_config("client", connect=bus.endpoint))
    try:
        t = bus.tick * PERIOD_S
        next_tick = bus.tick + 1
        for payload in (
            encode(Clock(tick=10**6, t=10**6 * PERIOD_S, final=True)),  # a forged jump
            encode(Clock(tick=next_tick, t=99.0)),  # the next tick at the wrong time
            b'{"tick": 1e400, "t": 0}',
            b"[" * 9000 + b"]" * 9000,  # nested JSON
        ):
            hostile.put(bus.key("clock"), payload)
        state = State(sysid=1, seq=500, t=t, p=[1.0, 2.0, 3.0], v=[0.0, 0.0, 0.0])
        offsets = {str(i): [0.0, 0.0, 0.0] for i in (1, 2, 99)}
        for kind, payload in (
            ("vehicle/1/state", encode(state)),
            ("vehicle/1/state", encode(state)),  # a duplicate seq
            ("vehicle/1/state", encode(State(sysid=1, seq=499, t=t, p=[0.0] * 3, v=[0.0] * 3))),
            ("vehicle/1/state", b'{"sysid":1,"seq":501,"t":0,"p":[1e308,0,0],"v":[0,0,0]}'),
            ("vehicle/100000/state", encode(State(sysid=100000, seq=0, t=t, p=[0.0] * 3, v=[0.0] * 3))),
            ("vehicle/0/state", b'{"sysid":0,"seq":0,"t":0,"p":[0,0,0],"v":[0,0,0]}'),
            ("vehicle/9/status", encode(Status(sysid=9, seq=0, t=t, formation_id=2, mode="X"))),
            ("ground/formation", b'{"id":50,"name":"x","t_start":-5,"offsets":{"x":[1,2,3]},"offsets_frame":{},"p0":[0,0,0],"v0":[0,0,0]}'),
            ("ground/formation", encode(FormationCommand(id=51, name="odd", t_start=t, offsets=offsets, offsets_frame=offsets, p0=[0.0] * 3, v0=[0.0] * 3))),
            ("ground/formation", b"[" * 9000 + b"]" * 9000),
        ):  # fmt: skip
            hostile.put(bus.key(kind), payload, attachment=sim_time_attachment(t))  # (stamped)
        token = hostile.liveliness().declare_token(bus.key("alive/agent/100000"))
        bus.step()  # the station follows the real clock, not the forged one
        bus.step()
        token.undeclare()
    finally:
        hostile.close()
    assert station.proc.poll() is None, station.stderr()
    assert "Traceback" not in station.stderr()
    held = [c.id for c in bus.query("ground/formation", FormationCommand)]
    assert 50 not in held and 51 not in held
    assert bus.events_of("joined", 100000) == []


def test_vanished_tokens_are_lost_events(bus: Bus, station: Station) -> None:
    agent_side = zenoh.open(_config("client", connect=bus.endpoint))
    try:
        token = agent_side.liveliness().declare_token(bus.key("alive/agent/2"))
        tokens = [agent_side.liveliness().declare_token(bus.key("alive/vehicle/3"))]
        assert bus.wait(lambda: bus.events_of("joined", 2) and bus.events_of("joined", 3))
        token.undeclare()
        assert bus.wait(lambda: bus.events_of("lost", 2)), "no lost event for agent 2"
        assert bus.events_of("lost", 3) == [] and tokens
    finally:
        agent_side.close()  # the vehicle's process dies: its token goes with the session
    assert bus.wait(lambda: bus.events_of("lost", 3)), "no lost event for vehicle 3"
    assert [e.detail for e in bus.events_of("lost", 2)] == ["agent lost"]
    assert [e.detail for e in bus.events_of("lost", 3)] == ["vehicle lost"]
    bus.step()
    assert "lost UAV 2: agent lost" in station.stderr()


class _Ticker(threading.Thread):
    """Keeps the lockstep clock going (every 20 ms) while a one-shot process runs."""

    def __init__(self, bus: Bus) -> None:
        super().__init__(daemon=True)
        self.bus = bus
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.wait(0.02):
            self.bus.step()


def test_one_shot_formation_is_adopted(bus: Bus, station: Station) -> None:
    t_before = bus.tick * PERIOD_S
    ticker = _Ticker(bus)
    ticker.start()
    try:
        out = subprocess.run(
            [sys.executable, "-m", "uavlink.cli", "ground", "formation", "triangle", "--scenario", str(station_scenario(station)),
             "--swarm", bus.swarm, "--zenoh-mode", "client", "--zenoh-connect", bus.endpoint, "--in", "1.5"],
            cwd=REPO, capture_output=True, text=True, timeout=30,
        )  # fmt: skip
    finally:
        ticker.stop.set()
        ticker.join()
    assert out.returncode == 0, out.stderr
    assert "formation 3 triangle" in out.stdout
    assert bus.wait(lambda: any(c.id == 3 for c in bus.commands))
    command = next(c for c in bus.commands if c.id == 3)
    t_after = bus.tick * PERIOD_S
    assert command.name == "triangle"
    assert t_before + 1.5 <= command.t_start <= t_after + 1.5
    sc = load_scenario(station_scenario(station))
    assert command.p0 == pytest.approx(sc.reference(command.t_start)[0].tolist())
    assert [c.id for c in bus.query("ground/formation", FormationCommand)] == [1, 2, 3]
    assert any(e.detail.startswith("formation 3 triangle") for e in bus.events_of("command"))
    assert station.proc.poll() is None


def station_scenario(station: Station) -> Path:
    argv = station.proc.args
    assert isinstance(argv, list)
    return Path(argv[argv.index("--scenario") + 1])


def test_final_tick_stops_the_station(bus: Bus, station: Station) -> None:
    bus.step(final=True)
    assert station.proc.wait(10.0) == 0, station.stderr()
    assert "Traceback" not in station.stderr()
    assert bus.unstamped == 0
    # What the station refused is reported: a bad_input event (and its line on stderr).
    assert bus.wait(lambda: bus.events_of("bad_input"))
    (event,) = bus.events_of("bad_input")
    counts = dict(part.rsplit(" ", 1) for part in event.detail.removeprefix("ignored ").split(", "))
    assert int(counts["clock"]) >= 4 and int(counts["ground/formation"]) >= 3, counts
    # Without its monitor the station takes no states or links, so refuses none of the
    # bad ones sent (test_the_monitor_takes_states_and_refuses_bad_ones: with it).
    assert "state" not in counts and "link" not in counts, counts
    assert int(counts["status"]) >= 1, counts
    assert "bad_input: ignored clock" in station.stderr()


def test_bad_input_exits_2_with_one_line(bus: Bus, scenario_path: Path) -> None:
    cases = [
        ["formation", "diamond", "--scenario", str(scenario_path)],  # unknown formation
        ["--lead", "-1", "--scenario", str(scenario_path)],
        ["--scenario", "no-such-scenario"],
        [],  # no --scenario
        [
            "formation",
            "line",
            "--scenario",
            str(scenario_path),
            "--timeout",
            "0.5",
        ],  # no clock on this swarm
        ["formation", "line", "--scenario", str(scenario_path), "--in", "nan"],
    ]
    procs = [_uavlink(bus, *case, stdout=subprocess.PIPE, stderr=subprocess.PIPE) for case in cases]
    try:
        results = [proc.communicate(timeout=30) for proc in procs]
    finally:
        for proc in procs:
            _stop(proc)
    for case, proc, (stdout, stderr) in zip(cases, procs, results, strict=True):
        lines = stderr.strip().splitlines()
        assert proc.returncode == 2, (case, stderr)
        assert len(lines) == 1 and lines[0].startswith("uavlink ground: error: "), (case, stderr)
        assert stdout == ""
    assert "'diamond'" in results[0][1]
    assert "no clock tick" in results[4][1]
    swarm = f"other-{uuid.uuid4().hex[:6]}"
    bad_swarm = subprocess.run(
        [sys.executable, "-m", "uavlink.cli", "ground", "--scenario", str(scenario_path), "--swarm", swarm + "/*"],
        cwd=REPO, capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert bad_swarm.returncode == 2 and len(bad_swarm.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("monitor", [True, False])
def test_the_monitor_takes_states_and_refuses_bad_ones(
    bus: Bus, scenario_path: Path, monitor: bool
) -> None:
    """States and links reach the station only for its live monitor, and are checked there:
    a station of its own swarm on the module's router, in this process. Each round puts two
    bad states, a good one, a bad link (a record of an agent process's records), a records
    sample cut short and then a status the round names; a round is over when the station
    has taken its status (so the puts before it have come, if subscribed)."""
    from ground.station import GroundStation, StationConfig
    from uavlink.bus import records
    from uavlink.bus.session import ZenohOptions, close_session, open_session

    swarm = f"gsm-{uuid.uuid4().hex[:10]}"
    options = ZenohOptions(swarm, connect=(bus.endpoint,))
    config = StationConfig(load_scenario(scenario_path), options, monitor=monitor)
    key = f"uavlink/{swarm}/vehicle/1"
    session = open_session(options)
    try:
        station = GroundStation(session, config)
        deadline = time.monotonic() + 30.0
        for n in range(1, 51):  # (rounds until the station's subscriptions are all in place)
            for kind, payload in (
                ("state", b"\xff\xfe"),
                ("state", b'{"sysid":1,"seq":%d,"t":0,"p":[1e308,0,0],"v":[0,0,0]}' % (2 * n)),
                ("state", encode(State(sysid=1, seq=2 * n + 1, t=0.5, p=[1.0, 2.0, 3.0], v=[4.0, 0, 0]))),
                ("records", records.pack([(1, records.LINK, 0, b'{"sysid": 1, "neighbours": 5}')])),
                ("records", records.pack([(1, records.LINK, 0, b"{}")])[:-1]),
                ("status", encode(Status(sysid=1, seq=n, t=0.5, formation_id=1, mode="OFFBOARD", errors=[f"round {n}"]))),
            ):  # fmt: skip
                where = f"uavlink/{swarm}/records/agent/1" if kind == "records" else f"{key}/{kind}"
                bus.session.put(where, payload)
            while station.view.vehicle(1).errors != [f"round {n}"]:
                assert time.monotonic() < deadline, "the station never took the round's status"
                time.sleep(0.02)
            with station.lock:
                taken = station.view.vehicle(1).p
                refused = dict(station.view.bad_payloads)
            if (taken is not None and refused.get("link", 0) >= 2) if monitor else n >= 3:
                break
        if monitor:
            assert taken == (1.0, 2.0, 3.0)
            assert set(refused) == {"state", "link"} and refused["state"] >= 2, refused
            assert refused["link"] >= 2, refused  # the bad link record and the cut sample
        else:  # three rounds came, and nothing of them but the statuses was taken
            assert taken is None and refused == {}, refused
        station.close()
    finally:
        close_session(session)
