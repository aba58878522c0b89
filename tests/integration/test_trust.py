"""Who may command a `uavlink run` swarm over Zenoh (docs/security.md).

One short `paper-fig3` run nobody touches, and two that an outside client attacks from the
run's tick hook with the same commands: a forged `ground/formation` (a 600 m line, well
formed, starting a second later) and three forced disarms (COMMAND_LONG) of vehicle 3 on
`vehicle/3/mavlink/up`. In the first attacked run the client holds only what an outsider
can get: no credentials (refused), a wrong password (refused), and the run's guest config
(it watches the swarm; its commands are denied by the router). In the control run it holds
a peer's credentials (a user of the run's `--zenoh-config` dictionary): the same commands
are then adopted and obeyed, which shows that the attack is real and that only the access
control stopped it.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh
from pymavlink.dialects.v20 import common as mavlink

from tests.log_helpers import state_control_payloads
from tests.process_helpers import children_of
from uavlink.bus.denials import key_kind
from uavlink.bus.keys import parse_key, relative_topic
from uavlink.bus.messages import Clock, FormationCommand, encode
from uavlink.bus.session import ZenohOptions, zenoh_config
from uavlink.bus.trust import Credentials
from uavlink.commands.flights import denials_text
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, SwarmResult, run_swarm
from uavlink.log.reader import read_messages, read_metadata
from uavlink.scenario import load_scenario

pytestmark = pytest.mark.slow

DURATION_S = 3.0
ATTACK_TICK = 40  # t = 0.8 s: the station's command (t_start 0) is held by then
MAV_CMD_COMPONENT_ARM_DISARM = 400
FORCE = 21196  # param2 of a forced disarm (MAVLink)
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
PEER = Credentials("host-b", "peer-password-for-the-test")
FORGERY = b"guest-forgery"  # a well-formed flush marker, and the payload of every other forgery
# The run's own keys (under uavlink/<swarm>/) that only their owners may put (docs/security.md);
# the guest also puts _flush/<zid> for every session on the router.
CONTROL_KEYS = (
    "clock", "clock/stats", "lockstep/vehicle/1", "lockstep/agent/1", "lockstep/ground/0",
    "_recorded/0", "ground/event", "obstacles", "vehicle/1/state", "vehicle/1/control",
    "vehicle/1/link", "vehicle/1/status", "vehicle/1/mavlink/down", "records/vehicle/1",
    "records/agent/1",
)  # fmt: skip


def _disarm_frames() -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    return [
        mav.command_long_encode(
            3, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE, 0, 0, 0, 0, 0
        ).pack(mav)
        for _ in range(3)
    ]


class Outsider:
    """A Zenoh client of the run's router, driven by the run's tick hook."""

    def __init__(
        self,
        credentials: Callable[[SwarmHandles], Credentials | None],
        period_s: float,
        via_gateway: bool = False,
    ) -> None:
        self.credentials = credentials
        self.via_gateway = via_gateway  # a guest: where the run's guest config points
        self.period_s = period_s
        self.session: Any = None
        self.refused: dict[str, str] = {}  # what could not even connect, and why
        self.states_seen = 0
        self.sent: list[str] = []
        self.forged_id: int | None = None
        self.forged_keys: list[str] = []  # the run's own keys it put (forge_control_keys)
        self.forged_clock = b""
        self.token: Any = None

    def _open(self, h: SwarmHandles, credentials: Credentials | None) -> Any:
        endpoint = h.zenoh_endpoint
        if self.via_gateway:
            assert h.guest_endpoint is not None and h.guest_endpoint != h.zenoh_endpoint
            endpoint = h.guest_endpoint
        options = ZenohOptions(swarm=h.swarm, connect=(endpoint,), credentials=credentials)
        return zenoh.open(zenoh_config(options))

    def _on_state(self, sample: Any) -> None:
        self.states_seen += 1

    def __call__(self, tick: int, h: SwarmHandles) -> None:
        if tick == 0:
            self.session = self._open(h, self.credentials(h))
            self.session.declare_subscriber(f"uavlink/{h.swarm}/vehicle/*/state", self._on_state)
        if tick == ATTACK_TICK:
            self.attack(tick, h)

    def try_without_credentials(self, h: SwarmHandles) -> None:
        for name, credentials in (
            ("none", None),
            ("wrong password", Credentials(h.access.credentials["operator"].user, "wrong")),
        ):
            try:
                session = self._open(h, credentials)
            except zenoh.ZError as exc:
                self.refused[name] = str(exc)
            else:
                session.close()

    def attack(self, tick: int, h: SwarmHandles) -> None:
        replies = self.session.get(
            f"uavlink/{h.swarm}/ground/formation",
            timeout=5.0,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        held = [
            msgspec.json.decode(r.ok.payload.to_bytes(), type=FormationCommand)
            for r in replies
            if r.ok
        ]
        assert held, "the station answered no ground/formation query"
        station = max(held, key=lambda c: c.id)
        t_start = tick * self.period_s + 1.0
        line = {str(i): [0.0, (i - 2) * 600.0, 0.0] for i in (1, 2, 3)}
        ahead = t_start - station.t_start
        forged = FormationCommand(
            id=station.id + 100,
            name="line",
            t_start=t_start,
            offsets=line,
            offsets_frame=line,
            p0=[p + v * ahead for p, v in zip(station.p0, station.v0, strict=True)],
            v0=station.v0,
        )
        self.forged_id = forged.id
        self.session.put(f"uavlink/{h.swarm}/ground/formation", encode(forged))
        self.sent.append("ground/formation")
        for frame in _disarm_frames():
            self.session.put(f"uavlink/{h.swarm}/vehicle/3/mavlink/up", frame)
            self.sent.append("vehicle/3/mavlink/up")

    def forge_control_keys(self, tick: int, h: SwarmHandles) -> None:
        """Put on every key of the run's own, as the 1.3 M puts of a self-echoing guest did:
        every flush marker key of the sessions on the router (each such put once made its
        process wait out its flush timeout), a well-formed clock tick, lockstep reports, and
        declare a vehicle's liveliness token."""
        prefix = f"uavlink/{h.swarm}"
        zids = sorted(str(t.zid) for t in h.session.info.transports())
        forged = Clock(tick=tick + 1, t=(tick + 1) * self.period_s, final=True)
        self.forged_clock = encode(forged)
        for k in [*(f"_flush/{zid}" for zid in zids), *CONTROL_KEYS]:
            self.session.put(f"{prefix}/{k}", self.forged_clock if k == "clock" else FORGERY)
            self.forged_keys.append(k)
        self.token = self.session.liveliness().declare_token(f"{prefix}/alive/vehicle/99")

    def close(self) -> None:
        if self.session is not None:
            self.session.close()


