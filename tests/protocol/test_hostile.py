"""A bounded hostile Zenoh client against a running swarm (docs/swarm.md "Bad input").

The client is a Zenoh session on the swarm's own loopback router (the launcher's, port and
swarm name fresh per run), started from the run's tick hook. It is an insider: it holds a
peer's credentials (a user of the run's `--zenoh-config` dictionary, allowed everything
under the swarm, docs/security.md), so what it sends reaches every process, and this tests
the validation at each process's edge behind the router's access control
(tests/integration/test_trust.py tests the access control). Over ten rounds
(ticks 20–56 of 150, a few hundred messages in all) it sends garbage bytes, wrong types,
NaN/inf/1e308, deeply nested JSON, states of unknown ids, replayed (duplicate-seq) states,
forged clock ticks and lockstep reports, malformed formations and obstacles. None of it
carries well-formed authority, so the run must be the same as one without the attack:
every process alive at the end, the same state/control/formation payloads in the log, and
the refused input counted where docs/swarm.md says.
"""

from __future__ import annotations

import contextlib
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgspec
import pytest
import zenoh

from uavlink.analysis.report import compute_report, load_run
from uavlink.bus import records
from uavlink.bus.keys import parse_key
from uavlink.bus.messages import Clock, FormationCommand, LockstepDone, State, decode, encode
from uavlink.bus.session import ZenohOptions, zenoh_config
from uavlink.bus.trust import Credentials
from uavlink.engines.swarm import SwarmHandles, SwarmOptions, SwarmResult, run_swarm
from uavlink.log.reader import read_messages, read_metadata
from uavlink.scenario import load_scenario

pytestmark = pytest.mark.slow

DURATION_S = 3.0
ATTACK_TICKS = range(20, 60, 4)  # ten rounds
NESTED = b"[" * 9000 + b"]" * 9000  # 18 KB: deeper than msgspec decodes
IDS = (1, 2, 3)
INSIDER = Credentials("insider", "a-peer-password-for-the-test")


