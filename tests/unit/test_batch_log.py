"""The batch engine's log payloads, written many at once (JsonTemplate, compiled.json_records,
LogWriter.write_framed, chunks compressed in the writer's thread), against the same run
logged one payload at a time through ``encode(State(...))`` and ``LogWriter.write_many``,
as the engine logged before: the same messages, byte for byte, read back with mcap."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from uavlink.bus.messages import Control, Link, State, encode
from uavlink.control import compiled
from uavlink.engines.batch import BatchEngine
from uavlink.engines.batch_frames import BOOL, FLOAT, INT, TABLE, JsonTemplate
from uavlink.log.writer import MESSAGE_HEADER_SIZE, LogWriter, run_metadata
from uavlink.scenario import Scenario, load_scenario

EPOCH_NS = 1_750_000_000_123_456_789


def _payloads(records: np.ndarray, ends: np.ndarray) -> list[bytes]:
    starts = [0, *ends[:-1].tolist()]
    return [
        bytes(records[a + MESSAGE_HEADER_SIZE : b])
        for a, b in zip(starts, ends.tolist(), strict=True)
    ]


_ONE_FLOAT = JsonTemplate([[b"[", FLOAT, b"]"]])


@settings(max_examples=3000, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_a_float_is_written_as_msgspec_writes_it(x: float) -> None:
    """Every float (negative, tiny, subnormal, huge, -0.0, integral, NaN and inf as null)."""
    records, ends = _ONE_FLOAT.frame(np.array([x]), np.zeros(0, dtype=np.int64))
    assert _payloads(records, ends) == [msgspec.json.encode([x])]


@pytest.mark.parametrize(
    "x",
    [0.0, -0.0, 1.0, -1.0, 5000.0, -3.0, 1e14, -1e14, 999999999999999.0, 1e15, -1e15, 1e16,
     2.0**53, 1e22, 1e-7, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
     0.1, 1 / 3, -2.5e-7, math.nan, math.inf, -math.inf, 0.5, 123456789012345.0],
)  # fmt: skip
def test_edge_floats_are_written_as_msgspec_writes_them(x: float) -> None:
    records, ends = _ONE_FLOAT.frame(np.array([x]), np.zeros(0, dtype=np.int64))
    assert _payloads(records, ends) == [msgspec.json.encode([x])]


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(allow_nan=False, allow_infinity=False), st.integers(-(2**62), 2**62),
            st.integers(0, 5), st.integers(0, 511),
            st.lists(st.floats(width=64), min_size=0, max_size=4),
        ),
        min_size=1, max_size=8,
    )
)  # fmt: skip
def test_messages_of_every_slot_are_msgspec_s(
    rows: list[tuple[float, int, int, int, list[float]]],
) -> None:
    """Messages of several shapes in one call: floats, ints (negative too), booleans, table
    entries, a variable number of floats each; what msgspec writes for the same values."""
    from uavlink.core.inversion import Saturation

    table = [msgspec.json.encode(Saturation.names(m)) for m in range(512)]
    messages, floats, ints, expected = [], [], [], []
    for x, i, b, mask, extra in rows:
        parts: list[bytes | str] = [b'{"x":', FLOAT, b',"i":', INT, b',"b":', BOOL,
                                    b',"s":', TABLE, b',"e":[']  # fmt: skip
        for j in range(len(extra)):
            parts += [b"," if j else b"", FLOAT]
        messages.append([*parts, b"]}"])
        floats += [x, *extra]
        ints += [i, b, mask]
        expected.append(
            msgspec.json.encode(
                {"x": x, "i": i, "b": b > 0, "s": Saturation.names(mask), "e": extra}
            )
        )
    template = JsonTemplate(messages, table)
    records, ends = template.frame(np.array(floats), np.array(ints, dtype=np.int64))
    assert _payloads(records, ends) == expected


def test_template_checks_its_values() -> None:
    template = JsonTemplate([[b"[", FLOAT, b",", INT, b"]"]])
    with pytest.raises(ValueError, match="want 1 floats and 1 ints"):
        template.frame(np.zeros(2), np.zeros(1, dtype=np.int64))
    with pytest.raises(ValueError, match="without a table"):
        JsonTemplate([[TABLE]])
    assert compiled.JSON_INTEGRAL_LIMIT == 1e15


class _OneByOne(BatchEngine):
    """The engine logging as before: each payload through encode(State(...)) (and
    control_payload, link_payload), each tick's payloads through LogWriter.write_many."""

    def _state_payloads(self, k: int, t: float, vel: np.ndarray) -> list[bytes]:
        """The ``state`` payloads of tick ``k`` one by one through :func:`encode` (what
        :attr:`BatchTemplates.state` writes at once; the tests compare them)."""
        pos, vl = self.state[:, :3].tolist(), vel.tolist()
        return [
            encode(State(sysid=sysid, seq=k, t=t, p=p, v=v))
            for sysid, p, v in zip(self.sysids, pos, vl, strict=True)
        ]

    def _log_state(self, k: int, t: float, vel: np.ndarray) -> None:
        assert self.log is not None
        payloads = self._state_payloads(k, t, vel)
        fox = self._foxglove()
        if self.formation_index != self._foxglove_formation:
            self._foxglove_formation = self.formation_index
            item = self.scenario.schedule[self.formation_index]
            p0, v0 = self.scenario.reference(item.t_s)
            fox.formation(
                item.t_s, p0.tolist(), v0.tolist(),
                dict(zip(self.sysids, self.offsets.tolist(), strict=True)),
            )  # fmt: skip
        self._logged_t.append(t)
        self._logged_p.append(self.state[:, :3])
        self._logged_v.append(vel)
        fox.states(t, self.sysids, self.state[:, :3].tolist(), vel.tolist())
        self.log.write_many(self.channels("state", State), t, payloads)

    def _log_control_links(self, k, t, out, tau, sample_tick, lost) -> None:  # type: ignore[no-untyped-def]
        assert self.log is not None
        control = self._control_payloads(k, t, out.law, out.inputs, out.achieved, out.flags)
        self.log.write_many(self.channels("control", Control), t, control)
        links = self._link_payloads(k, t, tau, sample_tick, lost)
        self.log.write_many(self.channels("link", Link), t, links)