def _fly(path: Path, options: SwarmOptions, hook: Any = None) -> SwarmResult:
    sc = load_scenario("paper-fig3").replace(duration_s=DURATION_S)
    result = run_swarm(sc, path, options, hook=hook)
    assert result.clean, (result.lost, result.failure, result.failed, result.tails)
    return result


def _peer_config(tmp: Path) -> Path:
    dictionary = tmp / "peers.txt"
    dictionary.write_text(f"{PEER.user}:{PEER.password}\n")
    config = tmp / "router.json5"
    config.write_text(
        json.dumps({"transport": {"auth": {"usrpwd": {"dictionary_file": str(dictionary)}}}})
    )
    return config


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("trust")
    period_s = load_scenario("paper-fig3").period_ms / 1000.0
    options = SwarmOptions(scenario_ref="paper-fig3", zenoh_config=str(_peer_config(tmp)))
    out: dict[str, Any] = {"plain": tmp / "plain.mcap"}
    _fly(out["plain"], options)
    guest = Outsider(lambda h: h.access.credentials["guest"], period_s, via_gateway=True)
    peer = Outsider(lambda h: PEER, period_s)
    modes: dict[str, int] = {}

    seen: list[tuple[str, bytes]] = []  # what reached the router from anyone, on any key
    tokens: list[str] = []

    def guest_hook(tick: int, h: SwarmHandles) -> None:
        if tick == -1:
            guest.try_without_credentials(h)
            config = h.access.client_config("guest", h.zenoh_endpoint)
            modes["guest"] = stat.S_IMODE(os.stat(config).st_mode)
            modes["gateway"] = stat.S_IMODE(os.stat(config.parent / "gateway.json5").st_mode)
            modes["dir"] = stat.S_IMODE(os.stat(config.parent).st_mode)
            out["observer"] = h.session.declare_subscriber(
                f"uavlink/{h.swarm}/**",
                lambda s: seen.append((str(s.key_expr), s.payload.to_bytes())),
            )
        guest(tick, h)
        if tick == ATTACK_TICK:
            guest.forge_control_keys(tick, h)
        if tick == ATTACK_TICK + 25:  # a window later
            replies = h.session.liveliness().get(f"uavlink/{h.swarm}/alive/vehicle/99", timeout=2.0)
            tokens.extend(str(r.ok.key_expr) for r in replies if r.ok is not None)

    for name, outsider, hook in (("guest", guest, guest_hook), ("peer", peer, peer)):
        out[name] = tmp / f"{name}.mcap"
        try:
            result = _fly(out[name], replace(options, keep_logs=True), hook=hook)
        finally:
            outsider.close()
        assert result.process_logs is not None
        out[f"{name}_agent_log"] = "".join(
            path.read_text() for path in sorted(result.process_logs.glob("agent*.log"))
        )
        out[f"{name}_process_logs"] = {
            path.name: path.read_text() for path in sorted(result.process_logs.glob("*.log"))
        }
        out[f"{name}_result"] = result
        shutil.rmtree(result.process_logs)
    out["observer"].undeclare()
    out.update(guest_client=guest, peer_client=peer, modes=modes, seen=seen, tokens=tokens)
    return out


