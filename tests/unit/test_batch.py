"""The batch engine on the paper's scenarios, read back from the MCAP logs it writes."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from log_helpers import BatchLogs
from mcap.reader import make_reader
from paper_criteria import (
    FIG3_SCENARIOS,
    FIG6_SCENARIOS,
    SAFETY_DISTANCE_M,
    assert_meets_fig3,
    assert_meets_fig6,
)

from uavlink.analysis.report import compute_report, load_run
from uavlink.bus.keys import parse_key
from uavlink.engines.batch import run_batch
from uavlink.log.reader import read_messages, read_run_metadata, scan_log
from uavlink.scenario import load_scenario

pytestmark = pytest.mark.slow


def _session_report(request: pytest.FixtureRequest, name: str) -> dict:
    """The session fixture's report of bundled ``name`` (conftest: paper-fig3-tvd →
    fig3_tvd_report), flown once by the batch engine."""
    return request.getfixturevalue(name.removeprefix("paper-").replace("-", "_") + "_report")


@pytest.mark.parametrize("name", FIG3_SCENARIOS)
def test_paper_fig3_meets_the_papers_result(name: str, request: pytest.FixtureRequest) -> None:
    """paper-fig3, and paper-fig3-tvd (a time-varying delay), meet Figs. 3-5's result."""
    assert_meets_fig3(_session_report(request, name))


@pytest.mark.parametrize("name", FIG6_SCENARIOS)
def test_paper_fig6_avoids_every_obstacle_and_ends_in_line(
    name: str, request: pytest.FixtureRequest
) -> None:
    """paper-fig6, and paper-fig6-tvd (a time-varying delay), meet Figs. 6-8's result."""
    assert_meets_fig6(_session_report(request, name))


def test_paper_fig6_without_the_obstacle_term_enters_a_sphere(tmp_path: Path) -> None:
    """The obstacles are really in the way: switch Eq. 14 off and a vehicle flies into one."""
    sc = load_scenario("paper-fig6")
    sc = sc.replace(gains=dataclasses.replace(sc.gains, obstacles_enabled=False), duration_s=180.0)
    path = tmp_path / "no-obstacle-term.mcap"
    run_batch(sc, str(path), mavlink=False)  # (its states only)
    assert compute_report(load_run(path))["min_obstacle_clearance_m"] < 0.0


@pytest.mark.parametrize("name", ["paper-fig6", "ring12-v-to-line"])
def test_the_run_kept_in_memory_is_what_the_log_reads_back(tmp_path: Path, name: str) -> None:
    """`uavlink run --engine batch` reports from the engine's RunData, not a second pass over
    the log: the same RunData, array for array, so the same report (obstacles, a
    reconfiguration, saturation counts)."""
    sc = load_scenario(name)
    sc = sc.replace(duration_s=min(sc.duration_s, 70.0))
    path = tmp_path / "run.mcap"
    result = run_batch(sc, str(path), mavlink=False)
    kept, read = result.run, load_run(path)
    assert kept is not None
    for name_ in (
        "ids",
        "formations",
        "control_samples",
        "saturated_samples",
        "t_span",
        "metadata",
    ):
        assert getattr(kept, name_) == getattr(read, name_), name_
    for name_ in ("t", "p", "v"):
        np.testing.assert_array_equal(getattr(kept, name_), getattr(read, name_))
    assert [(c.tolist(), r) for c, r in kept.obstacles] == [
        (c.tolist(), r) for c, r in read.obstacles
    ]
    assert compute_report(kept) == compute_report(read)
    assert len(read.formations) >= 1 and read.control_samples == sc.ticks * len(read.ids)


@pytest.fixture(scope="module")
def short_log(batch_logs: BatchLogs) -> Path:
    """4 s of paper-fig3 as `uavlink run --engine batch` logs it: with MAVLink."""
    return batch_logs.log(load_scenario("paper-fig3").replace(duration_s=4.0))


