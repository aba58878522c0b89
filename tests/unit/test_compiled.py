"""The batch engine's compiled tick (uavlink.control.compiled) against the maths it compiles.

Three claims: compilation changes no arithmetic, so the compiled control law, inversion and
RK4 are the interpreted core functions (uavlink.core.law, inversion, model) bit for bit
(``uavlink verify`` compares a batch log's ``u`` with the agent's); the agents' tick
(uavlink.control.compiled.agents_tick) is the interpreted core too; the per-vehicle law agrees with the numpy oracle (tests/oracles/control.py);
and an engine run flies what a loop over the numpy oracles flies.
"""

from __future__ import annotations

import os
import pickle
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from maths_helpers import random_states
from oracles import dynamics, inversion
from oracles.control import NeighbourSamples as OracleSamples
from oracles.control import formation_law

from uavlink.control import compiled as kernels
from uavlink.core import inversion as core_inversion
from uavlink.core import model
from uavlink.core.airframe import load_airframe
from uavlink.core.delay import choose_samples
from uavlink.core.law import Gains, NeighbourSamples, Reference, vehicle_law
from uavlink.core.laws import law_gains
from uavlink.core.reference import reference_position
from uavlink.core.topology import links, named_graph
from uavlink.engines.batch import BatchEngine
from uavlink.scenario import load_scenario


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
        # Spheres around some vehicles, so the field is active for some and not others.
        "centres": p[rng.integers(0, n, n_obstacles)] + rng.normal(0, 150, (n_obstacles, 3)),
        "radii": rng.uniform(10.0, 120.0, n_obstacles),
    }


def _reference(x: dict) -> Reference:
    return Reference(*(tuple(x[k].tolist()) for k in ("p0", "v0", "u0")))


