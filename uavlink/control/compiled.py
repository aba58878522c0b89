"""Compiled control ticks: the batch engine's (Eqs. 11–23, 8–10 and 1–6 fused per
vehicle) and the formation agents' (Eqs. 11–23 and 8–10 for the K agents of a process).

One compiled loop (numba, parallel over vehicles on every core) evaluates, per vehicle:
the control law, :func:`uavlink.core.law.vehicle_law`; the inversion,
:func:`uavlink.core.inversion.invert_from_trig`; and RK4,
:func:`uavlink.core.model.step_from_velocity` (:func:`control_tick`). An agent process
calls :func:`agents_tick` once per tick for all its agents: the law, the inversion and the
saturation flags of each. A vehicle of a swarm calls :func:`vehicle_step`, its RK4, each
tick. Those are the core's scalar functions, the ones a vehicle outside a swarm runs
interpreted, compiled here unchanged (registered with numba below): one copy of the maths
for every engine. Compilation changes no arithmetic (``tests/unit/test_compiled.py``
checks it), so the batch engine's ``u`` is the agent's bit for bit, which ``uavlink
verify`` relies on for batch logs.

Importing this module imports numba (~0.4 s) and touches nothing else: no file is read or
written and numba's configuration is left alone. The first call of a kernel sets up the
cache (:func:`cache_dir`, :func:`_enable_caching`) and compiles (~10 s, then cached). The
batch engine imports it when it starts, the formation agent when its core is made, a
vehicle process of a swarm on a thread of its own while its vehicles fly.
"""

from __future__ import annotations

import collections
import functools
import hashlib
import math
import os
import threading
from pathlib import Path
from typing import Any, NamedTuple, cast

import numba
import numpy as np
from numba.extending import register_jitable
from numpy.typing import NDArray

from uavlink.core import frames, inversion, law, model
from uavlink.core.airframe import Airframe, AirframeParams
from uavlink.core.law import LawGains, NeighbourSamples, Reference

