"""Compiled control tick of the batch engine: Eqs. 11–23, 8–10 and 1–6 fused per vehicle.

The vectorised core (:mod:`uavlink.core.control`, :mod:`uavlink.core.inversion`,
:mod:`uavlink.core.dynamics`) makes one numpy pass per operation; at N = 10,000 a control tick
is ~150 such passes and costs ~20 ms, most of it in the array traffic. Here one compiled
loop (numba, parallel over vehicles on every core) evaluates, per vehicle:

1. the control law, :func:`vehicle_law` — the same expressions as
   :func:`uavlink.core.control.formation_law`, evaluated in the same order, so that the outputs
   are identical bit for bit (``tests/test_kernels.py`` checks it; ``uavlink verify``
   relies on it for batch logs, whose ``u`` it recomputes with the numpy law);
2. the inversion, :func:`uavlink.core.single.invert`, and
3. RK4, :func:`uavlink.core.single.step` — the scalar kernels the SITL vehicle runs in pure
   Python, compiled here unchanged (they are registered with numba below, so there is
   one copy of that maths for the vehicle and the batch engine).

Importing this module imports numba (~0.4 s) and touches nothing else: no file is read or
written and numba's configuration is left alone. The first call of a kernel sets up the
cache (:func:`cache_dir`, :func:`_enable_caching`) and compiles (~10 s, then cached). The
batch engine imports it when it starts.
"""

from __future__ import annotations

import collections
import hashlib
import math
import os
import threading
from functools import cache
from pathlib import Path
from typing import Any, NamedTuple, cast

import numba
import numpy as np
from numba.extending import register_jitable
from numpy.typing import NDArray

from uavlink.core import single
from uavlink.core.airframe import Airframe, AirframeParams
from uavlink.core.control import _MIN_DISTANCE_M, Gains
from uavlink.core.inversion import Saturation

