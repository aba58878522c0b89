"""The batch engine: a whole scenario in one process, all vehicles and links at once.

Per control tick ``k`` (``t_k = k Δt``): every vehicle publishes its state sample; each
receiver picks its delayed neighbour samples (:mod:`uavlink.core.delay`, over all links at
once); then one compiled loop over vehicles (:mod:`uavlink.control.compiled`) runs the
control law (:mod:`uavlink.core.law`) for ``u``, Eqs. 8–10 (:mod:`uavlink.core.inversion`)
for the held inputs and RK4 (:mod:`uavlink.core.model`) to ``t_{k+1}``: the per-vehicle
functions the SITL vehicle runs interpreted and the formation agents run compiled
(:func:`uavlink.control.compiled.agents_tick`). With a
:class:`LogWriter` it writes the topics of docs/logs.md that this engine can produce.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import msgspec
import numpy as np
from numpy.typing import NDArray

from uavlink.bus.keys import log_topic, scenario_swarm
from uavlink.bus.messages import FormationCommand, Obstacles, Sphere, encode
from uavlink.control.payloads import control_payload, link_payload
from uavlink.core.delay import DelayBuffer, LinkDelays, choose_samples, history_ticks, link_keys
from uavlink.core.law import NeighbourSamples
from uavlink.core.laws import law_gains
from uavlink.core.reference import reference_position
from uavlink.core.topology import law_links
from uavlink.engines.batch_bus import BatchBus
from uavlink.engines.batch_frames import BatchTemplates, frame_payloads
from uavlink.log.foxglove_log import LogLines
from uavlink.log.foxglove_writer import FoxgloveWriter
from uavlink.log.mavlink_json import MAVLINK_DIALECT, MAVLINK_ENCODING
from uavlink.log.run_data import RunData, log_rate_metadata
from uavlink.log.writer import LogWriter, run_metadata
from uavlink.operator.commands import build_command
from uavlink.scenario import Scenario

if TYPE_CHECKING:
    from uavlink.control.compiled import TickOutputs

__all__ = ["BatchEngine", "BatchResult", "run_batch"]

FloatArray = NDArray[np.float64]
ProgressFn = Callable[[int, int], None]
_CHUNK_BYTES_PER_VEHICLE = 10 * 1024  # of the log's uncompressed chunks (run_batch)


@dataclass(frozen=True, slots=True)
class BatchResult:
    """Outcome of a batch run: final state ``(N, 6)``, ticks flown, wall time, saturation;
    with a log, ``run``: what the log holds for the report, kept in memory as it was
    written (the same :class:`RunData` as reading the log back, so the report needs no
    second pass over it)."""

    final_state: FloatArray
    ticks: int
    wall_s: float
    saturated_samples: int
    control_samples: int
    run: RunData | None = None


class BatchEngine:
    """Holds the evolving state of one batch run; :meth:`run` flies it to the end."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        log: LogWriter | None = None,
        log_every: int = 1,
        mavlink: bool = True,
    ) -> None:
        """``log_every`` M: log the per-tick channels (state, control, link; docs/logs.md)
        of the ticks ``k`` that are multiples of M only (``uavlink run --log-rate``);
        ``mavlink``: log each vehicle's and agent's MAVLink (:mod:`.batch_bus`)."""
        if log_every < 1:
            raise ValueError(f"log_every must be at least 1, got {log_every}")
        self.scenario = scenario
        self.log = log
        self.log_every = int(log_every)
        self.mavlink = mavlink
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
        from uavlink.control import compiled

        self._compiled = compiled
        e = len(self.receiver)
        self._link_first = np.searchsorted(self.receiver, np.arange(n + 1)).astype(np.int64)
        # Where the compiled tick gathers each link's delayed sample for the law; the senders'
        # offsets d_j are set per formation.
        self._samples = NeighbourSamples(
            pv=np.zeros((e, 6)), offsets=np.zeros((e, 3)), consensus=np.zeros(e),
            collision=np.zeros(e), age_s=np.zeros(e),
        )  # fmt: skip
        self._gains = law_gains(sc.gains)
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
        # The consensus links logged on vehicle/<id>/link: their indexes, receiver by
        # receiver, and each receiver's range of them.
        logged = [np.flatnonzero((self.receiver == i) & (self.consensus_w > 0)) for i in range(n)]
        self._logged_flat = np.concatenate(logged).astype(np.int64)
        ends = np.cumsum([len(links) for links in logged]).tolist()
        self.logged_ranges = list(zip([0, *ends[:-1]], ends, strict=True))
        self.logged_senders = self.ids[self.sender[self._logged_flat]].tolist()
        self.sysids: list[int] = self.ids.tolist()  # for the payloads
        self._channel_ids: dict[str, list[int]] = {}
        self._templates: BatchTemplates | None = None  # made with the log's channels
        # What the log holds for the report (RunData), kept as it is written.
        self._logged_t: list[float] = []
        self._logged_p: list[FloatArray] = []
        self._logged_v: list[FloatArray] = []
        self._logged_formations: list[FormationCommand] = []
        self._logged_spheres: list[Sphere] = []
        self._logged_controls = 0  # control samples logged, and of them saturated
        self._logged_saturated = 0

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
            cmd = build_command(sc, due + 1, item.formation, item.t_s)
            self.log.write(log_topic("ground/formation"), cmd, t)
            self._bus().formation(t, cmd)
            self._logged_formations.append(cmd)

    def run(self, progress: ProgressFn | None = None) -> BatchResult:
        """Fly from the current tick to the end of the scenario; log the final state."""
        started = time.perf_counter()
        total = self.scenario.ticks
        if self.log is not None and self.tick == 0:
            spheres = [Sphere(c=list(o.centre_m), r=o.radius_m) for o in self.scenario.obstacles]
            self._logged_spheres = spheres
            obstacles = Obstacles(t=0.0, spheres=spheres)
            self.log.write(log_topic("obstacles"), obstacles, 0.0)
            self._log_lines().obstacles(self.log.epoch_ns, obstacles)
            self._foxglove().obstacles([(s.c, s.r) for s in spheres])
            self._bus().start(self.state)
        while self.tick < total:
            self.advance(min(50, total - self.tick))
            if progress is not None:
                progress(self.tick, total)
        if self.log is not None:
            t_end = self.tick * self.dt
            if self.tick % self.log_every == 0:
                self._log_state(self.tick, t_end, self._velocity())
            self._bus().finish(self.tick, t_end)
            self._foxglove().finish()
        return BatchResult(
            final_state=self.state,
            ticks=total,
            wall_s=time.perf_counter() - started,
            saturated_samples=self.saturated_samples,
            control_samples=total * len(self.ids),
            run=None if self.log is None else self._run_data(),
        )

    def _run_data(self) -> RunData:
        """What :func:`uavlink.analysis.report.load_run` reads from this run's log."""
        assert self.log is not None
        n = len(self.ids)
        t = np.array(self._logged_t)
        return RunData(
            metadata=dict(self.log.metadata_of("uavlink.run")),
            ids=list(self.sysids),
            t=t,
            p=np.array(self._logged_p).reshape(-1, n, 3),
            v=np.array(self._logged_v).reshape(-1, n, 3),
            formations=sorted(self._logged_formations, key=lambda f: f.t_start),
            obstacles=[(np.array(sp.c, dtype=np.float64), sp.r) for sp in self._logged_spheres],
            control_samples=self._logged_controls,
            saturated_samples=self._logged_saturated,
            t_span=(float(t[0]), float(t[-1])),
        )

    def advance(self, ticks: int) -> None:
        """Fly ``ticks`` control ticks: publish, delay, control law, inversion, RK4."""
        sc = self.scenario
        every = self.log_every
        for _ in range(ticks):
            k = self.tick
            t = k * sc.period_ms / 1000.0
            vel = self._velocity()
            self.buffer.push(k, np.concatenate([self.state[:, :3], vel], axis=1))
            logged = self.log is not None and k % every == 0
            if logged:
                self._log_state(k, t, vel)
            self._command_formations(t)
            tau = np.maximum(self.delays.advance(k), self.dt)
            choice = choose_samples(
                k, tau, self.dt, self.keys, sc.seed, sc.delay.loss, self.buffer.oldest,
                initial=sc.delay.initial_history, skip_lost=self._compiled.skip_lost,
            )  # fmt: skip
            v0 = self._command_v0
            p0 = reference_position(self._command_p0, v0, self._command_t0, t)  # as the agent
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
            saturated = int(np.count_nonzero(out.flags))
            self.saturated_samples += saturated
            if logged:
                self._log_control_links(k, t, out, tau, choice.sample_tick, choice.lost)
                self._logged_controls += len(out.flags)
                self._logged_saturated += saturated
            if self.log is not None:
                self._bus().tick(k, t, self.state, out.inputs, out.state, self.formation_index + 1)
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
            writer = FoxgloveWriter(self.log)
            self._foxglove_writer = writer
            self._foxglove_formation = -1
        return writer

    def _log_lines(self) -> LogLines:
        """The log's Log-panel lines (foxglove/log): what the ground station commands."""
        assert self.log is not None
        lines: LogLines | None = getattr(self, "_log_lines_writer", None)
        if lines is None:
            lines = self._log_lines_writer = LogLines(self.log)
        return lines

    def _bus(self) -> BatchBus:
        """What a swarm's bus carries beside the per-tick payloads (MAVLink, status, ground
        events, the clock), made on first use (:mod:`uavlink.engines.batch_bus`)."""
        assert self.log is not None
        bus: BatchBus | None = getattr(self, "_bus_writer", None)
        if bus is None:
            bus = self._bus_writer = BatchBus(
                self.scenario, self.log, self.sysids, self._log_lines(), mavlink=self.mavlink
            )
        return bus

    def channels(self, channel: str, payload_type: type[msgspec.Struct]) -> list[int]:
        """The log's channel id of ``vehicle/<id>/<channel>`` for every vehicle, in order
        (registered on first use)."""
        ids = self._channel_ids.get(channel)
        if ids is None:
            assert self.log is not None
            ids = [
                self.log.channel(log_topic(channel, sysid), payload_type) for sysid in self.sysids
            ]
            self._channel_ids[channel] = ids
        return ids

    def _log_state(self, k: int, t: float, vel: FloatArray) -> None:
        assert self.log is not None
        fox = self._foxglove()
        if self.formation_index != self._foxglove_formation:  # commanded after the last tick
            self._foxglove_formation = self.formation_index
            item = self.scenario.schedule[self.formation_index]
            p0, v0 = self.scenario.reference(item.t_s)
            fox.formation(
                item.t_s,
                p0.tolist(),
                v0.tolist(),
                dict(zip(self.sysids, self.offsets.tolist(), strict=True)),
            )
        sysids = self.sysids
        self._logged_t.append(t)
        self._logged_p.append(self.state[:, :3])
        self._logged_v.append(vel)
        fox.states_array(t, sysids, self.state[:, :3], vel)  # first: it may write the last frame
        tm = self._log_templates()
        f = tm.state_floats
        f[:, 0] = t
        f[:, 1:4] = self.state[:, :3]
        f[:, 4:7] = vel
        tm.state_ints[:, 1] = k
        records, ends = tm.state.frame(f.reshape(-1), tm.state_ints.reshape(-1))
        self.log.write_framed(tm.state_ids, t, records, ends)

    def _log_templates(self) -> BatchTemplates:
        if self._templates is None:
            self._templates = BatchTemplates(self)
        return self._templates

    def _log_control_links(
        self,
        k: int,
        t: float,
        out: TickOutputs,
        tau: FloatArray,
        sample_tick: NDArray[np.int64],
        lost: NDArray[np.int64],
    ) -> None:
        """The ``control`` and ``link`` payloads of tick ``k``, every vehicle's, in one
        :meth:`LogWriter.write_framed` (controls first, by vehicle, then links)."""
        assert self.log is not None
        tm = self._log_templates()
        template = tm.control_link
        n = len(self.sysids)
        flags = out.flags
        if len(flags) and (int(flags.min()) < 0 or int(flags.max()) >= template.table_size):
            # not a mask of the defined flags (the compiled tick makes none): one by one
            payloads = self._control_payloads(k, t, out.law, out.inputs, out.achieved, flags)
            payloads += self._link_payloads(k, t, tau, sample_tick, lost)
            records, ends = frame_payloads(payloads)
            self.log.write_framed(tm.control_link_ids, t, records, ends)
            return
        c = tm.control_floats
        c[:, 0] = t
        c[:, 1:13] = out.law.reshape(n, 12)
        c[:, 13:16] = out.achieved
        c[:, 16:19] = out.inputs
        ci = tm.control_ints
        ci[:, 1] = k
        ci[:, 2] = self.formation_index + 1
        ci[:, 3] = flags
        ci[:, 4] = flags
        logged = self._logged_flat
        s = sample_tick[logged]
        period_ms = self.scenario.period_ms
        none = s < 0
        lf = tm.link_floats
        lf[tm.link_t] = t
        sample_t = s * period_ms / 1000.0
        delay_s = (k - s) * period_ms / 1000.0
        sample_t[none] = np.nan  # null, as msgspec writes None (and NaN)
        delay_s[none] = np.nan
        lf[tm.link_sample_t] = sample_t
        lf[tm.link_delay] = delay_s
        lf[tm.link_tau] = tau[logged]
        li = tm.link_ints
        li[tm.link_seq] = k
        lost_l = lost[logged]
        li[tm.link_lost] = lost_l
        li[tm.link_dropped] = lost_l
        tm.cl_floats[: c.size] = c.reshape(-1)
        tm.cl_floats[c.size :] = lf
        tm.cl_ints[: ci.size] = ci.reshape(-1)
        tm.cl_ints[ci.size :] = li
        records, ends = template.frame(tm.cl_floats, tm.cl_ints)
        self.log.write_framed(tm.control_link_ids, t, records, ends)

    def _control_payloads(
        self,
        k: int,
        t: float,
        law_out: FloatArray,
        inputs: FloatArray,
        achieved: FloatArray,
        flags: NDArray[np.int64],
    ) -> list[bytes]:
        """The ``control`` payloads of tick ``k`` one by one through :func:`encode`."""
        u, u_g, u_o, u_r = (law_out[:, part].tolist() for part in range(4))
        fid = self.formation_index + 1
        return [
            encode(control_payload(sysid, k, t, fid, (ui, gi, oi, ri), inp, ach, flag))
            for sysid, ui, gi, oi, ri, inp, ach, flag in zip(
                self.sysids, u, u_g, u_o, u_r, inputs.tolist(), achieved.tolist(),
                flags.tolist(), strict=True,
            )
        ]  # fmt: skip

    def _link_payloads(
        self,
        k: int,
        t: float,
        tau: FloatArray,
        sample_tick: NDArray[np.int64],
        lost: NDArray[np.int64],
    ) -> list[bytes]:
        """The ``link`` payloads of tick ``k`` one by one through :func:`encode`."""
        period_ms = self.scenario.period_ms
        logged = self._logged_flat
        senders, ticks = self.logged_senders, sample_tick[logged].tolist()
        taus, losts = tau[logged].tolist(), lost[logged].tolist()
        payloads = []
        for sysid, (a, b) in zip(self.sysids, self.logged_ranges, strict=True):
            payloads.append(encode(link_payload(
                sysid, k, t, period_ms, senders[a:b], ticks[a:b], taus[a:b], losts[a:b]
            )))  # fmt: skip
        return payloads


