"""Communication delay and loss per link (docs/delay.md): τ(t) profiles and delay buffers.

Randomness is counter-based: every draw is a hash of ``(seed, link, tick)``, so the batch
engine (all links at once) and a formation agent (only its own incoming links, in its
own process) draw exactly the same delays and losses, whatever the evaluation order.

Selection rule (docs/paper-notes.md, "Delay and loss"): at tick ``k`` (time
``t_k = k Δt``) a receiver uses the newest sample of the sender stamped at or before
``t_k − τ(t_k)`` that was not lost, and never one younger than one control period
(``s ≤ k − 1``). Before a link's first sample is due (``s < 0``), it uses the sender's
sample of tick 0, its initial state, which stands for the history before ``t = 0``
(``before_start = "initial"``, the default: the delay equation's initial function
``x_j(t) = x_j(0)`` for ``t ≤ 0``; docs/paper-notes.md, "Before the first sample"), or
none (``"none"``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BEFORE_START",
    "DELAY_PROFILES",
    "DelayBuffer",
    "DelayProfile",
    "LinkDelays",
    "SampleChoice",
    "choose_samples",
    "hash_uniform",
    "history_ticks",
    "link_keys",
    "loss_base",
    "memoryless_tau",
    "min_delay_s",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

DELAY_PROFILES = ("constant", "sinusoid", "random-walk", "trace")
BEFORE_START = ("initial", "none")
_M64 = (1 << 64) - 1
_SALT_WALK = 0x5741_4C4B
_SALT_LOSS = 0x4C4F_5353
_SALT_PHASE = 0x5048_4153


def _splitmix64(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


@functools.lru_cache(maxsize=256)
def hash_base(seed: int, salt: int) -> np.uint64:
    """The first stage of :func:`hash_uniform`'s hash, from ``(seed, salt)`` alone (kept:
    an agent asks for its loss draws' every tick, and numpy's call on one element costs
    more than the rule's compiled work at a few links)."""
    return _splitmix64(np.array([(seed * 0x100000001B3 + salt) & _M64], dtype=np.uint64))[0]


def loss_base(seed: int) -> np.uint64:
    """:func:`hash_base` of the loss draws of ``seed``'s links (what the compiled rule,
    :func:`uavlink.control.compiled.choose_links`, takes)."""
    return hash_base(seed, _SALT_LOSS)


def hash_uniform(seed: int, salt: int, keys: IntArray, counter: IntArray | int) -> FloatArray:
    """Uniform draws in [0, 1) from ``(seed, salt, key, counter)``; broadcasts keys/counter."""
    base = hash_base(seed, salt)
    k = np.asarray(keys, dtype=np.int64).astype(np.uint64)
    c = np.asarray(counter, dtype=np.int64).astype(np.uint64)
    h = _splitmix64(_splitmix64(base ^ k) ^ c)
    return np.asarray((h >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53)))


def link_keys(receiver_ids: IntArray, sender_ids: IntArray) -> IntArray:
    """A stable integer per directed link, from vehicle ids (not array indices)."""
    return np.asarray(receiver_ids, dtype=np.int64) * (1 << 20) + np.asarray(
        sender_ids, dtype=np.int64
    )


@dataclass(frozen=True, slots=True)
class DelayProfile:
    """τ(t) of every link, plus a per-sample loss probability.

    ``constant``: τ = ``tau_s``. ``sinusoid``: ``tau_s + amplitude_s sin(2π t / period_s
    + φ_link)`` with a seeded phase per link. ``random-walk``: starts at ``tau_s``, moves by
    ``walk_std_s · √Δt · N(0, 1)`` per tick, reflected into ``[min_s, max_s]``. ``trace``:
    piecewise-linear in ``trace`` = ((t, τ), ...), held past its ends. τ is never below one
    control period (the engine raises it). ``before_start``: what a link uses before its
    first sample is due (module docstring): ``"initial"``, the sender's tick-0 sample, or
    ``"none"``.
    """

    kind: str = "constant"
    tau_s: float = 0.5
    amplitude_s: float = 0.0
    period_s: float = 10.0
    walk_std_s: float = 0.1
    min_s: float = 0.0
    max_s: float = 2.0
    trace: tuple[tuple[float, float], ...] = ()
    loss: float = 0.0
    before_start: str = "initial"

    @property
    def initial_history(self) -> bool:
        """Does the sender's tick-0 sample stand for a link's history before its first
        sample is due (``before_start = "initial"``; :func:`choose_samples`' ``initial``)?"""
        return self.before_start == "initial"

    def max_delay_s(self) -> float:
        """Upper bound of τ(t) over all time (sizes the delay buffers)."""
        if self.kind == "constant":
            return self.tau_s
        if self.kind == "sinusoid":
            return self.tau_s + abs(self.amplitude_s)
        if self.kind == "random-walk":
            return self.max_s
        return max((tau for _, tau in self.trace), default=self.tau_s)