__all__ = [
    "LawConstants",
    "LawInputs",
    "TickOutputs",
    "airframe_constants",
    "cache_dir",
    "control_tick",
    "is_cached",
    "vehicle_law",
    "velocities",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

for _fn in (
    single._hypot, single._clip, single.air_density, single.dynamic_pressure, single.drag,
    single.lift_max, single.level_trim, single.limit_inputs, single.axes_trig,
    single.velocity_from_trig, single.step_from_velocity, single._wind_axes,
    single._acceleration, single.invert_from_trig,
):  # fmt: skip
    register_jitable(_fn)

_ACCEL_NORM = int(Saturation.ACCEL_NORM)


@cache
def cache_dir() -> str:
    """Where compiled code is cached: one folder per version of the compiled sources.

    numba keys its cache on this file alone, so a change to :mod:`uavlink.core.single` (whose
    functions are compiled into these kernels) would leave stale machine code in use;
    hashing every source that is compiled in avoids that. ``UAVLINK_CACHE_DIR`` overrides
    the base folder (default ``$XDG_CACHE_HOME/uavlink`` or ``~/.cache/uavlink``). Computed
    on first call (it reads the sources), then fixed for the process.
    """
    return _cache_dir()


# every source whose functions are compiled into these kernels, relative to the package
_COMPILED_SOURCES = (
    "engines/compiled.py",
    "core/single.py",
    "core/dynamics.py",
    "core/inversion.py",
    "core/control.py",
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
    return any(Path(cache_dir()).glob("*/kernels.control_tick-*.nbi"))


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
# cannot read a dataclass); uavlink.single reads either through AirframeParams.
_namedtuple: Any = collections.namedtuple  # its fields come from Airframe, not a literal
_AirframeTuple = _namedtuple("AirframeConstants", Airframe.field_names())


def airframe_constants(airframe: Airframe) -> AirframeParams:
    """``airframe``'s numbers as the named tuple :func:`control_tick` takes."""
    return cast(
        AirframeParams,
        _AirframeTuple(*(float(getattr(airframe, name)) for name in Airframe.field_names())),
    )


class LawConstants(NamedTuple):
    """:class:`~uavlink.control.Gains` as numbers (the string options become 0/1 flags)."""

    alpha: float
    gamma: float
    k1: float
    sigma_m: float
    k_goal: float
    eta: float
    rho0_m: float
    n: float
    accel_limit_mps2: float
    goal_lookahead_s: float
    obstacles: bool
    compensate: bool

    @classmethod
    def of(cls, gains: Gains) -> LawConstants:
        return cls(
            gains.alpha, gains.gamma, gains.k1, gains.sigma_m, gains.k_goal, gains.eta,
            gains.rho0_m, gains.n, gains.accel_limit_mps2, gains.goal_lookahead_s,
            bool(gains.obstacles_enabled), gains.delay_compensation == "reference",
        )  # fmt: skip


class LawInputs(NamedTuple):
    """What the law reads in a tick besides the vehicles' own ``p`` and ``v``.

    ``offsets`` ``(N, 3)``: ``d_i``; ``p0``, ``v0``, ``u0`` ``(3,)``: the reference.
    Links, sorted by receiver (vehicle ``i``'s are ``start[i]:start[i + 1]``): ``sender``,
    ``sample_tick`` (the tick of the sample used, −1: none yet), ``link_offsets`` (the
    sender's ``d_j``), ``consensus_w``, ``collision_w`` (weights before the no-sample
    rule), ``desired_m`` (``d_ij``). ``ring`` ``(H, N, 6)``: every vehicle's ``[p, v]`` of
    tick ``s`` at row ``s mod H`` (:class:`uavlink.core.delay.DelayBuffer`). A sample's age is
    ``(tick − s) dt_s``. ``obstacle_c`` ``(M, 3)``, ``obstacle_r`` ``(M,)``.
    """

    offsets: FloatArray
    p0: FloatArray
    v0: FloatArray
    u0: FloatArray
    start: IntArray
    sender: IntArray
    sample_tick: IntArray
    link_offsets: FloatArray
    consensus_w: FloatArray
    collision_w: FloatArray
    desired_m: FloatArray
    ring: FloatArray
    tick: int
    dt_s: float
    obstacle_c: FloatArray
    obstacle_r: FloatArray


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
def _norm(x: float, y: float, z: float) -> float:
    return math.sqrt(x * x + y * y + z * z)


@numba.njit
def _vehicle_law(
    i: int, p: FloatArray, v: FloatArray, x: LawInputs, law: LawConstants, out: FloatArray
) -> int:
    """Eq. 11 for vehicle ``i``, whose position is ``p[i, :3]`` (see
    :func:`uavlink.core.control.formation_law`, whose operation order this follows term by
    term), from ``x`` (:class:`LawInputs`). Writes ``u, u_G, u_O, u_R`` into ``out``
    ``(4, 3)``; returns the :data:`Saturation.ACCEL_NORM` flag or 0."""
    offsets, p0, v0, u0, ring = x.offsets, x.p0, x.v0, x.u0, x.ring
    link_offsets, obstacle_c, obstacle_r = x.link_offsets, x.obstacle_c, x.obstacle_r
    px, py, pz = p[i, 0], p[i, 1], p[i, 2]
    vx, vy, vz = v[i, 0], v[i, 1], v[i, 2]
    ox, oy, oz = offsets[i, 0], offsets[i, 1], offsets[i, 2]
    gx, gy, gz = p0[0] + ox, p0[1] + oy, p0[2] + oz  # goal = p_0 + d_i
    rx, ry, rz = px - ox, py - oy, pz - oz  # p_i − d_i
    cx = cy = cz = 0.0  # Eq. 23 consensus sum
    kx = ky = kz = 0.0  # Eq. 21 collision sum
    gamma = law.gamma
    history = ring.shape[0]
    for e in range(x.start[i], x.start[i + 1]):
        s = x.sample_tick[e]
        has = 1.0 if s >= 0 else 0.0
        slot, j = max(s, 0) % history, x.sender[e]
        tx, ty, tz = ring[slot, j, 0], ring[slot, j, 1], ring[slot, j, 2]
        if law.compensate:
            age = (x.tick - s) * x.dt_s
            tx, ty, tz = tx + age * v0[0], ty + age * v0[1], tz + age * v0[2]
        w = x.consensus_w[e] * has
        cx += w * ((tx - link_offsets[e, 0]) - rx + gamma * (ring[slot, j, 3] - vx))
        cy += w * ((ty - link_offsets[e, 1]) - ry + gamma * (ring[slot, j, 4] - vy))
        cz += w * ((tz - link_offsets[e, 2]) - rz + gamma * (ring[slot, j, 5] - vz))
        ex, ey, ez = tx - px, ty - py, tz - pz
        rho = max(_norm(ex, ey, ez), _MIN_DISTANCE_M)
        coeff = 0.0
        if rho < law.sigma_m:
            coeff = -law.k1 * (rho - x.desired_m[e]) * (rho - law.sigma_m) / (rho * rho)
        wc = (x.collision_w[e] * has) * coeff
        kx += wc * ex
        ky += wc * ey
        kz += wc * ez
    alpha = law.alpha
    nx = u0[0] - alpha * ((rx - p0[0]) + gamma * (vx - v0[0]))
    ny = u0[1] - alpha * ((ry - p0[1]) + gamma * (vy - v0[1]))
    nz = u0[2] - alpha * ((rz - p0[2]) + gamma * (vz - v0[2]))
    look = law.goal_lookahead_s
    ax, ay, az = gx + look * v0[0], gy + look * v0[1], gz + look * v0[2]  # p_g
    ugx = ugy = ugz = 0.0
    if law.k_goal != 0.0:
        ugx, ugy, ugz = law.k_goal * (ax - px), law.k_goal * (ay - py), law.k_goal * (az - pz)
    uox = uoy = uoz = 0.0
    if len(obstacle_r) > 0 and law.obstacles:  # Eqs. 14–16 (control.obstacle_field)
        tgx, tgy, tgz = ax - px, ay - py, az - pz
        rho_g = _norm(tgx, tgy, tgz)
        scale_g = max(rho_g, _MIN_DISTANCE_M)
        egx, egy, egz = tgx / scale_g, tgy / scale_g, tgz / scale_g
        rg_n = rho_g**law.n  # libm pow, as control._power
        rg_n1 = (rho_g if rho_g > _MIN_DISTANCE_M else _MIN_DISTANCE_M) ** (law.n - 1.0)
        c2 = 0.5 * law.n * law.eta
        for m in range(len(obstacle_r)):
            dx = px - obstacle_c[m, 0]
            dy = py - obstacle_c[m, 1]
            dz = pz - obstacle_c[m, 2]
            dist = max(_norm(dx, dy, dz), _MIN_DISTANCE_M)
            rho = max(dist - obstacle_r[m], _MIN_DISTANCE_M)
            inv = 1.0 / rho - 1.0 / law.rho0_m if rho <= law.rho0_m else 0.0
            f1 = law.eta * inv * rg_n / (rho * rho)
            f2 = c2 * (inv * inv) * rg_n1
            tx = f1 * (dx / dist) + f2 * egx
            ty = f1 * (dy / dist) + f2 * egy
            tz = f1 * (dz / dist) + f2 * egz
            uox, uoy, uoz = uox + tx, uoy + ty, uoz + tz  # from +0.0, as numpy's sum
    # Formation keeping limited to accel_limit; collision and obstacle terms on top.
    fx, fy, fz = ugx + cx + nx, ugy + cy + ny, ugz + cz + nz
    norm = _norm(fx, fy, fz)
    limit = law.accel_limit_mps2
    scale = limit / norm if norm > limit else 1.0
    out[0, 0] = fx * scale + kx + uox
    out[0, 1] = fy * scale + ky + uoy
    out[0, 2] = fz * scale + kz + uoz
    out[1, 0], out[1, 1], out[1, 2] = ugx, ugy, ugz
    out[2, 0], out[2, 1], out[2, 2] = uox, uoy, uoz
    out[3, 0], out[3, 1], out[3, 2] = kx + cx + nx, ky + cy + ny, kz + cz + nz
    return _ACCEL_NORM if norm > limit else 0


@numba.njit(parallel=True)
def _control_tick(
    state: FloatArray,
    vel: FloatArray,
    trig: FloatArray,
    x: LawInputs,
    law: LawConstants,
    airframe: AirframeParams,
    substeps: int,
    out: TickOutputs,
) -> None:
    """One control tick of every vehicle: law, inversion and RK4 over ``x.dt_s``, into
    ``out`` (:class:`TickOutputs`). ``vel`` and ``trig`` ``(N, 4)`` are
    :func:`~uavlink.single.velocity` and :func:`~uavlink.single.axes_trig` of ``state``
    (what :func:`velocities` gives); ``out.vel`` and ``out.trig`` receive those of
    ``out.state``, so each tick evaluates the trigonometry of the wind axes once.
    ``airframe`` is an :func:`airframe_constants`. Vehicles run in parallel; each writes
    only its own rows."""
    # The output arrays as locals: parfors mishandle writes through a tuple's attributes.
    law_out, inputs, achieved, flags, new_state, new_vel, new_trig = out
    dt_s = x.dt_s
    for i in numba.prange(state.shape[0]):
        limited = _vehicle_law(i, state, vel, x, law, law_out[i])
        s = (state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4], state[i, 5])
        u = (law_out[i, 0, 0], law_out[i, 0, 1], law_out[i, 0, 2])
        inv = single.invert_from_trig(
            u, s, (trig[i, 0], trig[i, 1], trig[i, 2], trig[i, 3]), airframe
        )
        inputs[i, 0], inputs[i, 1], inputs[i, 2] = inv.inputs
        achieved[i, 0], achieved[i, 1], achieved[i, 2] = inv.achieved
        flags[i] = inv.saturation | limited
        v_i = (vel[i, 0], vel[i, 1], vel[i, 2])
        stepped = single.step_from_velocity(s, v_i, inv.inputs, dt_s, airframe, substeps)
        for j in range(6):
            new_state[i, j] = stepped[j]
        _velocity_row(stepped, new_vel, new_trig, i)


@numba.njit
def _velocity_row(s: tuple, vel: FloatArray, trig: FloatArray, i: int) -> None:
    t = single.axes_trig(s)
    trig[i, 0], trig[i, 1], trig[i, 2], trig[i, 3] = t
    vel[i, 0], vel[i, 1], vel[i, 2] = single.velocity_from_trig(s[3], t)


@numba.njit(parallel=True)
def _velocities(state: FloatArray, vel: FloatArray, trig: FloatArray) -> None:
    """:func:`~uavlink.single.velocity` (Eqs. 1–3) and :func:`~uavlink.single.axes_trig`
    of every row of ``state`` ``(N, 6)``, into ``vel`` ``(N, 3)`` and ``trig`` ``(N, 4)``."""
    for i in numba.prange(state.shape[0]):
        s = (state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4], state[i, 5])
        _velocity_row(s, vel, trig, i)