__all__ = [
    "JSON_BOOL",
    "JSON_END",
    "JSON_FLOAT",
    "JSON_INT",
    "JSON_INTEGRAL_LIMIT",
    "JSON_LITERAL",
    "JSON_TABLE",
    "AgentLinks",
    "AgentOutputs",
    "AgentReferences",
    "LinkInputs",
    "TickOutputs",
    "agents_tick",
    "airframe_constants",
    "cache_dir",
    "choose_links",
    "control_tick",
    "is_cached",
    "json_records",
    "skip_lost",
    "vehicle_step",
    "velocities",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# The core functions compiled into the kernels (each callable from compiled code).
for _fn in (
    model.hypot, model.clip, model.air_density, model.dynamic_pressure, model.drag_polar,
    model.drag, model.lift_limits, model.lift_max, model.level_trim, model.limit_inputs,
    model.axes_trig, model.velocity_from_trig, model.speed_and_angles,
    model.step_from_velocity, model.state_from_pv, frames.wind_axes, frames.quaternion_multiply,
    frames.quaternion_from_euler, frames.wind_quaternion, inversion._acceleration,
    inversion._soft_envelope, inversion.invert_from_trig, inversion.aoa_from_lift,
    inversion.attitude_setpoint, law._norm, law.obstacle_field, law.collision_position,
    law.closest_approach, law.vehicle_law,
):  # fmt: skip
    register_jitable(_fn)


@functools.cache
def cache_dir() -> str:
    """Where compiled code is cached: one folder per version of the compiled sources.

    numba keys its cache on this file alone, so a change to a core module whose functions
    are compiled into these kernels would leave stale machine code in use;
    hashing every source that is compiled in avoids that. ``UAVLINK_CACHE_DIR`` overrides
    the base folder (default ``$XDG_CACHE_HOME/uavlink`` or ``~/.cache/uavlink``). Computed
    on first call (it reads the sources), then fixed for the process.
    """
    return _cache_dir()


# every source whose functions are compiled into these kernels, relative to the package
_COMPILED_SOURCES = (
    "control/compiled.py",
    "core/model.py",
    "core/frames.py",
    "core/inversion.py",
    "core/law.py",
)


def _cache_dir() -> str:
    package = Path(__file__).parent.parent
    digest = hashlib.sha256(numba.__version__.encode())
    for name in _COMPILED_SOURCES:
        digest.update((package / name).read_bytes())
    base = os.environ.get("UAVLINK_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "uavlink"
    )
    return os.path.join(base, f"numba-{digest.hexdigest()[:16]}")


_STALE_AFTER_S = 7 * 86400.0


def _prune_stale_caches(keep: str) -> None:
    """Remove the cache folders of other source versions unused for a week (each version
    of uavlink, or each edit of the compiled sources, makes a new one)."""
    import shutil
    import time

    now = time.time()
    for folder in Path(keep).parent.glob("numba-*"):
        try:
            if str(folder) != keep and now - folder.stat().st_mtime > _STALE_AFTER_S:
                shutil.rmtree(folder, ignore_errors=True)
        except OSError:
            continue


def is_cached() -> bool:
    """Whether :func:`control_tick` has compiled code in the cache (else its first call
    compiles, ~10 s). Only looks: creates nothing."""
    return any(Path(cache_dir()).glob("*/compiled._control_tick-*.nbi"))


_cache_lock = threading.Lock()
_cache_ready = threading.Event()


def _enable_caching() -> None:
    """Point the compiled functions' caches at :func:`cache_dir`, once, before the first
    compile: prunes other versions' stale folders if this version's folder is new, and sets
    ``numba.config.CACHE_DIR`` only for the moment numba reads it (each dispatcher fixes
    its cache folder when its cache is made), so other numba users are unaffected."""
    if _cache_ready.is_set():
        return
    with _cache_lock:
        if _cache_ready.is_set():
            return
        folder = cache_dir()
        if not os.path.isdir(folder):  # a new version: the first run compiles anyway
            _prune_stale_caches(folder)
        config: Any = numba.config
        saved = config.CACHE_DIR
        config.CACHE_DIR = folder
        try:
            for dispatcher in _DISPATCHERS:
                dispatcher.enable_caching()
        finally:
            config.CACHE_DIR = saved
        _cache_ready.set()


# The numeric fields of Airframe as a plain named tuple, which compiled code takes (it
# cannot read a dataclass); the core reads either through AirframeParams. It must be
# importable under its own name: numba's cache pickles the argument types, a class by
# reference, and a type it cannot find again never matches, so the tick was compiled
# afresh on every run (tests/unit/test_compiled.py checks the cache is hit).
_namedtuple: Any = collections.namedtuple  # its fields come from Airframe, not a literal
AirframeConstants = _namedtuple("AirframeConstants", Airframe.field_names())


def airframe_constants(airframe: Airframe) -> AirframeParams:
    """``airframe``'s numbers as the named tuple :func:`control_tick` takes."""
    return cast(
        AirframeParams,
        AirframeConstants(*(float(getattr(airframe, name)) for name in Airframe.field_names())),
    )


class LinkInputs(NamedTuple):
    """The links as the compiled tick reads them, sorted by receiver: vehicle ``i``'s are
    ``first[i]:first[i + 1]``.

    ``sender`` and ``sample_tick`` (the tick of the sample chosen, −1: none yet) per link;
    ``consensus_w``, ``collision_w`` the link weights before the no-sample rule;
    ``ring`` ``(H, N, 6)``: every vehicle's ``[p, v]`` of tick ``s`` at row ``s mod H``
    (:class:`uavlink.core.delay.DelayBuffer`), so a sample's age is ``(tick − s) dt_s``.
    The tick writes each link's row of the law's :class:`NeighbourSamples` from these (a
    separate argument, whose ``offsets`` are the senders' ``d_j``, set per formation:
    parallel loops cannot take a tuple nested in a tuple).
    """

    first: IntArray
    sender: IntArray
    sample_tick: IntArray
    consensus_w: FloatArray
    collision_w: FloatArray
    ring: FloatArray
    tick: int
    dt_s: float


class TickOutputs(NamedTuple):
    """Where :func:`control_tick` writes, row ``i`` for vehicle ``i``: ``law`` ``(N, 4, 3)``
    (u, u_G, u_O, u_R), ``inputs`` ``(N, 3)`` ``[φ, L, T]``, ``achieved`` ``(N, 3)``,
    ``flags`` ``(N,)``, and the stepped ``state`` ``(N, 6)`` with its ``vel`` ``(N, 3)`` and
    ``trig`` ``(N, 4)``."""

    law: FloatArray
    inputs: FloatArray
    achieved: FloatArray
    flags: IntArray
    state: FloatArray
    vel: FloatArray
    trig: FloatArray


@numba.njit
def _gather_links(i: int, links: LinkInputs, samples: NeighbourSamples) -> None:
    """Vehicle ``i``'s links' delayed samples from the ring into ``samples`` (its rows
    only): ``[p, v]``, age, and the weights, zero for a link without a sample yet."""
    ring = links.ring
    history = ring.shape[0]
    for e in range(links.first[i], links.first[i + 1]):
        s = links.sample_tick[e]
        sampled = 1.0 if s >= 0 else 0.0
        slot, j = max(s, 0) % history, links.sender[e]
        for c in range(6):
            samples.pv[e, c] = ring[slot, j, c]
        samples.age_s[e] = (links.tick - s) * links.dt_s
        samples.consensus[e] = links.consensus_w[e] * sampled
        samples.collision[e] = links.collision_w[e] * sampled


@numba.njit
def _vehicle_law(
    i: int,
    state: FloatArray,
    vel: FloatArray,
    offsets: FloatArray,
    reference: FloatArray,
    links: LinkInputs,
    samples: NeighbourSamples,
    gains: LawGains,
    obstacle_c: FloatArray,
    obstacle_r: FloatArray,
    out: FloatArray,
) -> int:
    """:func:`uavlink.core.law.vehicle_law` for vehicle ``i`` (position ``state[i, :3]``,
    velocity ``vel[i]``, offset ``offsets[i]``; ``reference`` ``(3, 3)`` holds the rows
    ``p_0, v_0, u_0``): writes ``u, u_G, u_O, u_R`` into ``out`` ``(4, 3)``; returns the
    :data:`Saturation.ACCEL_NORM` flag or 0.

    The compiled form of one vehicle's law on its own (tests compare it bit for bit with the
    interpreted law). :func:`_control_tick` writes the same few lines into its parallel loop
    instead of calling this: the call, with its large struct arguments, cost a quarter of
    the tick at N = 10,000, and numba's ``inline="always"`` miscompiles it in a parfor."""
    _gather_links(i, links, samples)
    r = reference  # as an array: parallel loops cannot take a tuple of tuples
    ref = Reference(
        (r[0, 0], r[0, 1], r[0, 2]), (r[1, 0], r[1, 1], r[1, 2]), (r[2, 0], r[2, 1], r[2, 2])
    )
    result = law.vehicle_law(
        (state[i, 0], state[i, 1], state[i, 2]), (vel[i, 0], vel[i, 1], vel[i, 2]),
        (offsets[i, 0], offsets[i, 1], offsets[i, 2]), ref, samples, links.first[i],
        links.first[i + 1], gains, obstacle_c, obstacle_r,
    )  # fmt: skip
    # Unrolled: a tuple indexed by a loop variable is not a register in compiled code.
    out[0, 0], out[0, 1], out[0, 2] = result.u
    out[1, 0], out[1, 1], out[1, 2] = result.u_G
    out[2, 0], out[2, 1], out[2, 2] = result.u_O
    out[3, 0], out[3, 1], out[3, 2] = result.u_R
    return result.limited


class AgentLinks(NamedTuple):
    """The links of the K agents of :func:`agents_tick`, agent ``i``'s ``first[i]:first[i +
    1]``: per link the sender's sample ``pv`` ``(E, 6)`` (zeros for none), its offset
    ``offsets`` ``(E, 3)``, the weights before the no-sample rule ``consensus_w`` and
    ``collision_w``, the tick of the sample used ``used`` (−1: none) and the period
    ``dt_s``."""

    pv: FloatArray
    offsets: FloatArray
    consensus_w: FloatArray
    collision_w: FloatArray
    used: IntArray
    dt_s: FloatArray


class AgentReferences(NamedTuple):
    """Per agent of :func:`agents_tick`: its tick and time (``tick``, ``t``), and the
    command in force's ``p_0`` (at ``t_start``), ``v_0``, ``t_start``, with ``u_0``:
    ``p_0(t) = p_0 + v_0 (t − t_start)``, elementwise as
    :func:`uavlink.core.reference.reference_position`."""

    tick: IntArray
    t: FloatArray
    p0: FloatArray
    v0: FloatArray
    t_start: FloatArray
    u0: FloatArray


class AgentOutputs(NamedTuple):
    """Where :func:`agents_tick` writes, row ``i`` for agent ``i``: ``law`` ``(K, 4, 3)``
    (u, u_G, u_O, u_R), ``inputs`` ``(K, 3)`` ``[φ, L, T]``, ``achieved`` ``(K, 3)``,
    ``flags`` ``(K,)`` (the inversion's :class:`Saturation` mask with the law's
    ``ACCEL_NORM``) and the setpoint: the attitude ``q`` ``(K, 4)`` and the thrust
    fraction ``thrust`` ``(K,)`` (:func:`uavlink.core.inversion.attitude_setpoint`)."""

    law: FloatArray
    inputs: FloatArray
    achieved: FloatArray
    flags: IntArray
    q: FloatArray
    thrust: FloatArray

    @classmethod
    def zeros(cls, k: int) -> AgentOutputs:
        """Outputs for ``k`` agents."""
        return cls(
            np.zeros((k, 4, 3)), np.zeros((k, 3)), np.zeros((k, 3)), np.zeros(k, dtype=np.int64),
            np.zeros((k, 4)), np.zeros(k),
        )  # fmt: skip


@numba.njit
def _agents_tick(
    own: FloatArray,
    offsets: FloatArray,
    references: AgentReferences,
    first: IntArray,
    links: AgentLinks,
    gains: LawGains,
    obstacle_c: FloatArray,
    obstacle_r: FloatArray,
    obstacle_first: IntArray,
    airframe: AirframeParams,
    out: AgentOutputs,
) -> None:
    """The control tick of the K formation agents of one process, in one call: per agent
    ``i``, its links' weights (zero for a link without a sample) and sample ages from
    ``links`` (:class:`AgentLinks`), its reference from ``references``
    (:class:`AgentReferences`), then :func:`uavlink.core.law.vehicle_law` over its links
    ``first[i]:first[i + 1]`` (own ``[p, v]`` ``own[i]``, offset ``offsets[i]``, its
    obstacles ``obstacle_first[i]:obstacle_first[i + 1]``), then
    :func:`uavlink.core.inversion.invert_from_trig` of ``u`` at the ``(x, y, z, V, χ, γ)``
    of ``own[i]``, the saturation flags and the setpoint
    (:func:`uavlink.core.inversion.attitude_setpoint`), into ``out``
    (:class:`AgentOutputs`). The same core functions as :func:`_control_tick` and the
    interpreted agent (tests compare them bit for bit)."""
    law_out, inputs, achieved, flags, q_out, thrust_out = out
    n = links.used.shape[0]
    consensus, collision, age = np.empty(n), np.empty(n), np.empty(n)
    samples = NeighbourSamples(links.pv, links.offsets, consensus, collision, age)
    for i in range(own.shape[0]):
        tick = references.tick[i]
        for e in range(first[i], first[i + 1]):  # as numpy's (w · sampled, (k − s) Δt)
            sampled = 1.0 if links.used[e] >= 0 else 0.0
            consensus[e] = links.consensus_w[e] * sampled
            collision[e] = links.collision_w[e] * sampled
            age[e] = (tick - links.used[e]) * links.dt_s[e]
        since = references.t[i] - references.t_start[i]
        p0, v0, u0 = references.p0[i], references.v0[i], references.u0[i]
        ref = Reference(
            (p0[0] + v0[0] * since, p0[1] + v0[1] * since, p0[2] + v0[2] * since),
            (v0[0], v0[1], v0[2]), (u0[0], u0[1], u0[2]),
        )  # fmt: skip
        a, b = obstacle_first[i], obstacle_first[i + 1]
        result = law.vehicle_law(
            (own[i, 0], own[i, 1], own[i, 2]), (own[i, 3], own[i, 4], own[i, 5]),
            (offsets[i, 0], offsets[i, 1], offsets[i, 2]), ref, samples, first[i],
            first[i + 1], gains, obstacle_c[a:b], obstacle_r[a:b],
        )  # fmt: skip
        law_out[i, 0, 0], law_out[i, 0, 1], law_out[i, 0, 2] = result.u
        law_out[i, 1, 0], law_out[i, 1, 1], law_out[i, 1, 2] = result.u_G
        law_out[i, 2, 0], law_out[i, 2, 1], law_out[i, 2, 2] = result.u_O
        law_out[i, 3, 0], law_out[i, 3, 1], law_out[i, 3, 2] = result.u_R
        s = model.state_from_pv(
            (own[i, 0], own[i, 1], own[i, 2]), (own[i, 3], own[i, 4], own[i, 5])
        )
        inv = inversion.invert_from_trig(result.u, s, model.axes_trig(s), airframe)
        inputs[i, 0], inputs[i, 1], inputs[i, 2] = inv.inputs
        achieved[i, 0], achieved[i, 1], achieved[i, 2] = inv.achieved
        flags[i] = inv.saturation | result.limited
        q, thrust = inversion.attitude_setpoint(s, inv.inputs, airframe)
        q_out[i, 0], q_out[i, 1], q_out[i, 2], q_out[i, 3] = q
        thrust_out[i] = thrust


@numba.njit(parallel=True)
def _control_tick(
    state: FloatArray,
    vel: FloatArray,
    trig: FloatArray,
    offsets: FloatArray,
    reference: FloatArray,
    links: LinkInputs,
    samples: NeighbourSamples,
    gains: LawGains,
    obstacle_c: FloatArray,
    obstacle_r: FloatArray,
    airframe: AirframeParams,
    substeps: int,
    out: TickOutputs,
) -> None:
    """One control tick of every vehicle: law, inversion and RK4 over ``links.dt_s``, into
    ``out`` (:class:`TickOutputs`). ``vel`` and ``trig`` ``(N, 4)`` are
    :func:`~uavlink.core.model.velocity` and :func:`~uavlink.core.model.axes_trig` of
    ``state`` (what :func:`velocities` gives); ``out.vel`` and ``out.trig`` receive those of
    ``out.state``, so each tick evaluates the trigonometry of the wind axes once.
    ``reference`` ``(3, 3)`` holds the rows ``p_0, v_0, u_0``; ``airframe`` is an
    :func:`airframe_constants`. Vehicles run in parallel; each writes only its own rows."""
    # The output arrays as locals: parfors mishandle writes through a tuple's attributes.
    law_out, inputs, achieved, flags, new_state, new_vel, new_trig = out
    dt_s = links.dt_s
    r = reference  # as an array: parallel loops cannot take a tuple of tuples
    first = links.first
    for i in numba.prange(state.shape[0]):
        _gather_links(i, links, samples)
        ref = Reference(
            (r[0, 0], r[0, 1], r[0, 2]), (r[1, 0], r[1, 1], r[1, 2]), (r[2, 0], r[2, 1], r[2, 2])
        )
        result = law.vehicle_law(
            (state[i, 0], state[i, 1], state[i, 2]), (vel[i, 0], vel[i, 1], vel[i, 2]),
            (offsets[i, 0], offsets[i, 1], offsets[i, 2]), ref, samples, first[i],
            first[i + 1], gains, obstacle_c, obstacle_r,
        )  # fmt: skip
        law_out[i, 0, 0], law_out[i, 0, 1], law_out[i, 0, 2] = result.u
        law_out[i, 1, 0], law_out[i, 1, 1], law_out[i, 1, 2] = result.u_G
        law_out[i, 2, 0], law_out[i, 2, 1], law_out[i, 2, 2] = result.u_O
        law_out[i, 3, 0], law_out[i, 3, 1], law_out[i, 3, 2] = result.u_R
        limited = result.limited
        s = (state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4], state[i, 5])
        u = (law_out[i, 0, 0], law_out[i, 0, 1], law_out[i, 0, 2])
        inv = inversion.invert_from_trig(
            u, s, (trig[i, 0], trig[i, 1], trig[i, 2], trig[i, 3]), airframe
        )
        inputs[i, 0], inputs[i, 1], inputs[i, 2] = inv.inputs
        achieved[i, 0], achieved[i, 1], achieved[i, 2] = inv.achieved
        flags[i] = inv.saturation | limited
        v_i = (vel[i, 0], vel[i, 1], vel[i, 2])
        stepped = model.step_from_velocity(s, v_i, inv.inputs, dt_s, airframe, substeps)
        for j in range(6):
            new_state[i, j] = stepped[j]
        _velocity_row(stepped, new_vel, new_trig, i)