def min_delay_s(profile: DelayProfile) -> float:
    """A lower bound of τ(t) over all time and links (before the engine raises τ to one
    period): how old, at least, every neighbour sample an agent uses is."""
    if profile.kind == "constant":
        return profile.tau_s
    if profile.kind == "sinusoid":
        return profile.tau_s - abs(profile.amplitude_s)
    if profile.kind == "random-walk":
        return min(profile.min_s, profile.tau_s)
    return min((tau for _, tau in profile.trace), default=profile.tau_s)


def history_ticks(profile: DelayProfile, period_s: float) -> int:
    """How many ticks of samples a receiver keeps: enough for the largest delay, plus 64
    older ones when samples can be lost (the selection skips lost samples toward older
    ones; 64 bounds that search), else one."""
    lookback = int(np.ceil(max(profile.max_delay_s(), period_s) / period_s)) + 1
    return lookback + (64 if profile.loss > 0 else 1)


@dataclass
class LinkDelays:
    """τ(t_k) of a set of links, advanced tick by tick (the random walk has memory).

    ``keys`` from :func:`link_keys`; call :meth:`advance` once per tick, in order.
    """

    profile: DelayProfile
    keys: IntArray
    seed: int
    period_s: float
    tau: FloatArray = field(init=False)
    tick: int = field(init=False, default=-1)

    _phase: FloatArray = field(init=False)  # the sinusoid's per-link phase (rad)

    def __post_init__(self) -> None:
        self.tau = np.full(len(self.keys), self.profile.tau_s, dtype=np.float64)
        if self.profile.kind == "random-walk":
            self.tau = np.clip(self.tau, self.profile.min_s, self.profile.max_s)
        # each link's seeded phase, drawn once (used by the sinusoid only)
        self._phase = 2.0 * math.pi * hash_uniform(self.seed, _SALT_PHASE, self.keys, 0)

    @property
    def phase(self) -> FloatArray:
        """Each link's seeded phase (rad), what :func:`memoryless_tau` takes."""
        return self._phase

    @property
    def memoryless(self) -> bool:
        """τ at a tick is a function of the tick alone (every profile but the random walk):
        these links can be advanced with others (:func:`memoryless_tau`, :meth:`took`)."""
        return self.profile.kind != "random-walk"

    def _next(self, tick: int) -> None:
        if tick != self.tick + 1:
            raise ValueError(f"LinkDelays.advance: expected tick {self.tick + 1}, got {tick}")
        self.tick = tick

    def took(self, tick: int, tau: FloatArray) -> None:
        """Advance to ``tick`` (= previous tick + 1) with ``tau``, these links' part of a
        :func:`memoryless_tau` evaluated over more links: what :meth:`advance` gives."""
        if not self.memoryless:
            raise ValueError("LinkDelays.took: the random walk advances on its own")
        self._next(tick)
        self.tau = tau

    def advance(self, tick: int) -> FloatArray:
        """τ at tick ``tick`` (= previous tick + 1), not yet raised to one period."""
        self._next(tick)
        prof = self.profile
        t = tick * self.period_s
        if self.memoryless:
            self.tau = memoryless_tau(prof, self._phase, t)
        elif tick > 0:
            u1 = hash_uniform(self.seed, _SALT_WALK, self.keys, 2 * tick)
            u2 = hash_uniform(self.seed, _SALT_WALK, self.keys, 2 * tick + 1)
            normal = np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * math.pi * u2)  # Box–Muller
            self.tau = _reflect(
                self.tau + prof.walk_std_s * math.sqrt(self.period_s) * normal,
                prof.min_s,
                prof.max_s,
            )
        return self.tau