def _interpreted_samples(x: dict, dt: float) -> NeighbourSamples:
    """The links' delayed samples as a formation agent hands them to the law."""
    st_ = x["sample_tick"]
    has = (st_ >= 0).astype(np.float64)
    pv = x["ring"][np.maximum(st_, 0) % len(x["ring"]), x["send"]]  # as DelayBuffer.gather
    return NeighbourSamples(
        pv, x["offsets"][x["send"]], x["consensus"] * has, x["collision"] * has,
        ((x["tick"] - st_) * dt).astype(np.float64),
    )  # fmt: skip


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 7),
    graph=st.sampled_from(["ring", "complete", "path"]),
    n_obstacles=st.integers(0, 4),
    n_exp=st.sampled_from([0.5, 1.0, 2.0, 0.3, 1.7]),
    k_goal=st.sampled_from([0.0, 0.02]),
    compensation=st.sampled_from(["velocity", "reference", "none"]),
    accel_limit=st.sampled_from([2.0, 25.0, 1e9]),
    law_name=st.sampled_from(["uavlink", "paper"]),
)
def test_compiled_law_is_the_interpreted_law_bit_for_bit_and_the_oracles(
    seed: int,
    n: int,
    graph: str,
    n_obstacles: int,
    n_exp: float,
    k_goal: float,
    compensation: str,
    accel_limit: float,
    law_name: str,
) -> None:
    x = _law_inputs(np.random.default_rng(seed), n, graph, n_obstacles)
    gains = Gains(
        n=n_exp, k_goal=k_goal, delay_compensation=compensation, accel_limit_mps2=accel_limit,
        k1=0.8, sigma_m=400.0, rho0_m=250.0, law=law_name,
    )  # fmt: skip
    resolved = law_gains(gains)
    send, recv = x["send"], x["recv"]
    dt = 0.02
    first = np.searchsorted(recv, np.arange(n + 1))
    samples = _interpreted_samples(x, dt)
    e = len(recv)
    compiled_links = kernels.LinkInputs(
        first, send, x["sample_tick"], x["consensus"], x["collision"], x["ring"], x["tick"], dt,
    )  # fmt: skip
    gathered = NeighbourSamples(
        np.zeros((e, 6)), x["offsets"][send], np.zeros(e), np.zeros(e), np.zeros(e)
    )
    state = np.column_stack([x["p"], np.zeros((n, 3))])
    out = np.zeros((n, 4, 3))
    flags = [
        kernels._vehicle_law(
            i, state, x["v"], x["offsets"], np.stack([x["p0"], x["v0"], x["u0"]]), compiled_links, gathered, resolved,
            x["centres"], x["radii"], out[i],
        )
        for i in range(n)
    ]  # fmt: skip
    interpreted = [
        vehicle_law(
            tuple(x["p"][i].tolist()), tuple(x["v"][i].tolist()), tuple(x["offsets"][i].tolist()),
            _reference(x), samples, int(first[i]), int(first[i + 1]), resolved, x["centres"],
            x["radii"],
        )
        for i in range(n)
    ]  # fmt: skip
    for part, name in enumerate(("u", "u_G", "u_O", "u_R")):
        expected = np.array([[float(c) for c in getattr(r, name)] for r in interpreted])
        # tobytes: the sign of a zero counts too (it reaches the log's JSON).
        assert out[:, part].tobytes() == expected.tobytes(), name
    assert flags == [r.limited for r in interpreted]
    # The agents' compiled call (each agent its own links, obstacles and reference, the
    # links' weights and ages and the reference's p_0(t) from their inputs; the law, then
    # the inversion at its own state and the setpoint) is the same, bit for bit, for all n
    # at once.
    airframe = load_airframe()
    own_pv = np.column_stack([x["p"], x["v"]])
    own_state = np.array([model.state_from_pv(x["p"][i], x["v"][i]) for i in range(n)])
    t_start, t = 0.5, 1.5
    reference = Reference(
        tuple(reference_position(x["p0"], x["v0"], t_start, t).tolist()),
        tuple(x["v0"].tolist()), tuple(x["u0"].tolist()),
    )  # fmt: skip
    interpreted = [
        vehicle_law(
            tuple(x["p"][i].tolist()), tuple(x["v"][i].tolist()), tuple(x["offsets"][i].tolist()),
            reference, samples, int(first[i]), int(first[i + 1]), resolved, x["centres"],
            x["radii"],
        )
        for i in range(n)
    ]  # fmt: skip
    m = len(x["radii"])

    def rows(name: str) -> np.ndarray:
        return np.tile(x[name], (n, 1))

    agents = kernels.AgentOutputs.zeros(n)
    kernels.agents_tick(
        own_pv, x["offsets"],
        kernels.AgentReferences(
            np.full(n, x["tick"]), np.full(n, t), rows("p0"), rows("v0"), np.full(n, t_start),
            rows("u0"),
        ),
        first,
        kernels.AgentLinks(
            samples.pv, samples.offsets, x["consensus"], x["collision"], x["sample_tick"],
            np.full(e, dt),
        ),
        resolved, np.tile(x["centres"], (n, 1)), np.tile(x["radii"], n), np.arange(n + 1) * m,
        kernels.airframe_constants(airframe), agents,
    )  # fmt: skip
    for i in range(n):
        assert agents.law[i].tobytes() == np.array(interpreted[i][:4]).tobytes(), i
        inv = core_inversion.invert(list(interpreted[i].u), tuple(own_state[i]), airframe)
        assert agents.inputs[i].tolist() == list(inv.inputs)
        assert agents.achieved[i].tolist() == list(inv.achieved)
        assert int(agents.flags[i]) == inv.saturation | interpreted[i].limited
        q, thrust = core_inversion.attitude_setpoint(tuple(own_state[i]), inv.inputs, airframe)
        assert agents.q[i].tolist() == list(q)
        assert float(agents.thrust[i]) == thrust
    # ... and the numpy oracle, within rounding.
    oracle = formation_law(
        x["p"], x["v"], x["offsets"], x["p0"], x["v0"], x["u0"],
        OracleSamples(
            recv, samples.pv[:, :3], samples.pv[:, 3:], samples.offsets, samples.consensus,
            samples.collision, samples.age_s,
        ),
        gains, x["centres"], x["radii"],
    )  # fmt: skip
    for part, name in enumerate(("u", "u_G", "u_O", "u_R")):
        np.testing.assert_allclose(out[:, part], getattr(oracle, name), rtol=1e-9, atol=1e-9)
    assert flags == oracle.limited.tolist()