@numba.njit
def _velocity_row(s: tuple, vel: FloatArray, trig: FloatArray, i: int) -> None:
    t = model.axes_trig(s)
    trig[i, 0], trig[i, 1], trig[i, 2], trig[i, 3] = t
    vel[i, 0], vel[i, 1], vel[i, 2] = model.velocity_from_trig(s[3], t)


@numba.njit(parallel=True)
def _velocities(state: FloatArray, vel: FloatArray, trig: FloatArray) -> None:
    """:func:`~uavlink.core.model.velocity` (Eqs. 1–3) and
    :func:`~uavlink.core.model.axes_trig` of every row of ``state`` ``(N, 6)``, into
    ``vel`` ``(N, 3)`` and ``trig`` ``(N, 4)``."""
    for i in numba.prange(state.shape[0]):
        s = (state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4], state[i, 5])
        _velocity_row(s, vel, trig, i)


# -- the batch engine's log payloads (json_records) ------------------------------------------

# The operations of a JSON template (json_records): each writes a literal, the next float,
# int, boolean (the next int > 0) or table entry (indexed by the next int), or ends a message.
JSON_LITERAL, JSON_FLOAT, JSON_INT, JSON_BOOL, JSON_TABLE, JSON_END = range(6)
# Integral floats below this magnitude are written as the integer and ".0", which is
# msgspec's shortest round-trip form of them (tests/unit/test_batch_log.py checks it).
JSON_INTEGRAL_LIMIT = 1e15