def _armed_at_end(path: Path, sysid: int) -> bool:
    beats = [
        m
        for m in read_messages(path)
        if (p := parse_key(m.topic)) is not None
        and p.sysid == sysid
        and p.kind == "mavlink/down/HEARTBEAT"
    ]
    assert beats, f"no HEARTBEAT of vehicle {sysid} in {path}"
    return bool(json.loads(beats[-1].data)["base_mode"] & ARMED)


def _formation_ids(path: Path) -> set[int]:
    """The formation ids the agents flew (their controls say which command was active)."""
    return {
        json.loads(m.data)["formation_id"]
        for m in read_messages(path)
        if (p := parse_key(m.topic)) is not None and p.kind == "control"
    }


def test_a_session_without_the_runs_credentials_is_refused(runs: dict[str, Any]) -> None:
    refused = runs["guest_client"].refused
    assert set(refused) == {"none", "wrong password"}, refused


def test_the_runs_client_configs_are_private(runs: dict[str, Any]) -> None:
    assert runs["modes"] == {"guest": 0o600, "gateway": 0o600, "dir": 0o700}


def test_a_guest_watches_but_its_commands_have_no_effect(runs: dict[str, Any]) -> None:
    guest = runs["guest_client"]
    assert guest.states_seen > 50  # it watched: every vehicle's state, tick after tick
    assert guest.sent == ["ground/formation"] + ["vehicle/3/mavlink/up"] * 3
    assert guest.forged_id not in _formation_ids(runs["guest"])
    assert _armed_at_end(runs["guest"], 3)
    forged = [
        m
        for m in read_messages(runs["guest"])
        if (p := parse_key(m.topic)) is not None
        and p.kind == "ground/formation"
        and json.loads(m.data)["id"] == guest.forged_id
    ]
    assert forged == []  # denied at the router: not even the recorder got it


def test_the_guests_attack_changed_nothing_in_the_log(runs: dict[str, Any]) -> None:
    assert state_control_payloads(runs["guest"]) == state_control_payloads(runs["plain"])


def test_the_same_commands_from_a_peer_are_obeyed(runs: dict[str, Any]) -> None:
    """The control: with a peer's credentials the attack takes effect, so the guest run
    above shows the access control at work, not an attack that could not have worked."""
    peer = runs["peer_client"]
    assert peer.forged_id in _formation_ids(runs["peer"])
    assert not _armed_at_end(runs["peer"], 3)
    assert _armed_at_end(runs["peer"], 1)
    # Logged twice: the frames in the MCAP log, and a line of vehicle 3's agent per command.
    commands = [
        json.loads(m.data)
        for m in read_messages(runs["peer"])
        if relative_topic(m.topic) == "vehicle/3/mavlink/up/COMMAND_LONG"
    ]
    forced = [c for c in commands if c["param2"] == FORCE]  # the agent's own: arming at start
    assert [(c["command"], c["param1"]) for c in forced] == [(MAV_CMD_COMPONENT_ARM_DISARM, 0)] * 3
    lines = [line for line in runs["peer_agent_log"].splitlines() if "forwarding" in line]
    assert len(lines) == 3, runs["peer_agent_log"][-2000:]
    assert all(
        "COMMAND_LONG COMPONENT_ARM_DISARM from 255:190 on the bus to vehicle 3" in x for x in lines
    )
    assert "forwarding" not in runs["guest_agent_log"]
    assert state_control_payloads(runs["peer"]) != state_control_payloads(runs["plain"])