def memoryless_tau(profile: DelayProfile, phase: FloatArray, t: float) -> FloatArray:
    """τ(t) of links with the seeded ``phase`` (:attr:`LinkDelays.phase`) under a profile
    without memory (any but the random walk), link by link: elementwise arithmetic, so a
    link's τ has the same bits whichever links are evaluated with it."""
    if profile.kind == "sinusoid":
        return np.asarray(
            profile.tau_s
            + profile.amplitude_s * np.sin(2.0 * math.pi * t / profile.period_s + phase)
        )
    if profile.kind == "trace":
        times = np.array([p[0] for p in profile.trace])
        values = np.array([p[1] for p in profile.trace])
        return np.full(len(phase), float(np.interp(t, times, values)))
    return np.full(len(phase), profile.tau_s)


def _reflect(x: FloatArray, lo: float, hi: float) -> FloatArray:
    width = hi - lo
    if width <= 0:
        return np.full_like(x, lo)
    y = np.mod(x - lo, 2.0 * width)
    return np.asarray(lo + np.where(y > width, 2.0 * width - y, y))


# (s, keys, hash base, p_loss, oldest tick, lost), per link: moves each s[i] past its lost
# samples and counts them in lost[i], in place (choose_samples' loop, one link at a time)
SkipLost = Callable[[IntArray, IntArray, np.uint64, FloatArray, IntArray, IntArray], None]


@dataclass(frozen=True, slots=True)
class SampleChoice:
    """Which sender sample each link uses at a tick: its tick (−1: none yet), lost count."""

    sample_tick: IntArray
    lost: IntArray


def choose_samples(
    tick: int,
    tau_s: FloatArray,
    period_s: float,
    keys: IntArray,
    seed: int,
    loss: float | FloatArray,
    oldest_tick: int | IntArray = 0,
    initial: bool = False,
    skip_lost: SkipLost | None = None,
) -> SampleChoice:
    """The selection rule of the module docstring, vectorised over links.

    A sample stamped at tick ``s`` on a link is lost with probability ``loss`` (one for
    every link, or one per link) (``hash(seed, link, s)``); lost samples are skipped toward
    older ones, but never past ``oldest_tick`` (the receiver's history; one for every link,
    or one per link), where the link reports no sample (−1). With ``initial``, a link whose chosen tick is before the start
    (``s < 0``) uses tick 0 (``before_start = "initial"``). ``skip_lost``: the walk past
    lost samples compiled (:data:`uavlink.control.compiled.skip_lost`, what both engines
    pass: the same draws and ticks, ~2 µs instead of ~60 µs for 23 links), else numpy's.
    """
    lag = np.maximum(1, np.ceil(np.asarray(tau_s) / period_s - 1e-9).astype(np.int64))
    s = tick - lag
    lost = np.zeros(len(s), dtype=np.int64)
    p_loss = np.broadcast_to(np.asarray(loss, dtype=np.float64), s.shape)
    oldest = np.broadcast_to(np.asarray(oldest_tick, dtype=np.int64), s.shape)
    if skip_lost is not None and (p_loss > 0.0).any():
        skip_lost(s, np.asarray(keys, dtype=np.int64), hash_base(seed, _SALT_LOSS),
                  np.ascontiguousarray(p_loss), np.ascontiguousarray(oldest), lost)  # fmt: skip
    elif (p_loss > 0.0).any():
        pending = s >= oldest_tick
        while pending.any():
            gone = np.zeros(len(s), dtype=bool)
            gone[pending] = (
                hash_uniform(seed, _SALT_LOSS, keys[pending], s[pending]) < p_loss[pending]
            )
            s = np.where(gone, s - 1, s)
            lost += gone
            pending = gone & (s >= oldest_tick)
    s = np.where(s >= oldest, s, np.where(initial & (oldest == 0), 0, -1))
    return SampleChoice(sample_tick=s, lost=lost)


class DelayBuffer:
    """Ring buffer of every vehicle's published ``[p, v]`` samples, by tick (batch engine).

    ``history`` ticks are kept; ``gather(ticks, senders)`` returns the samples ``(E, 6)``.
    """

    def __init__(self, n_vehicles: int, history: int) -> None:
        self._data = np.zeros((history, n_vehicles, 6))
        self._history = history
        self.newest = -1

    @property
    def data(self) -> FloatArray:
        """The ring ``(history, N, 6)``: tick ``s``'s samples are row ``s mod history``."""
        return self._data

    @property
    def oldest(self) -> int:
        return max(0, self.newest - self._history + 1)

    def push(self, tick: int, samples: FloatArray) -> None:
        self._data[tick % self._history] = samples
        self.newest = tick

    def gather(self, ticks: IntArray, senders: IntArray) -> FloatArray:
        return self._data[np.maximum(ticks, 0) % self._history, senders]
