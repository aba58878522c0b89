"""The agent core, fed what a batch run logged, commands what the batch engine commanded."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import numpy as np
import pytest

from uavlink.bus.keys import parse_key
from uavlink.bus.messages import FormationCommand, Obstacles, Sphere, encode
from uavlink.control.agent_batch import all_held, plan_agents, step_agents
from uavlink.control.agent_tick import AgentCore, SampleStore
from uavlink.core.delay import DelayProfile, LinkDelays
from uavlink.core.model import state_from_pv
from uavlink.engines.batch import run_batch
from uavlink.log.reader import read_messages
from uavlink.scenario import load_scenario


@pytest.mark.parametrize(("name", "seconds"), [("paper-fig6", 4.0), ("ring12-v-to-line", 3.0)])
def test_agents_reproduce_the_batch_engines_control(
    tmp_path: Path, name: str, seconds: float
) -> None:
    sc = load_scenario(name).replace(duration_s=seconds)
    path = tmp_path / "run.mcap"
    run_batch(sc, str(path))
    states: dict[int, dict[int, dict]] = {}
    controls: dict[int, dict[int, dict]] = {}
    links: dict[int, dict[int, dict]] = {}
    commands, obstacles = [], None
    for msg in read_messages(path):
        parsed = parse_key(msg.topic)
        if parsed.kind == "ground/formation":
            commands.append(msgspec.json.decode(msg.data, type=FormationCommand))
        elif parsed.kind == "obstacles":
            obstacles = msgspec.json.decode(msg.data, type=Obstacles)
        elif parsed.kind in ("state", "control", "link"):
            body = json.loads(msg.data)
            {"state": states, "control": controls, "link": links}[parsed.kind].setdefault(
                parsed.sysid, {}
            )[body["seq"]] = body
    airframe = sc.airframe
    agents = {i: AgentCore(sc, i, airframe) for i in sc.vehicle_ids}
    for agent in agents.values():
        for cmd in commands:
            assert agent.add_command(cmd) is None
        if obstacles is not None:
            agent.set_obstacles(obstacles)
    compared = 0
    for k in range(sc.ticks):
        for i, agent in agents.items():
            needed = agent.plan(k)
            for sender, s in needed:
                sample = states[sender][s]
                agent.add_sample(sender, s, sample["p"], sample["v"])
            assert agent.missing(needed) == []
            own = states[i][k]
            result = agent.step(k, own["p"], own["v"])
            expected = controls[i][k]
            np.testing.assert_allclose(result.control.u, expected["u"], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(
                [result.control.phi, result.control.L, result.control.T], [expected["phi"], expected["L"], expected["T"]],
                rtol=1e-9, atol=1e-6,
            )  # fmt: skip
            assert result.control.saturation == expected["saturation"]
            assert msgspec.to_builtins(result.link)["neighbours"] == links[i][k]["neighbours"]
            compared += 1
    assert compared == sc.ticks * len(sc.vehicle_ids)


def test_state_from_pv_inverts_eqs_1_to_3() -> None:
    v, chi, gamma = 150.0, 2.0, 0.1
    vel = [v * np.cos(chi) * np.cos(gamma), v * np.sin(chi) * np.cos(gamma), v * np.sin(gamma)]
    s = state_from_pv([1.0, 2.0, 3.0], vel)
    np.testing.assert_allclose(s, [1.0, 2.0, 3.0, v, chi, gamma])


def test_missing_neighbour_sample_falls_back_to_an_older_one() -> None:
    sc = load_scenario("paper-fig3")
    agent = AgentCore(sc, 3, sc.airframe)
    from uavlink.bus.messages import FormationCommand as Cmd

    offsets = {str(i): [0.0, 0.0, 0.0] for i in sc.vehicle_ids}
    agent.add_command(
        Cmd(
            id=1,
            name="x",
            t_start=0.0,
            offsets=offsets,
            offsets_frame=offsets,
            p0=[0.0, 0.0, 3000.0],
            v0=[160.0, 0, 0],
        )
    )
    for k in range(30):
        needed = agent.plan(k)
        for sender, s in needed:
            if not (sender == 1 and s > 3):  # vehicle 1 went silent after its sample 3
                agent.add_sample(sender, s, [float(s), 0.0, 3000.0], [160.0, 0.0, 0.0])
        step = agent.step(k, [0.0, 0.0, 3000.0], [160.0, 0.0, 0.0])
    by_id = {n.id: n for n in step.link.neighbours}
    assert by_id[1].sample_t == pytest.approx(3 * 0.02)  # the newest it still holds
    assert by_id[2].sample_t == pytest.approx((29 - 25) * 0.02)


def test_set_link_changes_one_links_delay_and_loss_from_the_next_tick() -> None:
    """paper-fig3's agent 3 (neighbours 1 and 2, τ = 0.5 s = 25 ticks, no loss): from tick
    40 the link from 1 has τ = 1 s and 60 % loss; the link from 2 is untouched. The history
    grows from then on without going back (the samples before tick 15 were forgotten).
    Until τ, both links use tick 0, the initial state (paper-notes «Before the first sample»)."""
    sc = load_scenario("paper-fig3")
    core = AgentCore(sc, 3, sc.airframe)
    assert core.senders == [1, 2]
    for k in range(40):
        assert core.plan(k) == [(j, max(k - 25, 0)) for j in (1, 2)]  # tick 0 before τ
    assert core.set_link(1, delay_s=1.0, loss=0.6) is None
    assert core.oldest_tick(40) == 14  # as before the change: 40 - 27 + 1
    lost, no_sample = [], []
    for k in range(40, 400):
        chosen = dict(core.plan(k))
        assert chosen[2] == k - 25  # untouched
        if 1 in chosen:
            assert chosen[1] <= k - 50 and chosen[1] >= core.oldest_tick(k)
            lost.append(k - 50 - chosen[1])
        else:
            no_sample.append(k)
        assert core.oldest_tick(k) == max(14, k - core.history_ticks + 1)
    assert core.history_ticks == 115  # 51 ticks for the delay, 64 older ones for the losses
    # Until tick 64 the sample 1 s old is older than the history kept before the change
    # (tick 14): no sample then; once 64 older ones are kept, the rule always finds one.
    assert set(range(40, 64)) <= set(no_sample)
    assert [k for k in no_sample if k >= 64 + 64] == []
    assert 0.5 < np.mean([n > 0 for n in lost]) < 0.7


@pytest.mark.parametrize(
    ("sender", "delay_s", "loss", "why"),
    [
        (4, 0.5, 0.0, "vehicle 4 is not a neighbour of vehicle 3"),
        (3, 0.5, 0.0, "vehicle 3 is not a neighbour of vehicle 3"),
        (1, -0.1, 0.0, "delay -0.1 s: 0 to 10 s"),
        (1, float("nan"), 0.0, "delay nan s"),
        (1, 11.0, 0.0, "delay 11.0 s"),
        (1, 0.5, 1.0, "loss 1.0: a probability below 1"),
        (1, 0.5, -0.5, "loss -0.5"),
    ],
)
def test_set_link_refuses_what_it_cannot_fly(
    sender: int, delay_s: float, loss: float, why: str
) -> None:
    sc = load_scenario("paper-fig3")
    core = AgentCore(sc, 3, sc.airframe)
    reason = core.set_link(sender, delay_s, loss)
    assert reason is not None and reason.startswith(why)
    assert [core.plan(k) for k in range(31)][-1] == [(1, 5), (2, 5)]  # nothing changed


def test_the_sample_ring_grows_rather_than_overwrite_a_held_sample() -> None:
    """A sender far ahead (a window, real time) lands in a slot a held sample has: the ring
    doubles its ticks and keeps both; a sample older than every member's window is refused,
    and one of a slot the window has passed is overwritten."""
    from uavlink.control.agent_tick import SampleStore

    store = SampleStore(ticks=4)
    store.advance({99: 0})  # one member, from tick 0
    for tick in range(4):
        assert store.add(7, tick, [float(tick), 0.0, 0.0], [0.0, 0.0, 0.0])
    assert store.add(7, 4, [4.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # slot 0 holds tick 0
    assert store.size == 8
    assert sorted(store.samples_of(7)) == [0, 1, 2, 3, 4]
    rows = store.rows([7, 7, 8])
    pv, found = store.gather(rows, np.array([0, 4, 3]))
    assert found.tolist() == [True, True, False]  # (8 never sent one)
    assert pv[:, 0].tolist() == [0.0, 4.0, 0.0]
    store.advance({99: 5})
    assert not store.add(7, 4, [9.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # behind the window
    assert store.add(7, 8, [8.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # slot 0: tick 0 is passed
    assert store.size == 8 and sorted(store.samples_of(7)) == [8]
    assert store.newest_at_or_before(7, 7, 5) == -1 and store.newest_at_or_before(7, 9, 5) == 8
    assert not store.add(7, 8, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # the first one stays


@pytest.mark.parametrize(
    "delay",
    [
        DelayProfile(kind="sinusoid", tau_s=0.5, amplitude_s=0.2, period_s=10.0, loss=0.05),
        DelayProfile(kind="random-walk", tau_s=0.5, min_s=0.3, max_s=0.8, loss=0.05),
    ],
    ids=["sinusoid", "random-walk"],
)
def test_cores_stepped_together_give_what_each_gives_alone(delay: DelayProfile) -> None:
    """An agent process's call over all its cores (one store, τ of every link at once for a
    profile without memory, one gathering, one compiled call) gives each agent the bytes it
    gets stepped alone with a store of its own: setpoint, ``control`` and ``link``, through a
    silent neighbour, a test's link change, new obstacles and a second formation."""
    sc = load_scenario("ring12-v-to-line").replace(delay=delay)
    ids = sc.vehicle_ids
    alone = {i: AgentCore(sc, i, sc.airframe) for i in ids}
    store = SampleStore()
    together = [AgentCore(sc, i, sc.airframe, store) for i in ids]
    delays = {c.sysid: LinkDelays(sc.delay, c.keys, sc.seed, c.dt) for c in together}
    offsets = {str(i): [30.0 * i, 0.0, 0.0] for i in ids}
    commands = [
        FormationCommand(id=1, name="a", t_start=0.0, offsets=offsets, offsets_frame=offsets,
                         p0=[0.0, 0.0, 3000.0], v0=[150.0, 0.0, 0.0]),
        FormationCommand(id=2, name="b", t_start=1.0, offsets=offsets, offsets_frame=offsets,
                         p0=[150.0, 10.0, 3000.0], v0=[150.0, 0.0, 1.0]),
    ]  # fmt: skip
    for core in [*alone.values(), *together]:
        for cmd in commands:
            assert core.add_command(cmd) is None
    rng = np.random.default_rng(3)
    home = rng.uniform(-600.0, 600.0, (len(ids), 3)) + np.array([0.0, 0.0, 3000.0])
    compared = waits = 0
    for k in range(90):
        pv = {
            i: ((home[n] + [3.0 * k, 0.0, 0.0]).tolist(), [150.0, rng.normal(), 0.0])
            for n, i in enumerate(ids)
        }
        for i in ids:
            if not (i == ids[0] and k > 20):  # the first vehicle falls silent after tick 20
                store.add(i, k, *pv[i])
                for core in alone.values():
                    core.add_sample(i, k, *pv[i])
        if k == 30:
            assert alone[ids[1]].set_link(ids[2], delay_s=1.0, loss=0.3) is None
            assert together[1].set_link(ids[2], delay_s=1.0, loss=0.3) is None
        if k == 40:
            spheres = Obstacles(t=0.8, spheres=[Sphere(c=home[2].tolist(), r=100.0)])
            for core in [*alone.values(), *together]:
                assert core.set_obstacles(spheres)
        needed = plan_agents(together, k)
        for core in together:  # τ as each link's own LinkDelays gives it
            expected = np.maximum(delays[core.sysid].advance(k), core.dt)
            core.changes_at(k, expected, np.zeros(len(expected)))
            assert core.planned(k)[0].tobytes() == expected.tobytes()
        missing = [core.missing(n) for core, n in zip(together, needed, strict=True)]
        assert all_held(together, k) == (not any(missing))
        waits += any(missing)
        steps = step_agents([(core, k, *pv[core.sysid]) for core in together])
        for core, ticks, got in zip(together, needed, steps, strict=True):
            chosen = [(j, s) for j, s in zip(core.senders, ticks.tolist(), strict=True) if s >= 0]
            assert alone[core.sysid].plan(k) == chosen
            want = alone[core.sysid].step(k, *pv[core.sysid])
            assert (got.q, got.thrust, got.formation_id) == (want.q, want.thrust, want.formation_id)
            assert encode(got.control) == encode(want.control)
            assert encode(got.link) == encode(want.link)
            compared += 1
    assert compared == 90 * len(ids)
    assert 0 < waits < 90  # (the silent vehicle's samples are missed from tick 21 on)
