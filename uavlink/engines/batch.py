"""The batch engine: a whole scenario in one process, all vehicles and links at once.

Per control tick ``k`` (``t_k = k Δt``): every vehicle publishes its state sample; each
receiver picks its delayed neighbour samples (:mod:`uavlink.core.delay`, over all links at
once); then one compiled loop over vehicles (:mod:`uavlink.engines.compiled`) runs the
control law (:mod:`uavlink.core.law`) for ``u``, Eqs. 8–10 (:mod:`uavlink.core.inversion`)
for the held inputs and RK4 (:mod:`uavlink.core.model`) to ``t_{k+1}``: the per-vehicle
functions the formation agent and the SITL vehicle run interpreted. With a
:class:`LogWriter` it writes the topics of docs/logs.md that this engine can produce.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uavlink.bus.keys import key, vehicle_key
from uavlink.bus.messages import FormationCommand, Obstacles, Sphere, State
from uavlink.core.delay import DelayBuffer, LinkDelays, choose_samples, history_ticks, link_keys
from uavlink.core.law import LawGains, NeighbourSamples
from uavlink.core.topology import law_links
from uavlink.engines.agent_tick import control_payload, link_payload
from uavlink.log.foxglove_writer import FoxgloveWriter
from uavlink.log.writer import LogWriter, run_metadata
from uavlink.scenario import Scenario

__all__ = ["BatchEngine", "BatchResult", "run_batch"]

FloatArray = NDArray[np.float64]
ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True, slots=True)
class BatchResult:
    """Outcome of a batch run: final state ``(N, 6)``, ticks flown, wall time, saturation."""

    final_state: FloatArray
    ticks: int
    wall_s: float
    saturated_samples: int
    control_samples: int


class BatchEngine:
    """Holds the evolving state of one batch run; :meth:`run` flies it to the end."""

    def __init__(
        self, scenario: Scenario, *, log: LogWriter | None = None, swarm: str = "batch"
    ) -> None:
        self.scenario = scenario
        self.log = log
        self.swarm = swarm
        sc = scenario
        self.ids = np.array(sc.vehicle_ids, dtype=np.int64)
        n = len(self.ids)
        self.state = np.ascontiguousarray(sc.initial_states(), dtype=np.float64)
        self.dt = sc.period_ms / 1000.0
        links = law_links(sc.adjacency, sc.gains.collision_scope)
        self.receiver, self.sender = links.receiver, links.sender
        self.consensus_w, self.collision_w = links.consensus, links.collision
        self.keys = link_keys(self.ids[self.receiver], self.ids[self.sender])
        self.delays = LinkDelays(sc.delay, self.keys, sc.seed, self.dt)
        self.buffer = DelayBuffer(n, history_ticks(sc.delay, self.dt))
        self.obstacle_c = np.array([o.centre_m for o in sc.obstacles], dtype=np.float64).reshape(
            -1, 3
        )
        self.obstacle_r = np.array([o.radius_m for o in sc.obstacles], dtype=np.float64)
        self.formation_index = -1
        self._command_t0 = 0.0
        self._command_p0, self._command_v0 = sc.reference(0.0)
        self.offsets = np.zeros((n, 3))
        # The compiled tick (numba is imported here, not at CLI start-up). Links are sorted
        # by receiver (topology.links is row-major): vehicle i's are
        # _link_first[i]:_link_first[i + 1].
        from uavlink.engines import compiled

        self._compiled = compiled
        e = len(self.receiver)
        self._link_first = np.searchsorted(self.receiver, np.arange(n + 1)).astype(np.int64)
        # Where the compiled tick gathers each link's delayed sample for the law; the senders'
        # offsets d_j are set per formation.
        self._samples = NeighbourSamples(
            pv=np.zeros((e, 6)), offsets=np.zeros((e, 3)), consensus=np.zeros(e),
            collision=np.zeros(e), age_s=np.zeros(e),
        )  # fmt: skip
        self._gains = LawGains.of(sc.gains)
        self._airframe = compiled.airframe_constants(sc.airframe)
        self._out = compiled.TickOutputs(
            law=np.zeros((n, 4, 3)), inputs=np.zeros((n, 3)), achieved=np.zeros((n, 3)),
            flags=np.zeros(n, dtype=np.int64), state=np.zeros((n, 6)), vel=np.zeros((n, 3)),
            trig=np.zeros((n, 4)),
        )  # fmt: skip
        self._vel = np.zeros((n, 3))
        self._trig = np.zeros((n, 4))  # model.axes_trig of the state (compiled.control_tick)
        self._vel_of: FloatArray | None = None  # the state self._vel belongs to
        self.u0 = np.zeros(3)
        self.tick = 0
        self.saturated_samples = 0
        # Per receiver, the consensus links to log on vehicle/<id>/link.
        self._logged_links = [
            np.flatnonzero((self.receiver == i) & (self.consensus_w > 0)) for i in range(n)
        ]

    def _command_formations(self, t: float) -> None:
        sc = self.scenario
        due = sc.active_formation(t)
        if due == self.formation_index:
            return
        self.formation_index = due
        item = sc.schedule[due]
        self.offsets = np.ascontiguousarray(sc.formation_offsets(item.formation), dtype=np.float64)
        self._samples.offsets[:] = self.offsets[self.sender]
        # The command carries p_0 at its start time; p_0(t) is extrapolated from it, as an
        # agent does (agent_tick), not from the scenario's t = 0 (which differs in the
        # last bits once t_start > 0).
        self._command_t0 = item.t_s
        self._command_p0, self._command_v0 = sc.reference(item.t_s)
        if self.log is not None:
            p0, v0 = self._command_p0, self._command_v0
            frame = sc.formations[item.formation].offsets_m
            cmd = FormationCommand(
                id=due + 1,
                name=item.formation,
                t_start=item.t_s,
                offsets={
                    str(i): off.tolist() for i, off in zip(self.ids, self.offsets, strict=True)
                },
                offsets_frame={str(i): list(frame[int(i)]) for i in self.ids},
                p0=p0.tolist(),
                v0=v0.tolist(),
            )
            self.log.write(key(self.swarm, "ground/formation"), cmd, t)

    def run(self, progress: ProgressFn | None = None) -> BatchResult:
        """Fly from the current tick to the end of the scenario; log the final state."""
        started = time.perf_counter()
        total = self.scenario.ticks
        if self.log is not None and self.tick == 0:
            spheres = [Sphere(c=list(o.centre_m), r=o.radius_m) for o in self.scenario.obstacles]
            self.log.write(key(self.swarm, "obstacles"), Obstacles(t=0.0, spheres=spheres), 0.0)
            self._foxglove().obstacles([(s.c, s.r) for s in spheres])
        while self.tick < total:
            self.advance(min(50, total - self.tick))
            if progress is not None:
                progress(self.tick, total)
        if self.log is not None:
            self._log_state(self.tick, self.tick * self.dt, self._velocity())
            self._foxglove().finish()
        return BatchResult(
            final_state=self.state,
            ticks=total,
            wall_s=time.perf_counter() - started,
            saturated_samples=self.saturated_samples,
            control_samples=total * len(self.ids),
        )

    def advance(self, ticks: int) -> None:
        """Fly ``ticks`` control ticks: publish, delay, control law, inversion, RK4."""
        sc = self.scenario
        log = self.log
        for _ in range(ticks):
            k = self.tick
            t = k * sc.period_ms / 1000.0
            vel = self._velocity()
            self.buffer.push(k, np.concatenate([self.state[:, :3], vel], axis=1))
            if log is not None:
                self._log_state(k, t, vel)
            self._command_formations(t)
            tau = np.maximum(self.delays.advance(k), self.dt)
            choice = choose_samples(
                k, tau, self.dt, self.keys, sc.seed, sc.delay.loss, self.buffer.oldest
            )
            v0 = self._command_v0
            p0 = self._command_p0 + v0 * (t - self._command_t0)  # as AgentCore.step
            reference = np.stack([p0, v0, self.u0])  # rows p_0, v_0, u_0
            links = self._compiled.LinkInputs(
                self._link_first, self.sender, choice.sample_tick, self.consensus_w,
                self.collision_w, self.buffer.data, k, self.dt,
            )  # fmt: skip
            # The stepped state in fresh arrays: callers may hold the old ones.
            out = self._out._replace(
                state=np.empty_like(self.state),
                vel=np.empty_like(vel),
                trig=np.empty_like(self._trig),
            )
            self._compiled.control_tick(
                self.state, vel, self._trig, self.offsets, reference, links, self._samples, self._gains,
                self.obstacle_c, self.obstacle_r, self._airframe, sc.physics_substeps, out,
            )  # fmt: skip
            self.saturated_samples += int(np.count_nonzero(out.flags))
            if log is not None:
                self._log_control(k, t, out.law, out.inputs, out.achieved, out.flags)
                self._log_links(k, t, tau, choice.sample_tick, choice.lost)
            self.state = out.state
            self._vel, self._trig, self._vel_of = out.vel, out.trig, out.state
            self.tick = k + 1

    def _velocity(self) -> FloatArray:
        """Eqs. 1–3 of the current state (the kernel's by-product, or computed afresh if
        ``state`` was replaced from outside)."""
        if self._vel_of is not self.state:
            self._vel = np.empty((len(self.state), 3))
            self._trig = np.empty((len(self.state), 4))
            self._compiled.velocities(self.state, self._vel, self._trig)
            self._vel_of = self.state
        return self._vel

    # -- logging (per-vehicle payloads; only with a log) ------------------------------------

    def _foxglove(self) -> FoxgloveWriter:
        """The log's Foxglove channels (docs/foxglove.md), made on first use."""
        assert self.log is not None
        writer: FoxgloveWriter | None = getattr(self, "_foxglove_writer", None)
        if writer is None:
            writer = FoxgloveWriter(self.log, self.swarm)
            self._foxglove_writer = writer
            self._foxglove_formation = -1
        return writer

    def _log_state(self, k: int, t: float, vel: FloatArray) -> None:
        assert self.log is not None
        pos = self.state[:, :3].tolist()
        vl = vel.tolist()
        fox = self._foxglove()
        if self.formation_index != self._foxglove_formation:  # commanded after the last tick
            self._foxglove_formation = self.formation_index
            item = self.scenario.schedule[self.formation_index]
            p0, v0 = self.scenario.reference(item.t_s)
            fox.formation(
                item.t_s,
                p0.tolist(),
                v0.tolist(),
                dict(zip(self.ids.tolist(), self.offsets.tolist(), strict=True)),
            )
        for i, sysid in enumerate(self.ids.tolist()):
            msg = State(sysid=sysid, seq=k, t=t, p=pos[i], v=vl[i])
            self.log.write(vehicle_key(self.swarm, sysid, "state"), msg, t)
            fox.state(sysid, t, pos[i], vl[i])

    def _log_control(
        self,
        k: int,
        t: float,
        law_out: FloatArray,
        inputs: FloatArray,
        achieved: FloatArray,
        flags: NDArray[np.int64],
    ) -> None:
        assert self.log is not None
        u, u_g, u_o, u_r = (law_out[:, part].tolist() for part in range(4))
        ach = achieved.tolist()
        inp = inputs.tolist()
        fid = self.formation_index + 1
        for i, sysid in enumerate(self.ids.tolist()):
            msg = control_payload(
                sysid, k, t, fid, (u[i], u_g[i], u_o[i], u_r[i]), inp[i], ach[i], int(flags[i])
            )
            self.log.write(vehicle_key(self.swarm, sysid, "control"), msg, t)

    def _log_links(
        self,
        k: int,
        t: float,
        tau: FloatArray,
        sample_tick: NDArray[np.int64],
        lost: NDArray[np.int64],
    ) -> None:
        assert self.log is not None
        period_ms = self.scenario.period_ms
        for i, sysid in enumerate(self.ids.tolist()):
            logged = self._logged_links[i].tolist()
            msg = link_payload(
                sysid, k, t, period_ms, self.ids[self.sender[logged]].tolist(),
                sample_tick[logged].tolist(), tau[logged].tolist(), lost[logged].tolist(),
            )  # fmt: skip
            self.log.write(vehicle_key(self.swarm, sysid, "link"), msg, t)


def run_batch(
    scenario: Scenario,
    log_path: str | None,
    *,
    progress: ProgressFn | None = None,
    swarm: str = "batch",
) -> BatchResult:
    """Fly ``scenario`` with the batch engine, writing an MCAP log to ``log_path`` if given."""
    if log_path is None:
        return BatchEngine(scenario, swarm=swarm).run(progress)
    with LogWriter(log_path) as log:
        log.metadata(
            "uavlink.run",
            run_metadata(
                scenario_name=scenario.name, scenario_text=scenario.text, seed=scenario.seed, engine="batch",
                swarm=swarm, epoch_ns=log.epoch_ns, duration_s=scenario.duration_s,
                control_period_s=scenario.control_period_s,
            ),
        )  # fmt: skip
        return BatchEngine(scenario, log=log, swarm=swarm).run(progress)