def test_compiled_inversion_and_rk4_are_the_interpreted_core() -> None:
    """All vehicles in one parallel call (rows written by different threads)."""
    rng = np.random.default_rng(11)
    n = 400
    airframe = load_airframe()
    state = random_states(rng, n, gamma_max=0.5)
    vel, trig = np.zeros((n, 3)), np.zeros((n, 4))
    kernels.velocities(state, vel, trig)
    # Navigation only (α = 1, γ = 0, p_0 = 0, no links): u_i = −(p_i − d_i), so offsets
    # d_i = p_i + a_i command about a_i, up to 60 m/s², saturating some limits.
    offsets = state[:, :3] + rng.normal(0.0, 20.0, (n, 3))
    gains = law_gains(Gains(alpha=1.0, gamma=0.0, k1=0.0, accel_limit_mps2=1e9))
    no_ticks, empty3, empty = np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0)
    no_links = kernels.LinkInputs(
        np.zeros(n + 1, dtype=np.int64), no_ticks, no_ticks, empty, empty, np.zeros((1, n, 6)),
        0, 0.02,
    )  # fmt: skip
    no_samples = NeighbourSamples(np.zeros((0, 6)), empty3, empty, empty, empty)
    out = kernels.TickOutputs(
        law=np.zeros((n, 4, 3)), inputs=np.zeros((n, 3)), achieved=np.zeros((n, 3)),
        flags=np.zeros(n, dtype=np.int64), state=np.zeros((n, 6)), vel=np.zeros((n, 3)),
        trig=np.zeros((n, 4)),
    )  # fmt: skip
    kernels.control_tick(
        state, vel, trig, offsets, np.zeros((3, 3)), no_links, no_samples, gains, empty3, empty,
        kernels.airframe_constants(airframe), 2, out,
    )  # fmt: skip
    saturated = 0
    for i in range(n):
        own = state[i].tolist()
        assert vel[i].tolist() == list(model.velocity(own))
        assert trig[i].tolist() == list(model.axes_trig(own))
        u = out.law[i, 0].tolist()
        np.testing.assert_allclose(u, offsets[i] - state[i, :3], rtol=1e-9, atol=1e-9)
        inv = core_inversion.invert(u, own, airframe)
        assert out.inputs[i].tolist() == list(inv.inputs)
        assert out.achieved[i].tolist() == list(inv.achieved)
        assert int(out.flags[i]) == inv.saturation
        saturated += inv.saturation != 0
        stepped = model.step(own, inv.inputs, 0.02, airframe, 2)
        assert out.state[i].tolist() == list(stepped)
        assert out.vel[i].tolist() == list(model.velocity(stepped))
        assert out.trig[i].tolist() == list(model.axes_trig(stepped))
    assert 0 < saturated < n  # both branches of the limits were exercised


@settings(max_examples=200, deadline=None)
@given(
    state=st.tuples(
        st.floats(-5e3, 5e3), st.floats(-5e3, 5e3), st.floats(-50.0, 3e3),
        st.floats(1.0, 80.0), st.floats(-4.0, 4.0), st.floats(-1.4, 1.4),
    ),
    inputs=st.tuples(
        st.floats(-2.0, 2.0) | st.just(float("nan")), st.floats(-50.0, 400.0),
        st.floats(-10.0, 80.0) | st.just(float("inf")),
    ),
    dt=st.sampled_from([0.01, 0.02, 0.05]),
    substeps=st.integers(1, 4),
)  # fmt: skip
def test_the_vehicles_compiled_rk4_is_the_interpreted_step(
    state: tuple[float, ...], inputs: tuple[float, ...], dt: float, substeps: int
) -> None:
    """A swarm's vehicle flies :func:`kernels.vehicle_step`, any other the interpreted
    :func:`model.step`: the same bits, the limits of non-finite inputs included."""
    airframe = load_airframe()
    constants = kernels.airframe_constants(airframe)
    expected = model.step(state, inputs, dt, airframe, substeps)
    got = kernels.vehicle_step(state, inputs, dt, constants, substeps)
    assert np.array(got).tobytes() == np.array(expected).tobytes()


def test_engine_flies_what_the_oracles_fly() -> None:
    """Ten seconds of paper-fig6 (obstacles, delay): the engine against a loop over the
    numpy oracles (formation_law, inversion.invert, dynamics.step) fed the same way."""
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
        choice = choose_samples(
            k, tau, ref.dt, ref.keys, sc.seed, sc.delay.loss, ref.buffer.oldest,
            initial=sc.delay.initial_history,
        )  # fmt: skip
        samples = ref.buffer.gather(choice.sample_tick, ref.sender)
        has = (choice.sample_tick >= 0).astype(np.float64)
        p0, v0 = sc.reference(t)
        out = formation_law(
            state[:, :3], vel, ref.offsets, p0, v0, ref.u0,
            OracleSamples(
                ref.receiver, samples[:, :3], samples[:, 3:], ref.offsets[ref.sender],
                ref.consensus_w * has, ref.collision_w * has, (k - choice.sample_tick) * ref.dt,
            ),
            sc.gains, ref.obstacle_c, ref.obstacle_r,
        )  # fmt: skip
        inv = inversion.invert(out.u, state, sc.airframe)
        state = dynamics.step(state, inv.inputs, ref.dt, sc.airframe, sc.physics_substeps)
    engine.advance(500)
    # The scalar core and the oracles agree to ~1e-9 relative per step (test_core_vs_oracles).
    np.testing.assert_allclose(engine.state[:, :3], state[:, :3], rtol=0, atol=1e-5)
    np.testing.assert_allclose(engine.state[:, 3:], state[:, 3:], rtol=1e-9, atol=1e-9)