def _run(
    engine_type: type[BatchEngine], scenario: Scenario, path: Path, **log_options: object
) -> None:
    with LogWriter(path, epoch_ns=EPOCH_NS, chunk_size=64 * 1024, **log_options) as log:  # type: ignore[arg-type]
        log.metadata("uavlink.run", run_metadata(
            scenario_name=scenario.name, scenario_text=scenario.text, seed=scenario.seed,
            engine="batch", swarm="batch", epoch_ns=EPOCH_NS,
        ))  # fmt: skip
        engine_type(scenario, log=log).run()


def _messages(path: Path) -> list[tuple[str, int, int, int, bytes]]:
    with open(path, "rb") as f:
        return [
            (channel.topic, m.sequence, m.log_time, m.publish_time, m.data)
            for _, channel, m in make_reader(f).iter_messages(log_time_order=False)
        ]


@pytest.mark.parametrize(
    ("name", "duration_s"), [("ring12-v-to-line", 4.0), ("paper-fig6", 3.0), ("paper-fig3", 2.0)]
)
def test_batch_log_payloads_are_those_encoded_one_by_one(
    tmp_path: Path, name: str, duration_s: float
) -> None:
    """Every message of a short logged run (states, controls with saturation names, links
    with losses and samples not yet received, formations, obstacles, Foxglove frames): the
    same topic, sequence, times and payload bytes, in the same order, as the run logged one
    payload at a time; the same channels (ids too) and schemas."""
    scenario = load_scenario(name).replace(duration_s=duration_s)
    if name == "ring12-v-to-line":  # links with no sample yet, as before_start = "none" has
        delay = dataclasses.replace(scenario.delay, before_start="none")
        scenario = scenario.replace(delay=delay)
    _run(_OneByOne, scenario, tmp_path / "before.mcap")
    _run(BatchEngine, scenario, tmp_path / "after.mcap", background=True, compression_level=1)
    before, after = _messages(tmp_path / "before.mcap"), _messages(tmp_path / "after.mcap")
    assert len(before) > 500
    assert after == before
    kinds = {topic.rsplit("/", 1)[-1] for topic, *_ in after}
    assert {"state", "control", "link", "formation", "obstacles", "tf", "scene", "fix"} <= kinds
    # several Foxglove frames (10 Hz), scenes and fixes (2 Hz) of every vehicle, with trails
    counts = {
        kind: sum(t.endswith("/" + kind) for t, *_ in after) for kind in ("tf", "scene", "fix")
    }
    assert counts["tf"] >= 10 * duration_s and counts["scene"] >= 2 * duration_s
    assert counts["fix"] == counts["scene"] * len(scenario.vehicle_ids)
    scenes = [msgspec.json.decode(d) for t, _, _, _, d in after if t.endswith("/scene")]
    assert any(e["id"].startswith("trail/") for e in scenes[-1]["entities"])
    with open(tmp_path / "before.mcap", "rb") as a, open(tmp_path / "after.mcap", "rb") as b:
        sa, sb = make_reader(a).get_summary(), make_reader(b).get_summary()
    assert sa is not None and sb is not None
    assert {i: (c.topic, c.schema_id) for i, c in sa.channels.items()} == {
        i: (c.topic, c.schema_id) for i, c in sb.channels.items()
    }
    assert {i: (s.name, s.data) for i, s in sa.schemas.items()} == {
        i: (s.name, s.data) for i, s in sb.schemas.items()
    }
    assert sa.statistics == sb.statistics
    if name == "ring12-v-to-line":  # the cases the templates have slots for, really there
        links = [msgspec.json.decode(d) for t, _, _, _, d in after if t.endswith("/link")]
        samples = [s for link in links for s in link["neighbours"]]
        assert any(s["sample_t"] is None for s in samples)
        assert any(s["dropped"] for s in samples)
    if name == "paper-fig6":
        controls = [msgspec.json.decode(d) for t, _, _, _, d in after if t.endswith("/control")]
        assert any(c["saturated"] for c in controls)