# Compiled with a cache that _enable_caching sets up on first use (not at import).
_DISPATCHERS: tuple[Any, ...] = (_norm, _vehicle_law, _control_tick, _velocity_row, _velocities)


def vehicle_law(
    i: int, p: FloatArray, v: FloatArray, x: LawInputs, law: LawConstants, out: FloatArray
) -> int:
    """Eq. 11 for vehicle ``i`` (compiled; see :func:`_vehicle_law`): writes ``u, u_G,
    u_O, u_R`` into ``out`` ``(4, 3)``; returns the :data:`Saturation.ACCEL_NORM` flag or 0."""
    _enable_caching()
    return int(_vehicle_law(i, p, v, x, law, out))


def control_tick(
    state: FloatArray,
    vel: FloatArray,
    trig: FloatArray,
    x: LawInputs,
    law: LawConstants,
    airframe: AirframeParams,
    substeps: int,
    out: TickOutputs,
) -> None:
    """One control tick of every vehicle (compiled; see :func:`_control_tick`)."""
    _enable_caching()
    _control_tick(state, vel, trig, x, law, airframe, substeps, out)


def velocities(state: FloatArray, vel: FloatArray, trig: FloatArray) -> None:
    """Velocities and wind-axis trigonometry of every row (compiled; see :func:`_velocities`)."""
    _enable_caching()
    _velocities(state, vel, trig)
