"""A whole uavlink swarm for a test, held by its lockstep clock between steps the test
asks for (docs/testing.md).

:class:`Swarm` runs the swarm engine's launcher (``uavlink run``'s: a Zenoh router, the
lockstep clock, vehicle, agent, ground-station and recorder processes on loopback) in a
thread of the test's process, with the clock held: nothing flies until :meth:`Swarm.advance`
releases some ticks; then every participant flies them and reports the last, and the
swarm waits again. Where it is held changes no result (participants wait for ticks by
their number), so a test that advances 10 s at a time logs what one ``uavlink run`` of the
same scenario and seed logs.
"""

from __future__ import annotations

import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavlink.bus.session import ZenohOptions
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, SwarmResult, run_swarm
from uavlink.errors import UserError
from uavlink.process.ports import free_udp_base
from uavlink.scenario import Scenario, load_scenario

__all__ = ["Swarm", "SwarmError", "SwarmVehicle"]

_ROLES = ("vehicle", "agent")


class SwarmError(RuntimeError):
    """The swarm did not start, ended while the test drove it, or was used wrongly after
    it stopped; the launcher's reason (and its children's last output) is in the message."""


@dataclass(frozen=True)
class SwarmVehicle:
    """One vehicle of a running swarm, as a MAVLink client reaches it.

    ``connection`` is a pymavlink address (``udpin:127.0.0.1:PORT``) where the vehicle
    pushes every frame it sends (as PX4's SITL pushes to 14540+i): a client hears it
    without sending first, and its replies reach the vehicle's own port.
    ``udpout_connection`` is that port, for a client that must speak first. A vehicle of a
    held swarm sends nothing (it sends on ticks): advance the swarm, and it streams to
    you meanwhile (on ``udpout_connection``, send it a HEARTBEAT first; it forgets a
    client silent for 10 wall seconds)."""

    sysid: int
    port: int
    # the swarm's MAVLink 2 signing key, if it has one: uavlink.testing.connect signs with it
    signing_key: bytes | None = field(default=None, repr=False)
    push_port: int = 0  # where the vehicle pushes every frame (connection)

    @property
    def connection(self) -> str:
        return f"udpin:127.0.0.1:{self.push_port}"

    @property
    def udpout_connection(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    @property
    def mavsdk_address(self) -> str:
        """For MAVSDK's ``add_any_connection``: it sends first (heartbeats), as pymavlink's
        ``udpout``; discovery needs the swarm to advance meanwhile."""
        return f"udpout://127.0.0.1:{self.port}"


class Swarm:
    """A swarm engine run held by its clock (docs/testing.md). Use :meth:`start` (or the
    ``uavlink_swarm`` fixture), then :meth:`advance`, :meth:`formation`, :meth:`kill`;
    :meth:`stop`, then :attr:`log` and :meth:`report`. ``vehicles_per_process``: 1 by
    default, a process per vehicle and per agent, so that :meth:`kill` takes out one; None
    for ``uavlink run``'s automatic packing (faster, docs/swarm.md "Packing")."""

    def __init__(
        self,
        scenario: str | Path,
        *,
        seed: int | None = None,
        vehicles_per_process: int | None = 1,
        external_agents: Sequence[int] = (),
        log: str | Path | None = None,
        start_timeout_s: float = 120.0,
        signing_key: bytes | str | None = None,
        gcs: Sequence[str] = (),
    ) -> None:
        self.scenario_ref = str(scenario)
        key = bytes.fromhex(signing_key) if isinstance(signing_key, str) else signing_key
        if key is not None and len(key) != 32:
            raise SwarmError("signing_key: 32 bytes (64 hex digits)")
        self.signing_key = key  # every vehicle, agent and the GCS bridge sign with it
        self.gcs = tuple(gcs)  # the ground station's GCS bridge sends to these (docs/bridge.md)
        try:
            loaded = load_scenario(self.scenario_ref)
            if seed is not None:
                loaded = loaded.replace(seed=seed)
        except UserError as exc:
            raise SwarmError(str(exc)) from None
        self.scenario: Scenario = loaded
        self.seed = seed
        self.vehicles_per_process = vehicles_per_process
        self.external_agents = tuple(int(i) for i in external_agents)
        unknown = [i for i in self.external_agents if i not in loaded.vehicle_ids]
        if unknown:
            raise SwarmError(f"external_agents: {unknown[0]} is not a vehicle of {loaded.name}")
        self._own_dir: Path | None = None  # without ``log``: a directory of its own for it
        if log is None:
            self._own_dir = Path(tempfile.mkdtemp(prefix="uavlink-swarm-"))
            log = self._own_dir / f"{loaded.name}.mcap"
        self.log = Path(log)
        self.start_timeout_s = start_timeout_s
        self._handles: SwarmHandles | None = None
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._result: SwarmResult | None = None
        self._error: BaseException | None = None
        self._next_tick = 0  # the next tick the clock will publish
        self._report: dict[str, Any] | None = None
        self._killed: set[str] = set()  # the children kill() killed
        # vehicle i pushes every frame to 127.0.0.1:_out_base + i (SwarmVehicle.connection)
        self._out_base = free_udp_base(loaded.vehicle_ids)

    # -- state --------------------------------------------------------------------------
    @property
    def name(self) -> str:
        """The swarm's name: every Zenoh key of it is under ``uavlink/<name>/``."""
        return self._live().swarm

    @property
    def zenoh_endpoint(self) -> str:
        """Its router's endpoint (``tcp/127.0.0.1:PORT``), for a Zenoh client of your own."""
        return self._live().zenoh_endpoint

    def zenoh_config(self, role: str = "guest") -> Path:
        """A Zenoh client config (JSON5) that joins its router as ``role``: ``"guest"``
        watches, ``"operator"`` may also command formations (docs/security.md). Pass it as
        ``--zenoh-config``, or to ``zenoh.Config.from_file``."""
        handles = self._live()
        if role not in ("guest", "operator"):
            raise ValueError(f"role must be 'guest' or 'operator', got {role!r}")
        endpoint = handles.zenoh_endpoint
        if role == "guest" and handles.guest_endpoint is not None:
            endpoint = handles.guest_endpoint  # (docs/security.md "Denials are counted")
        return handles.access.client_config(role, endpoint)

    @property
    def t(self) -> float:
        """Simulation time (s): the vehicles have flown up to here."""
        return self._next_tick * self.scenario.period_ms / 1000.0

    @property
    def lost(self) -> list[str]:
        """Participants the clock lost so far (``"agent 2"``)."""
        handles = self._live()
        return [] if handles.clock is None else list(handles.clock.stats.summary().lost)

    @property
    def result(self) -> SwarmResult | None:
        """The launcher's result, once stopped."""
        return self._result

    def vehicle(self, sysid: int) -> SwarmVehicle:
        if sysid not in self.scenario.vehicle_ids:
            raise KeyError(f"vehicle {sysid}: the scenario has {list(self.scenario.vehicle_ids)}")
        port = self._live().port_base + sysid
        return SwarmVehicle(sysid, port, self.signing_key, self._out_base + sysid)

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> Swarm:
        """Start every process and return once all are up, held at t = 0."""
        if self._thread is not None:
            raise SwarmError("this swarm was started already")
        self._thread = threading.Thread(target=self._run, name="uavlink-swarm", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + self.start_timeout_s
        while not self._ready.is_set():
            if not self._thread.is_alive():
                self._thread.join()
                raise SwarmError(f"the swarm did not start: {self._why()}")
            if time.monotonic() > deadline:
                self.stop()
                raise SwarmError(f"the swarm did not start within {self.start_timeout_s} s")
            self._ready.wait(0.1)
        clock = self._live().clock
        assert clock is not None
        if clock.wait_held(max(1.0, deadline - time.monotonic())) != 0:
            why = self._why() if not self._thread.is_alive() else "not held at t = 0 in time"
            self.stop()
            raise SwarmError(f"the swarm did not start: {why}")
        return self

    def _run(self) -> None:
        def hook(tick: int, handles: SwarmHandles) -> None:
            if tick == -1:
                self._handles = handles
                self._ready.set()

        options = SwarmOptions(
            scenario_ref=self.scenario_ref,
            seed=self.seed,
            vehicles_per_process=self.vehicles_per_process,
            hold=True,
            external_agents=self.external_agents,
            signing_key=self.signing_key,
            gcs=self.gcs,
            out_base=self._out_base,
        )
        try:
            self._result = run_swarm(self.scenario, self.log, options, hook=hook)
        except BaseException as exc:  # reported by start/advance/stop in the test's thread
            self._error = exc

    def _why(self) -> str:
        if self._error is not None:
            return str(self._error)
        result = self._result
        if result is None:
            return "the launcher ended without a result"
        parts = [result.failure] if result.failure else []
        parts += [f"lost {', '.join(result.lost)}"] if result.lost else []
        parts += [
            f"{name} exited {code}:\n{result.tails.get(name, '')}"
            for name, code in result.failed.items()
        ]
        return "; ".join(p for p in parts if p) or "it ended"

    def _live(self) -> SwarmHandles:
        if self._handles is None:
            raise SwarmError("the swarm is not started")
        return self._handles

    def advance(self, seconds: float, *, timeout_s: float | None = None) -> float:
        """Fly ``seconds`` of simulation time in lockstep (whole control periods), then hold;
        the new :attr:`t`. Up to the scenario's end: the swarm then ends by itself (as a run
        does) and :meth:`stop` collects it. ``timeout_s`` (wall) defaults to 60 s + 10 × seconds."""
        handles = self._live()
        clock = handles.clock
        assert clock is not None
        assert self._thread is not None
        period = self.scenario.period_ms / 1000.0
        ticks = round(seconds / period)
        if ticks < 1:
            raise ValueError(f"advance({seconds}): at least one control period ({period:g} s)")
        final = self.scenario.ticks
        if self._next_tick > final:
            raise SwarmError(f"the swarm is at its end, t = {self.t:g} s")
        last = self._next_tick + ticks - 1
        if last > final:
            raise ValueError(
                f"advance({seconds}): the scenario ends at t = {self.scenario.duration_s:g} s"
                f" (now t = {self.t:g} s)"
            )
        wall = 60.0 + 10.0 * seconds if timeout_s is None else timeout_s
        clock.release(last)
        if last == final:  # the final tick: the run ends, as `uavlink run` ends
            self._thread.join(wall)
            if self._thread.is_alive():
                raise SwarmError(f"the swarm did not finish within {wall:g} s")
            self._next_tick = final + 1
            return self.t
        held = clock.wait_held(wall)
        if held != last + 1:
            if not self._thread.is_alive():
                raise SwarmError(f"the swarm ended at t ≈ {self.t:g} s: {self._why()}")
            raise SwarmError(
                f"the swarm did not fly to t = {(last + 1) * period:g} s within {wall:g} s"
            )
        self._next_tick = held
        return self.t

    def formation(self, name: str, *, in_s: float = 2.0) -> dict[str, Any]:
        """Command formation ``name`` through the ground station, starting ``in_s`` seconds
        of simulation time from now (the station's usual lead); the adopted command."""
        import json

        from uavlink.operator.formation import FormationRequest, send_formation

        handles = self._live()
        lines: list[str] = []
        request = FormationRequest(
            scenario=self.scenario,
            zenoh=ZenohOptions(
                swarm=handles.swarm,
                connect=(handles.zenoh_endpoint,),
                credentials=handles.access.credentials["operator"],
            ),
            name=name,
            in_s=in_s,
            now_s=self.t,
            timeout_s=10.0,
            as_json=True,
        )
        try:
            send_formation(request, out=lines.append)
        except UserError as exc:
            raise SwarmError(f"formation {name!r}: {exc}") from None
        adopted: dict[str, Any] = json.loads(lines[-1])["command"]
        return adopted

    def set_link(
        self, i: int, j: int, *, delay_s: float, loss: float = 0.0, directed: bool = False
    ) -> None:
        """From now on, the link between vehicles ``i`` and ``j`` has the constant delay
        ``delay_s`` (0-10 s) and the loss probability ``loss`` (0 to below 1) in place of
        the scenario's: what agent ``i`` receives from ``j``, and (unless ``directed``)
        agent ``j`` from ``i``. Each agent applies it from the next tick and says so; a
        refused change (not neighbours, a bad value, a dead agent) raises
        :class:`SwarmError`. The log's ``link`` channel shows the delays and losses flown."""
        from uavlink.bus.keys import vehicle_key
        from uavlink.bus.messages import LinkChange, decode, encode

        handles = self._live()
        for receiver, sender in [(i, j)] if directed else [(i, j), (j, i)]:
            change = LinkChange(sender=sender, delay_s=float(delay_s), loss=float(loss))
            replies = list(
                handles.session.get(
                    vehicle_key(handles.swarm, receiver, "link/set"),
                    payload=encode(change),
                    timeout=10.0,
                )
            )
            if not replies:
                raise SwarmError(f"set_link: agent {receiver} did not answer")
            reply = replies[0]
            if reply.ok is None:
                raise SwarmError(
                    f"set_link: agent {receiver} refused: {reply.err.payload.to_bytes().decode()}"
                )
            applied = decode(reply.ok.payload.to_bytes(), LinkChange)
            if applied.from_tick != self._next_tick:
                raise SwarmError(
                    f"set_link: agent {receiver} applies it from tick {applied.from_tick},"
                    f" the swarm is at tick {self._next_tick}"
                )

    def kill(self, role: str, sysid: int) -> None:
        """SIGKILL the process of ``role`` (``"vehicle"`` or ``"agent"``) ``sysid`` — with
        ``vehicles_per_process`` above 1, the vehicles or agents it shares a process with
        go too. The others fly on: a vehicle without its agent falls back to CRUISE."""
        if role not in _ROLES:
            raise ValueError(f"role {role!r}: one of {', '.join(_ROLES)}")
        from uavlink.engines.swarm import roles_of

        children = self._live().children
        child = next((c for c in children.values() if (role, sysid) in roles_of(c)), None)
        if child is None:
            raise KeyError(f"no {role} {sysid} in this swarm")
        child.signal(signal.SIGKILL)
        child.proc.wait(10.0)
        self._killed.add(child.name)

    def stop(self) -> SwarmResult | None:
        """End the run now (or collect a run that ended), stop every process, close the
        log; the launcher's result. Safe to call twice. The launcher keeps its processes'
        output after a fault (the result's ``process_logs``); when the only processes that
        failed are those :meth:`kill` killed and the run flew to its end, that is removed
        (nothing there but what the test did)."""
        thread = self._thread
        if thread is None:
            return None
        handles = self._handles
        if thread.is_alive() and handles is not None and handles.clock is not None:
            handles.clock.stop()
        thread.join(300.0)
        if thread.is_alive():
            raise SwarmError("the swarm did not stop within 300 s")
        result = self._result
        if (
            result is not None
            and result.process_logs is not None
            and result.failure is None
            and set(result.failed) <= self._killed
        ):
            shutil.rmtree(result.process_logs, ignore_errors=True)
            result.process_logs = None
        return result

    def report(self) -> dict[str, Any]:
        """The run's report (docs/reference/report-json.md), computed from its log; after
        :meth:`stop`."""
        if self._thread is None or self._thread.is_alive():
            raise SwarmError("report() reads the finished log: stop() the swarm first")
        if self._report is None:
            from uavlink.analysis.report import compute_report, load_run

            self._report = compute_report(load_run(self.log))
        return self._report

    def close(self) -> None:
        """:meth:`stop`, and remove the log if the swarm made its own directory for it
        (no ``log`` given: the log stays readable after :meth:`stop` until this)."""
        self.stop()
        if self._own_dir is not None:
            shutil.rmtree(self._own_dir, ignore_errors=True)
            self._own_dir = None

    def __enter__(self) -> Swarm:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: Any) -> None:
        self.stop()
