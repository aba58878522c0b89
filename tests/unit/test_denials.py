"""Counting a router's access-control denials from Zenoh's trace lines (uavlink.bus.denials),
the guest gateway's list (uavlink.bus.trust) and the summary's wording of the counts."""

from __future__ import annotations

import io
import json
import os
import stat
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from uavlink.bus.denials import (
    MAX_ENTRIES,
    MAX_LINE,
    DenialCounter,
    key_kind,
    read_counts,
    read_lines,
    write_counts,
)
from uavlink.bus.trust import RunAccess, gateway_access_control
from uavlink.commands.flights import denials_text

ZID = "446a3bedab97fb2b956889b2107ff515"
HEAD = (
    "\x1b[2m2026-12-24T09:22:28.901304Z\x1b[0m \x1b[35mTRACE\x1b[0m rx-0 ThreadId(08) "
    "\x1b[2mzenoh::net::routing::interceptor::access_control\x1b[0m\x1b[2m:\x1b[0m "
)
SUBJECT = f"Interface(lo)+Username(guest-1a2b3c)+Transport(Tcp)+{ZID}"


def direct(what: str, key: str, verdict: str = "unauthorized", flow: str = "ingress") -> str:
    """A line as Zenoh 1.10 writes it for a message on a key given whole (or a cache check)."""
    return f"{HEAD}{ZID} on {SUBJECT} is {verdict} to {what} ({flow}) on {key}\n"


def cached(what: str, key: str) -> str:
    """A line for a message on a key expression its session declared."""
    return f"{HEAD}Using cached result: {ZID} is unauthorized to {what} (ingress) on {key}\n"


def declared(key: str) -> list[str]:
    """The checks Zenoh makes of every message kind when a session declares ``key`` (as the
    gateway's list decides them: the writes denied, the rest allowed)."""
    allowed = ("Query", "Declare/Undeclare Subscriber")
    denied = ("Reply", "Put", "Delete", "Declare/Undeclare Queryable")
    return [
        *(direct(w, key, "authorized") for w in allowed[:1]),
        *(direct(w, key) for w in denied[:3]),
        direct(allowed[1], key, "authorized"),
        direct(denied[3], key),
        direct("Declare/Undeclare Liveliness Token", key),
        direct("Liveliness Query", key, "authorized"),
        direct("Declare Liveliness Subscriber", key, "authorized"),
    ]


def fed(lines: list[str]) -> DenialCounter:
    counter = DenialCounter()
    for line in lines:
        counter.feed(line.encode())
    return counter


def test_puts_on_keys_given_whole_are_counted_by_role_and_key_kind() -> None:
    counter = fed(
        [direct("Put", f"uavlink/s/_flush/{z:032x}") for z in range(8)]
        + [direct("Put", "uavlink/s/clock"), direct("Delete", "uavlink/s/clock")]
        + [direct("Put", "uavlink/s/vehicle/3/mavlink/up")] * 3
        + [direct("Put", "uavlink/s/vehicle/1/state", verdict="authorized")]  # allowed: not counted
        + [direct("Put", "uavlink/s/clock", flow="egress")]  # not a guest's message
    )
    assert counter.counts() == {
        "guest delete clock": 1,
        "guest put _flush/*": 8,
        "guest put clock": 1,
        "guest put vehicle/*/mavlink/up": 3,
    }


def test_a_declared_key_is_counted_once_per_message_not_for_its_cache_checks() -> None:
    """A publisher declared on a flush key and five puts through it; a liveliness token."""
    counter = fed(
        declared("uavlink/s")  # a subscriber's prefix: checks only
        + declared("uavlink/s/_flush/pub")
        + [cached("Put", "uavlink/s/_flush/pub")] * 5
        + declared("uavlink/s/alive/vehicle/99")
        + [cached("Liveliness Token", "uavlink/s/alive/vehicle/99")]
        + declared("uavlink/s/q")
        + [cached("Declare Queryable", "uavlink/s/q")]
    )
    assert counter.counts() == {
        "guest put _flush/*": 5,
        "guest liveliness_token alive/*": 1,
        "guest declare_queryable other": 1,
    }


def test_a_session_never_named_is_an_unknown_role() -> None:
    assert fed([cached("Put", "uavlink/s/clock")]).counts() == {"unknown put clock": 1}
    other = direct("Put", "uavlink/s/clock").replace("Username(guest-1a2b3c)", "Username(eve)")
    assert fed([other]).counts() == {"unknown put clock": 1}


def test_key_kinds_are_the_key_tables_never_the_senders_text() -> None:
    assert key_kind("uavlink/s/_flush/abc") == "_flush/*"
    assert key_kind("uavlink/s/_recorded/abc") == "_recorded/*"
    assert key_kind("uavlink/s/alive/vehicle/99") == "alive/*"
    assert key_kind("uavlink/s/lockstep/agent/1") == "lockstep/*"
    assert key_kind("uavlink/s/vehicle/2/link/set") == "vehicle/*/link/set"
    assert key_kind("uavlink/s/vehicle/2/state") == "vehicle/*/state"
    assert key_kind("uavlink/s/ground/formation") == "ground/formation"
    for odd in (
        "uavlink/s/foxglove/tf",  # derived by the recorder: nobody's to put
        "uavlink/s/no/such/kind",
        "uavlink/s/vehicle/1/clock",
        "uavlink/s",
        "weird/ke\\x1b[31my",
        "",
        "uavlink/s/_flush/",
    ):
        assert key_kind(odd) == "other", odd
    assert key_kind("uavlink/other/clock", "s") == "other"


