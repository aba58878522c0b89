"""Delay profiles, loss and the sample selection rule (docs/delay.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavlink.core.delay import (
    DelayBuffer,
    DelayProfile,
    LinkDelays,
    choose_samples,
    hash_uniform,
    link_keys,
    loss_base,
)

DT = 0.02


def test_constant_delay_picks_the_sample_tau_old_and_never_the_current_one() -> None:
    keys = link_keys(np.array([1, 2]), np.array([2, 1]))
    choice = choose_samples(100, np.array([0.5, 0.0]), DT, keys, seed=0, loss=0.0)
    assert choice.sample_tick.tolist() == [75, 99]  # τ = 0 is raised to one period
    early = choose_samples(10, np.array([0.5, 0.5]), DT, keys, seed=0, loss=0.0)
    assert early.sample_tick.tolist() == [-1, -1]  # nothing old enough yet


def test_non_integer_delay_rounds_to_the_newest_sample_at_or_before_t_minus_tau() -> None:
    keys = link_keys(np.array([1]), np.array([2]))
    # τ = 0.51 s → t − τ = k Δt − 25.5 Δt: the newest sample at or before is k − 26.
    assert choose_samples(100, np.array([0.51]), DT, keys, 0, 0.0).sample_tick.tolist() == [74]
    assert choose_samples(100, np.array([0.5]), DT, keys, 0, 0.0).sample_tick.tolist() == [75]


def test_loss_skips_to_older_samples_deterministically() -> None:
    keys = link_keys(np.arange(1, 201), np.full(200, 300))
    tau = np.full(200, 0.1)
    a = choose_samples(500, tau, DT, keys, seed=3, loss=0.3, oldest_tick=400)
    b = choose_samples(500, tau, DT, keys, seed=3, loss=0.3, oldest_tick=400)
    np.testing.assert_array_equal(a.sample_tick, b.sample_tick)
    assert (a.sample_tick == 495 - a.lost).all()
    assert 0.2 < (a.lost > 0).mean() < 0.4  # ≈ loss
    c = choose_samples(500, tau, DT, keys, seed=4, loss=0.3, oldest_tick=400)
    assert (a.lost != c.lost).any()  # another seed, other losses


def test_a_loss_per_link_draws_what_one_loss_for_all_draws() -> None:
    keys = link_keys(np.arange(1, 201), np.full(200, 300))
    tau = np.full(200, 0.1)
    one = choose_samples(500, tau, DT, keys, seed=3, loss=0.3, oldest_tick=400)
    each = choose_samples(500, tau, DT, keys, seed=3, loss=np.full(200, 0.3), oldest_tick=400)
    np.testing.assert_array_equal(one.sample_tick, each.sample_tick)
    np.testing.assert_array_equal(one.lost, each.lost)
    half = np.where(np.arange(200) < 100, 0.3, 0.0)  # links 100-199 lose nothing
    mixed = choose_samples(500, tau, DT, keys, seed=3, loss=half, oldest_tick=400)
    np.testing.assert_array_equal(mixed.lost[:100], one.lost[:100])
    assert (mixed.lost[100:] == 0).all() and (mixed.sample_tick[100:] == 495).all()


def test_loss_never_reaches_past_the_history() -> None:
    keys = link_keys(np.arange(1, 50), np.full(49, 99))
    choice = choose_samples(10, np.full(49, 0.02), DT, keys, seed=1, loss=0.95, oldest_tick=5)
    assert ((choice.sample_tick >= 5) | (choice.sample_tick == -1)).all()
    assert (choice.sample_tick == -1).any()


def test_hash_uniform_is_uniform_and_counter_based() -> None:
    keys = np.arange(100_000)
    u = hash_uniform(7, 11, keys, 5)
    assert 0.0 <= u.min() and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01
    assert hash_uniform(7, 11, keys[123:124], 5)[0] == u[123]  # same draw alone or in a batch


def test_sinusoid_profile_stays_in_its_band_with_per_link_phase() -> None:
    keys = link_keys(np.array([1, 2, 3]), np.array([2, 3, 1]))
    delays = LinkDelays(
        DelayProfile("sinusoid", tau_s=0.5, amplitude_s=0.2, period_s=10.0), keys, 5, DT
    )
    taus = np.array([delays.advance(k) for k in range(1000)])
    assert taus.min() >= 0.3 - 1e-12
    assert taus.max() <= 0.7 + 1e-12
    assert not np.allclose(taus[:, 0], taus[:, 1])  # phases differ per link


def test_random_walk_is_bounded_and_reproducible_per_link() -> None:
    prof = DelayProfile("random-walk", tau_s=0.5, walk_std_s=0.5, min_s=0.2, max_s=0.9)
    keys = link_keys(np.array([1, 2, 3, 4]), np.array([2, 1, 4, 3]))
    whole = LinkDelays(prof, keys, 9, DT)
    taus = np.array([whole.advance(k).copy() for k in range(3000)])
    assert taus.min() >= 0.2 and taus.max() <= 0.9
    assert taus.std() > 0.05
    # an agent that only tracks link 2 draws exactly the same sequence
    alone = LinkDelays(prof, keys[2:3], 9, DT)
    np.testing.assert_array_equal(np.array([alone.advance(k)[0] for k in range(3000)]), taus[:, 2])
    with pytest.raises(ValueError, match="expected tick"):
        alone.advance(5)


def test_trace_profile_interpolates_and_holds() -> None:
    prof = DelayProfile("trace", trace=((0.0, 0.1), (10.0, 1.1)))
    delays = LinkDelays(prof, link_keys(np.array([1]), np.array([2])), 0, DT)
    taus = [delays.advance(k)[0] for k in range(1000)]
    assert taus[0] == pytest.approx(0.1)
    assert taus[250] == pytest.approx(0.6)  # t = 5 s
    assert taus[999] == pytest.approx(1.1)
    assert prof.max_delay_s() == pytest.approx(1.1)


def test_delay_buffer_returns_what_was_pushed() -> None:
    buf = DelayBuffer(3, history=4)
    for k in range(10):
        buf.push(k, np.full((3, 6), float(k)))
    assert buf.oldest == 6
    out = buf.gather(np.array([9, 6, 7]), np.array([0, 1, 2]))
    assert out[:, 0].tolist() == [9.0, 6.0, 7.0]


# Box–Muller on 53-bit uniforms: |N| ≤ √(−2 ln 2⁻⁵³), so a random-walk step is at most
# walk_std_s √Δt · 8.572 (reflection never lengthens a step). paper-fig6-tvd rests on it
# for its |τ̇| ≤ 0.5 (docs/delay.md).
WALK_NORMAL_BOUND = math.sqrt(-2.0 * math.log(2.0**-53))


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    walk_std=st.floats(0.001, 2.0),
    lo=st.floats(0.0, 0.4),
    width=st.floats(0.0, 1.0),
)
def test_random_walk_steps_are_bounded_so_is_its_rate(
    seed: int, walk_std: float, lo: float, width: float
) -> None:
    prof = DelayProfile(
        "random-walk", tau_s=lo + width / 2, walk_std_s=walk_std, min_s=lo, max_s=lo + width
    )
    delays = LinkDelays(prof, link_keys(np.arange(1, 9), np.arange(2, 10)), seed, DT)
    taus = np.array([delays.advance(k).copy() for k in range(400)])
    assert taus.min() >= lo and taus.max() <= lo + width + 1e-12
    rate = np.abs(np.diff(taus, axis=0)).max() / DT
    assert rate <= walk_std * WALK_NORMAL_BOUND / math.sqrt(DT) * (1 + 1e-12)


def test_before_the_first_sample_is_due_a_link_uses_the_initial_state() -> None:
    """paper-notes «Before the first sample»: τ = 0.5 s (25 ticks). Before tick 25 every
    link uses tick 0 with ``initial`` (``before_start = "initial"``) and none without;
    from tick 25 on both choose the same, and a loss never skips past tick 0 onto "none"."""
    keys = np.arange(4, dtype=np.int64)
    tau = np.full(4, 0.5)
    for tick in range(40):
        with_initial = choose_samples(tick, tau, 0.02, keys, 7, 0.0, 0, initial=True)
        without = choose_samples(tick, tau, 0.02, keys, 7, 0.0, 0)
        if tick < 25:
            assert (with_initial.sample_tick == 0).all() and (without.sample_tick == -1).all()
        else:
            assert (with_initial.sample_tick == without.sample_tick).all()
            assert (without.sample_tick == tick - 25).all()
    lossy = [choose_samples(k, tau, 0.02, keys, 7, 0.9, 0, initial=True) for k in range(25, 60)]
    assert all((c.sample_tick >= 0).all() for c in lossy)
    assert any((c.sample_tick == 0).any() and c.lost.max() > 0 for c in lossy)
    beyond = choose_samples(200, tau, 0.02, keys, 7, 0.9, 150, initial=True)
    assert set(beyond.sample_tick.tolist()) <= {-1, *range(150, 176)}  # history, or none


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 2**40),
    st.integers(0, 10_000),
    st.lists(
        st.tuples(
            st.integers(1, 2**20 - 1),
            st.integers(1, 2**20 - 1),
            st.floats(0.0, 1.0),
            st.floats(0.02, 3.0),
        ),
        min_size=1,
        max_size=40,
    ),
    st.integers(0, 200),
    st.booleans(),
)
def test_the_compiled_walk_past_lost_samples_is_numpys(
    seed: int, tick: int, links: list[tuple[int, int, float, float]], history: int, initial: bool
) -> None:
    """Both engines pass the compiled walk (``skip_lost``); it picks the ticks and counts
    the losses numpy's does, link for link, whatever the loss (0 to 1 included). So does
    the agents' whole rule compiled (``choose_links``), with a history per link."""
    from uavlink.control.compiled import choose_links, skip_lost

    keys = link_keys(np.array([r for r, _, _, _ in links]), np.array([s for _, s, _, _ in links]))
    loss = np.array([p for _, _, p, _ in links])
    tau = np.array([t for _, _, _, t in links])
    oldest = max(0, tick - history)
    numpy_walk = choose_samples(tick, tau, DT, keys, seed, loss, oldest, initial)
    compiled = choose_samples(tick, tau, DT, keys, seed, loss, oldest, initial, skip_lost)
    assert compiled.sample_tick.tolist() == numpy_walk.sample_tick.tolist()
    assert compiled.lost.tolist() == numpy_walk.lost.tolist()
    per_link = np.array([max(0, oldest - 7 * (e % 3)) for e in range(len(links))])
    numpy_rule = choose_samples(tick, tau, DT, keys, seed, loss, per_link, initial)
    chosen, lost = np.empty(len(keys), dtype=np.int64), np.empty(len(keys), dtype=np.int64)
    choose_links(tick, tau, DT, keys, loss_base(seed), loss, per_link, initial, chosen, lost)
    assert chosen.tolist() == numpy_rule.sample_tick.tolist()
    assert lost.tolist() == numpy_rule.lost.tolist()