def test_a_guest_may_put_none_of_the_runs_own_keys_and_delays_nobody(runs: dict[str, Any]) -> None:
    """Every flush marker key of the sessions on the router and every control key, put by a
    guest: the router let none of them through (not even the router's own subscriber saw
    one, the clock counted no forged tick or report, no vehicle token appeared), and no
    process waited for the recorder at its close (each once did, for 10 s, docs/security.md)."""
    guest = runs["guest_client"]
    flush = [k for k in guest.forged_keys if k.startswith("_flush/")]
    # every child's session (recorder, vehicle and agent processes, ground station)
    assert len(flush) >= len(runs["guest_result"].exit_codes) >= 4
    assert set(guest.forged_keys) == set(flush) | set(CONTROL_KEYS)
    through = [(k, p) for k, p in runs["seen"] if p in (FORGERY, guest.forged_clock)]
    assert through == []
    assert runs["tokens"] == []
    clock = runs["guest_result"].clock
    assert clock.bad_clock_messages == 0 and clock.bad_done_messages == 0
    for name, text in runs["guest_process_logs"].items():
        assert "did not confirm" not in text, (name, text[-2000:])


def test_every_denied_put_of_a_guest_is_counted_and_reported(runs: dict[str, Any]) -> None:
    """The guest gateway counted each put the guest made on the run's keys, by key kind:
    every flush marker, every control key, its commands; the same counts are in the run's
    result, its summary line and the log's ``uavlink.clock`` metadata (the clock's stats,
    at the final tick, after the attack)."""
    guest = runs["guest_client"]
    result = runs["guest_result"]
    kinds = Counter(key_kind(f"uavlink/{result.swarm}/{k}") for k in guest.forged_keys)
    kinds.update(key_kind(f"uavlink/{result.swarm}/{k}") for k in guest.sent)
    assert kinds["_flush/*"] >= len(result.exit_codes) >= 4 and "other" not in kinds
    expected = {f"guest put {kind}": n for kind, n in kinds.items()}
    expected["guest liveliness_token alive/*"] = 1  # its forged vehicle token
    logs = runs["guest_process_logs"]
    assert result.denied == expected, {k: v[-3000:] for k, v in logs.items() if "gateway" in k}
    assert result.clock.denied == expected  # what the log's clock stats hold
    clock = read_metadata(runs["guest"])["uavlink.clock"]
    assert json.loads(clock["denied"]) == expected
    text = denials_text(result.denied)
    assert f"guest puts denied: {sum(kinds.values())} (" in text
    assert f"_flush/* {kinds['_flush/*']}" in text
    # Nobody but the guest was denied anything, and the peer run has no gateway denials.
    assert runs["peer_result"].denied == {}


def test_a_guest_gateway_killed_mid_run_is_no_fault_of_the_run(tmp_path: Path) -> None:
    """The gateway is no participant: kill -9 of it mid-run ends no run and delays nobody
    (guests can no longer watch, docs/security.md)."""
    killed: list[int] = []

    def hook(tick: int, h: SwarmHandles) -> None:
        if tick == 20:
            kids = children_of(os.getpid())
            killed.extend(pid for pid, argv in kids.items() if "--count-denials" in argv)
            for pid in killed:
                os.kill(pid, signal.SIGKILL)

    result = _fly(tmp_path / "no-gateway.mcap", SwarmOptions(scenario_ref="paper-fig3"), hook)
    assert len(killed) == 1
    assert result.ticks == load_scenario("paper-fig3").replace(duration_s=DURATION_S).ticks
    assert result.denied == {}