def test_hostile_lines_neither_break_the_parser_nor_grow_its_memory() -> None:
    trick = "uavlink/s/clock is unauthorized to Put (ingress) on uavlink/s/_flush/x"
    lines = [
        direct("Put", trick),  # one put, on a key that reads like a line
        direct("Put", "uavlink/s/\x1b[31mclock\x1b[0m"),  # ANSI inside the key: taken out
        f"{HEAD}garbage without a verdict\n",
        "is unauthorized to Put (ingress) on uavlink/s/clock\n",  # no Zenoh target: not ours
        f"{HEAD}{ZID} on {SUBJECT} is unauthorized to Put (sideways) on uavlink/s/clock\n",
        direct("Launch Missiles", "uavlink/s/clock"),
    ]
    counter = fed(lines)
    counter.feed(b"\xff\xfe" + HEAD.encode() + b"\x00\x80" * 100)
    assert counter.counts() == {"guest put other": 1, "guest put clock": 1, "guest other clock": 1}
    many = DenialCounter()
    for n in range(5 * MAX_ENTRIES):
        many.feed(direct("Put", f"uavlink/s{n}/clock").encode())  # another swarm: other
        many.feed(direct(f"Put{'x' * (n % 7)}", "uavlink/s/clock").encode())
        user = f"Username(guest-{n:06x})"
        many.feed(direct("Put", "uavlink/s/clock").replace(ZID, f"{n:032x}").replace("Username(guest-1a2b3c)", user).encode())  # fmt: skip
    assert len(many.counts()) <= MAX_ENTRIES
    assert len(many._roles) <= 4096


def test_a_line_longer_than_the_limit_is_read_in_part_and_the_next_one_whole() -> None:
    huge = direct("Put", "uavlink/s/_flush/" + "a" * (4 * MAX_LINE))
    stream = io.BytesIO(
        (huge + direct("Put", "uavlink/s/clock") + "no newline at the end").encode()
    )
    counter = DenialCounter()
    read_lines(stream, counter)
    # the long line counted by the start of its key (its kind), its tail not taken for a line
    assert counter.counts() == {"guest put _flush/*": 1, "guest put clock": 1}
    assert counter.lines == 3


@settings(max_examples=300, deadline=None)
@given(st.lists(st.text(max_size=300) | st.binary(max_size=300), max_size=20))
def test_any_bytes_at_all_are_survived(chunks: list[str | bytes]) -> None:
    counter = DenialCounter()
    for chunk in chunks:
        text = chunk.decode("latin-1") if isinstance(chunk, bytes) else chunk
        counter.feed(HEAD + text)
        counter.feed(direct("Put", text))
    assert all(n > 0 for n in counter.counts().values())


def test_counts_round_trip_through_their_file_and_a_bad_file_reads_as_none(tmp_path: Path) -> None:
    counter = fed([direct("Put", "uavlink/s/clock")] * 2)
    path = tmp_path / "denials.json"
    write_counts(path, counter)
    assert read_counts(path) == {"guest put clock": 2}
    for bad in ("", "[1]", '{"denied": 3}', '{"denied": {"a": "x", "b": true, "c": -1}}'):
        path.write_text(bad)
        assert read_counts(path) == {}
    assert read_counts(tmp_path / "missing.json") == {}


def test_the_gateway_denies_guests_every_write_and_looks_at_nothing_else(tmp_path: Path) -> None:
    acl = gateway_access_control(["guest-1a2b3c"])
    assert acl["default_permission"] == "allow"  # the run's router judges queries, subscriptions
    (rule,) = acl["rules"]
    assert rule["permission"] == "deny" and rule["flows"] == ["ingress"]
    assert set(rule["messages"]) == {
        "put",
        "delete",
        "declare_queryable",
        "reply",
        "liveliness_token",
    }
    assert rule["key_exprs"] == ["**"]
    assert acl["subjects"] == [{"id": "uavlink-guests", "usernames": ["guest-1a2b3c"]}]
    access = RunAccess("s1", tmp_path)
    path = access.gateway_config()
    config = json.loads(path.read_text())
    dictionary = Path(config["transport"]["auth"]["usrpwd"]["dictionary_file"])
    guest = access.credentials["guest"]
    assert dictionary.read_text() == f"{guest.user}:{guest.password}\n"  # guests only
    assert access.credentials["gateway"].password not in path.read_text()  # (its environment's)
    for private in (path, dictionary):
        assert stat.S_IMODE(os.stat(private).st_mode) == 0o600


def test_the_summary_says_denials_by_role_and_message_with_their_key_kinds() -> None:
    text = denials_text(
        {"guest put _flush/*": 9, "guest put clock": 1, "guest liveliness_token alive/*": 1}
    )
    assert (
        text
        == "guest puts denied: 10 (_flush/* 9, clock 1); guest liveliness_tokens denied: 1 (alive/*)"
    )
    assert denials_text({}) == ""