@numba.njit
def _write_int(out: NDArray[np.uint8], pos: int, value: int) -> int:
    if value < 0:
        out[pos] = 45  # "-"
        pos += 1
        value = -value
    digits = 1
    rest = value // 10
    while rest:
        digits += 1
        rest //= 10
    for d in range(digits - 1, -1, -1):
        out[pos + d] = 48 + value % 10
        value //= 10
    return pos + digits


@numba.njit
def _json_records(
    ops: IntArray, literals: NDArray[np.uint8], floats: FloatArray,
    integral: NDArray[np.bool_], float_json: NDArray[np.uint8], ints: IntArray,
    table: NDArray[np.uint8], table_ends: IntArray, gap: int, out: NDArray[np.uint8],
    ends: IntArray,
) -> int:  # fmt: skip
    """Messages of a JSON template into ``out``, each after ``gap`` bytes left free (for its
    record header); ``ends[m]``: the end of message ``m``. Returns how many.

    ``ops`` ``(K, 3)``: (operation, a, b) with ``JSON_LITERAL`` writing
    ``literals[a:b]``, ``JSON_FLOAT`` the next of ``floats`` (as the integer and ".0" where
    ``integral``, else the next number of ``float_json``, msgspec's JSON array of the other
    floats in order), ``JSON_INT`` the next of ``ints``, ``JSON_BOOL`` ``true`` if the next
    int is positive, else ``false``, ``JSON_TABLE`` entry ``i`` (the next int) of ``table``,
    ``table[table_ends[i - 1]:table_ends[i]]``, and ``JSON_END`` ending a message."""
    pos = gap
    nf = 0  # next float
    cursor = 1  # in float_json, after its "["
    ni = 0  # next int
    m = 0
    for k in range(ops.shape[0]):
        op = ops[k, 0]
        if op == 0:
            a, b = ops[k, 1], ops[k, 2]
            out[pos : pos + b - a] = literals[a:b]
            pos += b - a
        elif op == 1:
            if integral[nf]:
                pos = _write_int(out, pos, int(floats[nf]))
                out[pos] = 46  # "."
                out[pos + 1] = 48  # "0"
                pos += 2
            else:
                end = cursor
                while float_json[end] != 44 and float_json[end] != 93:  # "," "]"
                    end += 1
                out[pos : pos + end - cursor] = float_json[cursor:end]
                pos += end - cursor
                cursor = end + 1
            nf += 1
        elif op == 2:
            pos = _write_int(out, pos, ints[ni])
            ni += 1
        elif op == 3:
            if ints[ni] > 0:
                out[pos : pos + 4] = literals[ops[k, 1] : ops[k, 1] + 4]
                pos += 4
            else:
                out[pos : pos + 5] = literals[ops[k, 2] : ops[k, 2] + 5]
                pos += 5
            ni += 1
        elif op == 4:
            i = ints[ni]
            a = table_ends[i - 1] if i > 0 else 0
            b = table_ends[i]
            out[pos : pos + b - a] = table[a:b]
            pos += b - a
            ni += 1
        else:
            ends[m] = pos
            m += 1
            pos += gap
    return m