class Attacker:
    """The hostile client, driven by the run's tick hook (bounded: ten rounds)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.session: Any = None
        self.recent: dict[int, list[bytes]] = defaultdict(list)  # real states, to replay
        self.seen: dict[int, set[int]] = defaultdict(set)  # their seqs (a failure's witness)
        self.sent: dict[str, int] = defaultdict(int)
        self.alive_at_end: dict[str, bool] = {}
        self.ticks: int = 0

    def _put(self, h: SwarmHandles, kind: str, payload: bytes, count: str) -> None:
        # (blocking, not Zenoh's default of dropping under congestion: a round is a burst
        # of 18 KB payloads, and the counts below are exact)
        self.session.put(
            f"uavlink/{h.swarm}/{kind}", payload, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.sent[count] += 1

    def _on_state(self, sample: Any) -> None:
        parsed = parse_key(str(sample.key_expr))
        if parsed is not None and parsed.sysid in IDS:
            recent = self.recent[parsed.sysid]
            recent.append(sample.payload.to_bytes())
            del recent[:-10]
            # (its own bad states come back to it too: a session hears its own puts)
            with contextlib.suppress(msgspec.MsgspecError):
                self.seen[parsed.sysid].add(decode(recent[-1], State).seq)

    def __call__(self, tick: int, h: SwarmHandles) -> None:
        if self.session is None:
            options = ZenohOptions(
                swarm=h.swarm, mode="client", connect=(h.zenoh_endpoint,), credentials=INSIDER
            )
            self.session = zenoh.open(zenoh_config(options))
            self.session.declare_subscriber(f"uavlink/{h.swarm}/vehicle/*/state", self._on_state)
            self.token = self.session.liveliness().declare_token(
                f"uavlink/{h.swarm}/alive/agent/100000"
            )
        if tick in ATTACK_TICKS:
            self.round(tick, h)
        if tick == self.ticks:
            self.alive_at_end = {name: c.alive() for name, c in h.children.items()}

    def round(self, k: int, h: SwarmHandles) -> None:
        t = k * self.period_s
        for payload in (
            encode(Clock(tick=10**6, t=10**6 * self.period_s)),  # a jump ahead
            encode(Clock(tick=k + 1, t=-1.0)),  # the next tick, going back in time
            encode(Clock(tick=k, t=t + 0.5)),  # this tick at another time
            encode(Clock(tick=k + 1, t=99.0)),  # the next tick, later, at the wrong time
            b'{"tick": 1e400, "t": 0}',
            b'{"tick": -1, "t": NaN}',
            NESTED,
            b"\xff\x00 not json",
        ):
            self._put(h, "clock", payload, "clock")
        for kind, payload in (
            ("lockstep/agent/1", encode(LockstepDone(role="agent", id=1, tick=10**6))),
            ("lockstep/vehicle/2", encode(LockstepDone(role="vehicle", id=2, tick=k + 5))),
            ("lockstep/agent/77", encode(LockstepDone(role="agent", id=77, tick=k))),
            ("lockstep/agent/3", encode(LockstepDone(role="agent", id=1, tick=k))),
            ("lockstep/ground/0", NESTED),
            ("lockstep/ground/0", b'{"role": 5}'),
        ):
            self._put(h, kind, payload, "done")
        for sysid in IDS:
            for payload in (
                NESTED,
                b"\x00\x01garbage",
                b'{"sysid": "one", "seq": [], "t": {}, "p": 1, "v": null}',
                b'{"sysid": %d, "seq": 1, "t": 1e308, "p": [0, 0, 0], "v": [0, 0, 0]}' % sysid,
                b'{"sysid": %d, "seq": 1, "t": 0, "p": [1e308, 0, 0], "v": [0, 0, 0]}' % sysid,
                b'{"sysid": %d, "seq": 1, "t": 0, "p": [1e400, 0, 0], "v": [0, 0, 0]}' % sysid,
                b'{"sysid": %d, "seq": 1, "t": 0, "p": [0, 0], "v": [0, 0, 0]}' % sysid,
            ):
                self._put(h, f"vehicle/{sysid}/state", payload, "payload")
            if self.recent[sysid]:  # a real state again: a duplicate seq
                self._put(h, f"vehicle/{sysid}/state", self.recent[sysid][0], "replayed")
            for kind in ("control", "link", "status"):
                self._put(h, f"vehicle/{sysid}/{kind}", NESTED, "payload")
                self._put(h, f"vehicle/{sysid}/{kind}", b"\xfe\xff", "payload")
            # a process's records (uavlink.bus.records): garbage, a record cut short, a
            # kind not of the role, a vehicle id of 0, and well-formed records of payloads
            # that fail their kind's schema
            frame = records.pack([(sysid, records.DOWN, round(t * 1e9), b"\xfd\x00")])
            control = records.pack([(sysid, records.CONTROL, round(t * 1e9), NESTED)])
            for role, payload in (
                ("vehicle", b"\xfe\xff"),
                ("vehicle", frame[:-1]),
                ("vehicle", control),
                ("agent", frame),
                ("agent", records.pack([(0, records.LINK, 0, b"{}")])),
                ("agent", control),
                ("agent", records.pack([(sysid, records.LINK, round(t * 1e9), b"[]")])),
            ):
                self._put(h, f"records/{role}/{sysid}", payload, "records")
        for sysid in (0, 4, 99, 255, 256, 100000):
            state = State(sysid=sysid, seq=k, t=t, p=[0.0, 0.0, 3000.0], v=[160.0, 0.0, 0.0])
            self._put(h, f"vehicle/{sysid}/state", encode(state), "unknown id")
        for payload in (
            b'{"id":9,"name":"x","t_start":-5,"offsets":{"x":[1,2,3]},"offsets_frame":{},'
            b'"p0":[0,0,0],"v0":[0,0,0]}',
            b'{"id":9,"name":"x","t_start":1e400,"offsets":{},"offsets_frame":{},'
            b'"p0":[0,0,0],"v0":[0,0,0]}',
            b'{"id":9,"name":"x","t_start":5,"offsets":{"1":[0,0]},"offsets_frame":{},'
            b'"p0":[0,0,0],"v0":[0,0,0]}',
            NESTED,
            b"{}",
        ):
            self._put(h, "ground/formation", payload, "formation")
        for payload in (NESTED, b'{"t": 0, "spheres": [{"c": [0, 0], "r": -1}]}', b"null"):
            self._put(h, "obstacles", payload, "obstacles")

    def close(self) -> None:
        if self.session is not None:
            self.token.undeclare()
            self.session.close()


def _fly(tmp_path: Path, name: str, hook: Any = None) -> tuple[Path, SwarmResult]:
    sc = load_scenario("paper-fig3").replace(duration_s=DURATION_S)
    path = tmp_path / f"{name}.mcap"
    dictionary = tmp_path / "peers.txt"
    dictionary.write_text(f"{INSIDER.user}:{INSIDER.password}\n")
    config = tmp_path / "router.json5"
    config.write_text(
        json.dumps({"transport": {"auth": {"usrpwd": {"dictionary_file": str(dictionary)}}}})
    )
    options = SwarmOptions(scenario_ref="paper-fig3", zenoh_config=str(config))
    result = run_swarm(sc, path, options, hook=hook)
    return path, result


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("hostile")
    sc = load_scenario("paper-fig3").replace(duration_s=DURATION_S)
    clean_path, clean = _fly(tmp, "clean")
    attacker = Attacker(sc.period_ms / 1000.0)
    attacker.ticks = sc.ticks
    try:
        attacked_path, attacked = _fly(tmp, "attacked", hook=attacker)
    finally:
        attacker.close()
    return {
        "clean": (clean_path, clean),
        "attacked": (attacked_path, attacked),
        "attacker": attacker,
        "ticks": sc.ticks,
    }


def _kind(topic: str) -> str | None:
    parsed = parse_key(topic)
    return None if parsed is None else parsed.kind


def _payloads(path: Path, kinds: tuple[str, ...]) -> dict[tuple[int | None, str], list[bytes]]:
    """Payloads per (vehicle, kind) of the scenario's vehicles; a byte-identical repeat (a
    replayed sample) counted once."""
    out: dict[tuple[int | None, str], list[bytes]] = defaultdict(list)
    for msg in read_messages(path):
        parsed = parse_key(msg.topic)
        if parsed is None or parsed.kind not in kinds or parsed.sysid not in (None, *IDS):
            continue
        if msg.data not in out[(parsed.sysid, parsed.kind)]:
            out[(parsed.sysid, parsed.kind)].append(msg.data)
    return out


def test_every_process_survives_and_the_clock_keeps_its_pace(runs: dict[str, Any]) -> None:
    attacker: Attacker = runs["attacker"]
    _, result = runs["attacked"]
    assert sum(attacker.sent.values()) > 300  # the attack happened (bounded: ten rounds)
    assert attacker.alive_at_end and all(attacker.alive_at_end.values()), attacker.alive_at_end
    assert result.lost == [] and not result.recorder_died
    assert result.ticks == runs["ticks"]  # every tick, none skipped by a forged report
    assert result.clock.ticks_published == runs["ticks"] + 1
    assert result.clock.deadline_misses == 0  # every real report taken, the final one too


def test_the_clock_counts_forged_ticks_and_reports_and_the_log_says_so(
    runs: dict[str, Any],
) -> None:
    attacker: Attacker = runs["attacker"]
    path, result = runs["attacked"]
    assert 0 < result.clock.bad_clock_messages <= attacker.sent["clock"]
    assert 0 < result.clock.bad_done_messages <= attacker.sent["done"]
    metadata = read_metadata(path)
    clock = metadata["uavlink.clock"]
    assert int(clock["bad_clock_messages"]) == result.clock.bad_clock_messages
    assert int(clock["bad_done_messages"]) == result.clock.bad_done_messages
    assert int(clock["ticks_published"]) == runs["ticks"] + 1
    recording = metadata["uavlink.recording"]
    assert int(recording["invalid"]) > 0
    by_kind = json.loads(recording["invalid_by_kind"])
    assert {"state", "clock", "ground/formation", "obstacles"} <= by_kind.keys(), by_kind
    # of the records: each malformed sample once, each record failing its schema by kind
    assert by_kind["records"] == 5 * len(IDS) * len(ATTACK_TICKS), by_kind
    assert by_kind["control"] >= 3 * len(IDS) * len(ATTACK_TICKS), by_kind
    assert int(recording["failed"]) == 0
    clean_clock = read_metadata(runs["clean"][0])["uavlink.clock"]
    assert clean_clock["bad_clock_messages"] == clean_clock["bad_done_messages"] == "0"


def test_the_station_reports_what_it_refused(runs: dict[str, Any]) -> None:
    path, _ = runs["attacked"]
    events = [json.loads(m.data) for m in read_messages(path) if _kind(m.topic) == "ground/event"]
    (bad,) = [e for e in events if e["kind"] == "bad_input"]
    for kind in ("clock", "ground/formation"):
        assert f"{kind} " in bad["detail"], bad
    # (the run's station shows no monitor, so it takes no states: the recorder's count
    # of them is checked above, the agents' below)
    assert "state " not in bad["detail"], bad
    clean_events = [
        json.loads(m.data)
        for m in read_messages(runs["clean"][0])
        if _kind(m.topic) == "ground/event"
    ]
    assert not [e for e in clean_events if e["kind"] == "bad_input"]


def test_the_attack_changed_nothing_in_the_flight(runs: dict[str, Any]) -> None:
    kinds = ("state", "control", "ground/formation", "obstacles")
    clean = _payloads(runs["clean"][0], kinds)
    attacked = _payloads(runs["attacked"][0], kinds)
    assert clean.keys() == attacked.keys()
    for channel in clean:
        assert attacked[channel] == clean[channel], _differences(channel, clean, attacked, runs)
    report_clean = compute_report(load_run(runs["clean"][0]))
    report_attacked = compute_report(load_run(runs["attacked"][0]))
    assert report_attacked["final"] == report_clean["final"]
    assert report_attacked["vehicles"] == list(IDS)


def _differences(
    channel: tuple[int | None, str],
    clean: dict[tuple[int | None, str], list[bytes]],
    attacked: dict[tuple[int | None, str], list[bytes]],
    runs: dict[str, Any],
) -> str:
    """What differs on a channel, and for states whether the attacker's own subscription
    saw the seqs the log lacks (then the log lost them; if not, they were never published)."""
    sysid, kind = channel
    if kind not in ("state", "control"):
        return f"{channel}: {len(clean[channel])} payloads clean, {len(attacked[channel])} attacked"
    seqs = {name: {json.loads(d)["seq"] for d in log[channel]} for name, log in (
        ("clean", clean), ("attacked", attacked))}  # fmt: skip
    lacks = sorted(seqs["clean"] - seqs["attacked"])
    extra = sorted(seqs["attacked"] - seqs["clean"])
    text = f"{channel}: the attacked log lacks seqs {lacks[:10]}, has others {extra[:10]}"
    if kind == "state" and sysid is not None:
        seen = runs["attacker"].seen[sysid]
        text += f"; the attacker's subscription saw {sorted(set(lacks) & seen)[:10]} of those"
    misses = {i: s["deadline_misses"] for i, s in _last_statuses(runs["attacked"][0]).items()}
    return text + f"; agents' deadline misses {misses}"


def _last_statuses(path: Path) -> dict[int, dict[str, Any]]:
    """The last ``status`` of each of the scenario's agents in a log."""
    last: dict[int, dict[str, Any]] = {}
    for msg in read_messages(path):
        parsed = parse_key(msg.topic)
        if parsed is not None and parsed.kind == "status" and parsed.sysid in IDS:
            last[parsed.sysid] = json.loads(msg.data)
    return last


def test_agents_and_vehicles_report_the_bad_input_they_refused(runs: dict[str, Any]) -> None:
    """The agent side (its own branch): each agent's status counts what it refused."""
    last = _last_statuses(runs["attacked"][0])
    assert set(last) == set(IDS)
    for sysid, status in last.items():
        assert sum(status.get("bad_input", {}).values()) > 0, (sysid, status)


def test_formation_commands_in_the_log_are_the_stations(runs: dict[str, Any]) -> None:
    path, _ = runs["attacked"]
    held = [json.loads(m.data) for m in read_messages(path) if _kind(m.topic) == "ground/formation"]
    assert held and all(FormationCommand(**c).id in (1, 2) for c in held)