def run_batch(
    scenario: Scenario,
    log_path: str | None,
    *,
    progress: ProgressFn | None = None,
    swarm: str | None = None,
    log_every: int = 1,
    mavlink: bool = True,
) -> BatchResult:
    """Fly ``scenario`` with the batch engine, writing an MCAP log to ``log_path`` if given
    (the per-tick channels of every ``log_every``-th tick, :class:`BatchEngine`). ``swarm``:
    the name the log's metadata gives the run (default: the scenario's,
    :func:`~uavlink.bus.keys.scenario_swarm`); its topics do not hold it. ``mavlink``: log
    each vehicle's and agent's MAVLink (:mod:`uavlink.engines.batch_bus`)."""
    if log_path is None:
        return BatchEngine(scenario).run(progress)
    swarm = swarm if swarm is not None else scenario_swarm(scenario.name)
    # Chunks of about twenty ticks whatever the swarm's size: at 256 KiB a 100-vehicle
    # run ended a chunk every three ticks, each with a message index per channel (300).
    chunk_size = max(256 * 1024, len(scenario.vehicle_ids) * _CHUNK_BYTES_PER_VEHICLE)
    # Chunks compressed in a worker thread (zstd releases the GIL), at level 1: on this
    # log's JSON it is twice as fast as the default 3 and compresses as well (PERFORMANCE.md).
    # The compiled tick leaves a core to the compressing thread: its threads wait for each
    # other every tick, and one sharing a core with zstd held them all up (PERFORMANCE.md).
    import numba

    threads = numba.get_num_threads()
    numba.set_num_threads(max(1, threads - 1))
    try:
        return _run_logged(scenario, log_path, chunk_size, progress, swarm, log_every, mavlink)
    finally:
        numba.set_num_threads(threads)


def _run_logged(
    scenario: Scenario,
    log_path: str,
    chunk_size: int,
    progress: ProgressFn | None,
    swarm: str,
    log_every: int,
    mavlink: bool,
) -> BatchResult:
    with LogWriter(log_path, chunk_size=chunk_size, background=True, compression_level=1) as log:
        log.metadata(
            "uavlink.run",
            run_metadata(
                scenario_name=scenario.name, scenario_text=scenario.text, seed=scenario.seed, engine="batch",
                swarm=swarm, epoch_ns=log.epoch_ns, duration_s=scenario.duration_s,
                control_period_s=scenario.control_period_s, mavlink=str(mavlink).lower(),
                mavlink_dialect=MAVLINK_DIALECT, mavlink_encoding=MAVLINK_ENCODING,
                **log_rate_metadata(scenario.period_ms, log_every),
            ),
        )  # fmt: skip
        engine = BatchEngine(scenario, log=log, log_every=log_every, mavlink=mavlink)
        return engine.run(progress)
