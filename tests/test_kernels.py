"""The batch engine's compiled tick (uavlink.kernels) against the maths it compiles.

Three claims: the compiled control law is :func:`formation_law` bit for bit (``uavlink
verify`` recomputes batch logs' ``u`` with the numpy law); the compiled inversion and RK4
are the interpreted scalar kernels of :mod:`uavlink.single` bit for bit (compilation
changes no arithmetic); and an engine run flies what the vectorised core flies.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from maths_helpers import random_states

from uavlink import dynamics, inversion, kernels, single
from uavlink.airframe import load_airframe
from uavlink.batch import BatchEngine
from uavlink.control import Gains, NeighbourSamples, formation_law
from uavlink.delay import choose_samples
from uavlink.scenario import load_scenario
from uavlink.topology import links, named_graph


def _law_inputs(rng: np.random.Generator, n: int, graph: str, n_obstacles: int) -> dict:
    recv, send = links(named_graph(graph if n >= 3 else "complete", n))
    e = len(recv)
    p = rng.normal(0.0, 300.0, (n, 3))
    offsets = rng.normal(0.0, 100.0, (n, 3))
    history, tick = 30, 40
    ring = rng.normal(0.0, 1.0, (history, n, 6)) * [300, 300, 300, 60, 60, 60]
    # Some links without a sample yet (−1), as at the start of a run.
    sample_tick = rng.integers(-1, tick, e)
    return {
        "p": p,
        "v": rng.normal(0.0, 60.0, (n, 3)),
        "offsets": offsets,
        "p0": rng.normal(0.0, 100.0, 3),
        "v0": rng.normal(0.0, 100.0, 3),
        "u0": rng.normal(0.0, 1.0, 3),
        "recv": recv,
        "send": send,
        "ring": ring,
        "sample_tick": sample_tick,
        "tick": tick,
        "consensus": rng.integers(0, 2, e).astype(np.float64),
        "collision": np.ones(e),
        "desired": np.linalg.norm(offsets[recv] - offsets[send], axis=1),
        # Spheres around some vehicles, so the field is active for some and not others.
        "centres": p[rng.integers(0, n, n_obstacles)] + rng.normal(0, 150, (n_obstacles, 3)),
        "radii": rng.uniform(10.0, 120.0, n_obstacles),
    }


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 7),
    graph=st.sampled_from(["ring", "complete", "path"]),
    n_obstacles=st.integers(0, 4),
    n_exp=st.sampled_from([0.5, 1.0, 2.0, 0.3, 1.7]),
    k_goal=st.sampled_from([0.0, 0.02]),
    compensation=st.sampled_from(["reference", "none"]),
    accel_limit=st.sampled_from([2.0, 25.0, 1e9]),
)
def test_compiled_law_is_the_numpy_law_bit_for_bit(
    seed: int,
    n: int,
    graph: str,
    n_obstacles: int,
    n_exp: float,
    k_goal: float,
    compensation: str,
    accel_limit: float,
) -> None:
    x = _law_inputs(np.random.default_rng(seed), n, graph, n_obstacles)
    gains = Gains(
        n=n_exp, k_goal=k_goal, delay_compensation=compensation, accel_limit_mps2=accel_limit,
        k1=0.8, sigma_m=400.0, rho0_m=250.0,
    )  # fmt: skip
    send, recv, st = x["send"], x["recv"], x["sample_tick"]
    dt = 0.02
    samples = x["ring"][np.maximum(st, 0) % len(x["ring"]), send]  # as DelayBuffer.gather
    has = (st >= 0).astype(np.float64)
    expected = formation_law(
        x["p"], x["v"], x["offsets"], x["p0"], x["v0"], x["u0"],
        NeighbourSamples(
            recv, samples[:, :3], samples[:, 3:], x["offsets"][send], x["consensus"] * has,
            x["collision"] * has, (x["tick"] - st) * dt, x["desired"],
        ),
        gains, x["centres"], x["radii"],
    )  # fmt: skip
    start = np.searchsorted(recv, np.arange(n + 1))
    out = np.zeros((n, 4, 3))
    flags = [
        kernels.vehicle_law(
            i, x["p"], x["v"], x["offsets"], x["p0"], x["v0"], x["u0"], start, send, x["ring"],
            st, x["tick"], dt, x["offsets"][send], x["consensus"], x["collision"], x["desired"],
            kernels.LawConstants.of(gains), x["centres"], x["radii"], out[i],
        )
        for i in range(n)
    ]  # fmt: skip
    for part, name in enumerate(("u", "u_G", "u_O", "u_R")):
        # tobytes: the sign of a zero counts too (it reaches the log's JSON).
        assert out[:, part].tobytes() == np.asarray(getattr(expected, name)).tobytes(), name
    assert flags == expected.limited.tolist()


def test_compiled_inversion_and_rk4_are_the_interpreted_scalar_kernels() -> None:
    rng = np.random.default_rng(11)
    n = 400
    airframe = load_airframe()
    state = random_states(rng, n, gamma_max=0.5)
    vel, trig = np.zeros((n, 3)), np.zeros((n, 4))
    kernels.velocities(state, vel, trig)
    # A law with every gain at zero but the feed-forward gives u = u0: choose u per
    # vehicle through u0 by flying one vehicle at a time, with accelerations that
    # saturate some limits (|u| up to 60 m/s²).
    law = kernels.LawConstants.of(Gains(alpha=0.0, gamma=0.0, k1=0.0, accel_limit_mps2=1e9))
    no_links, no_ticks = np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int64)
    empty3, empty = np.zeros((0, 3)), np.zeros(0)
    for i in range(n):
        u = rng.normal(0.0, 20.0, 3)
        one = state[i : i + 1]
        law_out, inputs, achieved = np.zeros((1, 4, 3)), np.zeros((1, 3)), np.zeros((1, 3))
        flags, new_state, new_vel = np.zeros(1, dtype=np.int64), np.zeros((1, 6)), np.zeros((1, 3))
        new_trig = np.zeros((1, 4))
        kernels.control_tick(
            one, vel[i : i + 1], trig[i : i + 1], np.zeros((1, 3)), np.zeros(3), np.zeros(3), u, no_links,
            no_ticks, np.zeros((1, 1, 6)), no_ticks, 0, 0.02, empty3, empty, empty, empty, law,
            empty3, empty, kernels.AirframeConstants.of(airframe), 2, law_out, inputs, achieved,
            flags, new_state, new_vel, new_trig,
        )  # fmt: skip
        assert law_out[0, 0].tolist() == u.tolist()
        inv = single.invert(u.tolist(), one[0].tolist(), airframe)
        assert inputs[0].tolist() == list(inv.inputs)
        assert achieved[0].tolist() == list(inv.achieved)
        assert int(flags[0]) == inv.saturation
        stepped = single.step(one[0].tolist(), inv.inputs, 0.02, airframe, 2)
        assert new_state[0].tolist() == list(stepped)
        assert new_vel[0].tolist() == list(single.velocity(stepped))
        assert new_trig[0].tolist() == list(single.axes_trig(stepped))
        assert vel[i].tolist() == list(single.velocity(one[0].tolist()))
        assert trig[i].tolist() == list(single.axes_trig(one[0].tolist()))


def test_engine_flies_what_the_vectorised_core_flies() -> None:
    """Ten seconds of paper-fig6 (obstacles, delay): the engine against a loop over the
    vectorised core (formation_law, inversion.invert, dynamics.step) fed the same way."""
    scenario = load_scenario("paper-fig6")
    engine = BatchEngine(scenario)
    ref = BatchEngine(scenario)  # its buffers, delays and formation bookkeeping only
    sc, state = scenario, ref.state.copy()
    for k in range(500):
        t = k * ref.dt
        vel = dynamics.velocity(state)
        ref.buffer.push(k, np.concatenate([state[:, :3], vel], axis=1))
        ref._command_formations(t)
        tau = np.maximum(ref.delays.advance(k), ref.dt)
        choice = choose_samples(k, tau, ref.dt, ref.keys, sc.seed, sc.delay.loss, ref.buffer.oldest)
        samples = ref.buffer.gather(choice.sample_tick, ref.sender)
        has = (choice.sample_tick >= 0).astype(np.float64)
        p0, v0 = sc.reference(t)
        out = formation_law(
            state[:, :3], vel, ref.offsets, p0, v0, ref.u0,
            NeighbourSamples(
                ref.receiver, samples[:, :3], samples[:, 3:], ref.offsets[ref.sender],
                ref.consensus_w * has, ref.collision_w * has, (k - choice.sample_tick) * ref.dt,
                ref.desired_m,
            ),
            sc.gains, ref.obstacle_c, ref.obstacle_r,
        )  # fmt: skip
        inv = inversion.invert(out.u, state, sc.airframe)
        state = dynamics.step(state, inv.inputs, ref.dt, sc.airframe, sc.physics_substeps)
    engine.advance(500)
    # The scalar and vectorised maths agree to ~1e-9 relative per step (test_single).
    np.testing.assert_allclose(engine.state[:, :3], state[:, :3], rtol=0, atol=1e-5)
    np.testing.assert_allclose(engine.state[:, 3:], state[:, 3:], rtol=1e-9, atol=1e-9)