@numba.njit
def _splitmix64(x: np.uint64) -> np.uint64:
    z = x + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@numba.njit
def _skip_lost(
    s: IntArray,
    keys: IntArray,
    base: np.uint64,
    p_loss: FloatArray,
    oldest: IntArray,
    lost: IntArray,
) -> None:
    """:func:`uavlink.core.delay.choose_samples`' walk past lost samples, one link at a
    time: the sample of tick ``s[i]`` on link ``keys[i]`` is lost if its draw
    (:func:`uavlink.core.delay.hash_uniform`'s, with ``base`` = ``hash_base(seed,
    salt)``) is below ``p_loss[i]``; then the one before is tried, never before
    ``oldest``. In place, the same integer hash and comparisons as the numpy walk
    (``tests/unit/test_delay.py`` checks they agree)."""
    unit = 1.0 / (1 << 53)
    for i in range(s.shape[0]):
        p = p_loss[i]
        if not p > 0.0:
            continue
        mixed = _splitmix64(base ^ np.uint64(keys[i]))
        while s[i] >= oldest[i]:
            h = _splitmix64(mixed ^ np.uint64(s[i]))
            if np.float64(h >> np.uint64(11)) * unit >= p:
                break
            s[i] -= 1
            lost[i] += 1


@numba.njit
def _choose_links(
    tick: int,
    tau: FloatArray,
    period_s: float,
    keys: IntArray,
    base: np.uint64,
    p_loss: FloatArray,
    oldest: IntArray,
    initial: bool,
    s: IntArray,
    lost: IntArray,
) -> None:
    """:func:`uavlink.core.delay.choose_samples` link by link, into ``s`` (the sample tick
    chosen, −1: none) and ``lost``: the lag ``max(1, ⌈τ/Δt − 10⁻⁹⌉)``, the walk past lost
    samples (:func:`_skip_lost`), then the receiver's history (``oldest`` per link; tick 0
    with ``initial`` while that is 0). The same arithmetic as the numpy rule
    (``tests/unit/test_delay.py`` compares them)."""
    for i in range(tau.shape[0]):
        s[i] = tick - max(1, math.ceil(tau[i] / period_s - 1e-9))
        lost[i] = 0
    _skip_lost(s, keys, base, p_loss, oldest, lost)
    for i in range(tau.shape[0]):
        if s[i] < oldest[i]:
            s[i] = 0 if initial and oldest[i] == 0 else -1