def test_log_layout_schemas_and_metadata(fig3_log: Path, short_log: Path) -> None:
    no_mavlink = {ch.topic for ch in scan_log(fig3_log).channels.values()}
    with open(short_log, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        topics = {ch.topic for ch in summary.channels.values()}
        for ch in summary.channels.values():
            if ch.message_encoding == "mavlink2":  # raw frames: no schema (docs/logs.md)
                assert ch.schema_id == 0 and "/mavlink/" in ch.topic
                continue
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            assert schema.name.startswith(("uavlink.", "foxglove."))  # docs/foxglove.md
    for sysid in (1, 2, 3):
        for kind in ("state", "control", "link"):
            assert f"vehicle/{sysid}/{kind}" in topics
    assert "ground/formation" in topics
    assert "obstacles" in topics
    for kind in ("mavlink/down", "mavlink/up", "status"):  # a swarm log's (docs/logs.md)
        assert f"vehicle/1/{kind}" in topics
    assert {"clock", "clock/stats", "ground/event"} <= topics
    assert not any("/mavlink/" in t for t in no_mavlink)  # --no-mavlink
    assert topics - no_mavlink == {t for t in topics if "/mavlink/" in t}
    assert read_run_metadata(fig3_log)["mavlink"] == "false"
    meta = read_run_metadata(short_log)
    assert meta["engine"] == "batch" and meta["mavlink"] == "true"
    assert meta["scenario"] == "paper-fig3"
    assert meta["seed"] == "1"
    assert "[[vehicles]]" in meta["scenario_text"]
    assert int(meta["epoch_ns"]) > 0


def test_every_payload_validates_against_its_channel_schema(short_log: Path) -> None:
    with open(short_log, "rb") as stream:
        reader = make_reader(stream)
        validators = {}
        seen = 0
        for schema, channel, message in reader.iter_messages():
            if schema is None:  # a raw MAVLink channel
                continue
            if channel.id not in validators:
                validators[channel.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            if message.sequence % 97 == 0 or parse_key(channel.topic).kind in (
                "ground/formation",
                "obstacles",
            ):
                validators[channel.id].validate(json.loads(message.data))
                seen += 1
    assert seen > 100


def test_state_sequence_has_no_gaps_and_log_time_is_sim_time(fig3_log: Path) -> None:
    meta = read_run_metadata(fig3_log)
    epoch = int(meta["epoch_ns"])
    seqs = []
    for msg in read_messages(fig3_log, topics=["vehicle/2/state"]):
        body = json.loads(msg.data)
        seqs.append(body["seq"])
        assert msg.log_time_ns == epoch + round(body["t"] * 1e9)
    assert seqs == list(range(len(seqs)))
    assert len(seqs) == load_scenario("paper-fig3").ticks + 1


def test_link_log_shows_the_delay_actually_used(fig3_log: Path) -> None:
    entries = [json.loads(m.data) for m in read_messages(fig3_log, topics=["vehicle/3/link"])]
    early, later = entries[10], entries[1000]
    assert [n["id"] for n in later["neighbours"]] == [1, 2]
    for n in early["neighbours"]:  # t = 0.2 s < τ: the initial state (paper-notes)
        assert n["sample_t"] == 0.0
        assert n["delay_s"] == pytest.approx(early["t"])
    for n in later["neighbours"]:
        assert n["delay_s"] == pytest.approx(0.5)
        assert n["sample_t"] == pytest.approx(later["t"] - 0.5)
        assert n["dropped"] is False


def _payloads(path: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    for msg in read_messages(path):
        kind = parse_key(msg.topic).kind
        if kind in ("state", "control", "link"):
            out.setdefault(msg.topic, []).append(msg.data)
    return out


def test_two_runs_with_one_seed_are_byte_identical(tmp_path: Path) -> None:
    sc = load_scenario("ring12-v-to-line").replace(duration_s=8.0)
    run_batch(sc, str(tmp_path / "a.mcap"))
    run_batch(sc, str(tmp_path / "b.mcap"))
    a, b = _payloads(tmp_path / "a.mcap"), _payloads(tmp_path / "b.mcap")
    assert a.keys() == b.keys()
    assert len(a) == 36
    for topic in a:
        assert a[topic] == b[topic], topic
    run_batch(sc.replace(seed=sc.seed + 1), str(tmp_path / "c.mcap"))
    c = _payloads(tmp_path / "c.mcap")
    assert any(a[t] != c[t] for t in a)  # the seed matters (losses, phases)


def test_lossy_sinusoidal_links_are_logged(tmp_path: Path) -> None:
    sc = load_scenario("ring12-v-to-line").replace(duration_s=10.0)
    run_batch(sc, str(tmp_path / "r.mcap"))
    delays, dropped, total = [], 0, 0
    for msg in read_messages(tmp_path / "r.mcap", topics=["vehicle/5/link"]):
        for n in json.loads(msg.data)["neighbours"]:
            if n["sample_t"]:  # not the initial state (t = 0), used until τ
                delays.append(n["delay_s"])
                total += 1
                dropped += n["dropped"]
                assert n["delay_s"] >= n["tau_s"] - 1e-9
    assert 0.3 - 1e-9 <= min(delays) and max(delays) <= 0.7 + 0.02 * 20
    assert 0.02 < dropped / total < 0.09  # 5 % loss


def test_convergence_at_tau_half_second_on_the_ring(tmp_path: Path) -> None:
    report = compute_report(load_run(_fly(tmp_path, "ring12-v-to-line")))
    assert report["final"]["shape_error_m"] < 1.0
    assert report["min_separation_m"] > SAFETY_DISTANCE_M
    assert all(rec["settle_time_s"] is not None for rec in report["reconfigurations"])


def _fly(tmp_path: Path, name: str) -> Path:
    path = tmp_path / f"{name}.mcap"
    run_batch(load_scenario(name), str(path), mavlink=False)  # (the report's channels)
    return path