def test_the_cache_can_find_the_ticks_argument_types_again() -> None:
    """numba's cache keys a compiled kernel by its argument types, pickled, and pickles a
    named tuple's class by reference: a class not importable under its own name makes a
    key that never matches again, and the tick was compiled afresh on every run (~10 s).
    Every type the engine's calls were compiled for comes back from a pickle as itself."""
    BatchEngine(load_scenario("paper-fig3")).advance(2)
    for dispatcher in (kernels._control_tick, kernels._velocities):
        assert dispatcher.signatures
        for signature in dispatcher.signatures:
            assert pickle.loads(pickle.dumps(signature)) == signature


def test_cache_folders_of_other_versions_are_pruned_after_a_week(tmp_path: Path) -> None:
    keep, recent, stale = (tmp_path / f"numba-{c * 16}" for c in "abc")
    for folder in (keep, recent, stale):
        (folder / "x").mkdir(parents=True)
    week_ago = time.time() - 8 * 86400
    os.utime(stale, (week_ago, week_ago))
    os.utime(keep, (week_ago, week_ago))  # the current one stays, however old
    kernels._prune_stale_caches(str(keep))
    assert sorted(p.name for p in tmp_path.iterdir()) == [keep.name, recent.name]


def test_cache_folder_follows_uavlink_cache_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("UAVLINK_CACHE_DIR", str(tmp_path))
    folder = Path(kernels._cache_dir())
    assert folder.parent == tmp_path
    assert folder.name == Path(kernels.cache_dir()).name  # same sources, same version folder


_IMPORT_THEN_USE = """
import os, sys, numba
before = numba.config.CACHE_DIR
import uavlink.control.compiled as k
assert numba.config.CACHE_DIR == before, ("import set numba's CACHE_DIR", numba.config.CACHE_DIR)
assert sorted(os.listdir(sys.argv[1])) == ["numba-old"], os.listdir(sys.argv[1])
if sys.argv[2] == "use":
    import numpy as np
    state = np.array([[0.0, 0.0, 3000.0, 120.0, 0.1, 0.0]])
    vel, trig = np.zeros((1, 3)), np.zeros((1, 4))
    k.velocities(state, vel, trig)
    assert vel[0, 0] > 0.0
    assert numba.config.CACHE_DIR == before, ("first use left numba's CACHE_DIR set",)
    print(k.cache_dir())
"""


def _run_kernels_subprocess(tmp_path: Path, mode: str) -> tuple[Path, str]:
    import subprocess
    import sys

    base = tmp_path / "cache"
    stale = base / "numba-old"
    (stale / "x").mkdir(parents=True)
    week_ago = time.time() - 8 * 86400
    os.utime(stale, (week_ago, week_ago))
    env = dict(os.environ, UAVLINK_CACHE_DIR=str(base), XDG_CACHE_HOME=str(tmp_path / "xdg"))
    env.pop("NUMBA_CACHE_DIR", None)
    done = subprocess.run(
        [sys.executable, "-c", _IMPORT_THEN_USE, str(base), mode],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return base, done.stdout.strip()


def test_importing_kernels_touches_no_files_and_no_numba_config(tmp_path: Path) -> None:
    base, _ = _run_kernels_subprocess(tmp_path, "import")
    assert sorted(p.name for p in base.iterdir()) == ["numba-old"]  # not pruned, nothing made
    assert not (tmp_path / "xdg").exists()


@pytest.mark.slow
def test_first_use_makes_this_versions_cache_and_prunes_stale_ones(tmp_path: Path) -> None:
    base, folder = _run_kernels_subprocess(tmp_path, "use")
    assert Path(folder).parent == base
    assert [p.name for p in base.iterdir()] == [Path(folder).name]  # the stale one is gone
    assert any(Path(folder).glob("*/compiled._velocities-*.nbi"))  # numba cached there