@numba.njit
def _vehicle_step(
    state: tuple[float, float, float, float, float, float],
    inputs: tuple[float, float, float],
    dt_s: float,
    airframe: AirframeParams,
    substeps: int,
) -> tuple[float, float, float, float, float, float]:
    """:func:`uavlink.core.model.step` of one vehicle (RK4 of Eqs. 1–6 in ``substeps``, the
    inputs held and limited at the start): the SITL vehicle's physics tick, compiled. The
    state and inputs are tuples of floats (an int among them would compile another
    signature), the airframe :func:`airframe_constants`."""
    vel = model.velocity_from_trig(state[3], model.axes_trig(state))
    return model.step_from_velocity(state, vel, inputs, dt_s, airframe, substeps)


# Compiled with a cache that _enable_caching sets up on first use (not at import).
_DISPATCHERS: tuple[Any, ...] = (
    _gather_links, _vehicle_law, _agents_tick, _control_tick, _velocity_row, _velocities,
    _write_int, _json_records, _splitmix64, _skip_lost, _choose_links, _vehicle_step,
)  # fmt: skip


def _caching_on_first_call(dispatcher: Any) -> Any:
    """``dispatcher`` as a plain function that sets up the cache (:func:`_enable_caching`)
    before its first call, so that importing this module touches no file."""

    @functools.wraps(dispatcher.py_func)
    def call(*args: Any) -> Any:
        _enable_caching()
        return dispatcher(*args)

    return call


# The public kernels (arguments and results: the compiled functions' docstrings).
agents_tick = _caching_on_first_call(_agents_tick)
control_tick = _caching_on_first_call(_control_tick)
velocities = _caching_on_first_call(_velocities)
json_records = _caching_on_first_call(_json_records)
skip_lost = _caching_on_first_call(_skip_lost)
choose_links = _caching_on_first_call(_choose_links)
vehicle_step = _caching_on_first_call(_vehicle_step)
