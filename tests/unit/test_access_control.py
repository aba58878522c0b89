"""The run's credentials and access-control list (uavlink.bus.trust), and the commands an
agent logs when it forwards them from the bus (vehicles.agent_inputs)."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from uavlink.bus.trust import (
    CREDENTIALS_ENV,
    ROLES,
    Credentials,
    RunAccess,
    access_control,
    credentials_from_env,
)
from uavlink.errors import UserError
from vehicles.agent_inputs import vehicle_command


def test_credentials_travel_in_the_environment_only() -> None:
    creds = Credentials("agent-1a2b3c", "s3cret:with:colons")
    assert credentials_from_env(creds.env()) == creds
    assert credentials_from_env({}) is None
    for bad in ("nopassword", ":x", "user:"):
        with pytest.raises(UserError, match=CREDENTIALS_ENV):
            credentials_from_env({CREDENTIALS_ENV: bad})


def test_every_role_gets_its_own_user_and_a_fresh_password(tmp_path: Path) -> None:
    one, two = RunAccess("s1", tmp_path), RunAccess("s1", tmp_path)
    assert set(one.credentials) == set(ROLES)
    users = [c.user for c in one.credentials.values()]
    assert len(set(users)) == len(ROLES)
    for role in ROLES:
        assert one.credentials[role].password != two.credentials[role].password
        assert len(one.credentials[role].password) >= 20


def _allowed(acl: dict, user: str, message: str, key: str, flow: str = "ingress") -> bool:
    """Does ``acl`` let ``user`` send ``message`` on ``key`` (exact keys or one trailing
    ``*``/``**`` chunk: what the run's list uses)?"""

    def matches(pattern: str) -> bool:
        if pattern.endswith("/**"):
            return key.startswith(pattern[:-2])
        p, k = pattern.split("/"), key.split("/")
        return len(p) == len(k) and all(a in ("*", b) for a, b in zip(p, k, strict=True))

    subjects = {s["id"] for s in acl["subjects"] if user in s["usernames"]}
    rules = {r["id"]: r for r in acl["rules"]}
    for policy in acl["policies"]:
        if not subjects & set(policy["subjects"]):
            continue
        for rule in (rules[i] for i in policy["rules"]):
            if (
                message in rule["messages"]
                and flow in rule["flows"]
                and any(matches(k) for k in rule["key_exprs"])
            ):
                return True
    return False


@pytest.mark.parametrize(
    ("role", "message", "key", "allowed"),
    [
        ("agent", "put", "vehicle/3/state", True),
        ("agent", "put", "records/agent/3", True),
        ("agent", "put", "vehicle/3/control", False),  # (its control and link: in records)
        ("agent", "put", "vehicle/3/status", True),
        ("agent", "put", "ground/formation", False),
        ("agent", "put", "vehicle/3/mavlink/up", False),
        ("agent", "declare_queryable", "vehicle/3/link/set", True),
        ("ground", "put", "ground/formation", True),
        ("ground", "put", "vehicle/2/mavlink/up", True),
        ("ground", "put", "clock", False),
        ("vehicle", "put", "records/vehicle/2", True),
        ("vehicle", "put", "vehicle/2/mavlink/up", False),  # (a GCS's frames: the ground's)
        ("vehicle", "put", "records/agent/2", False),
        ("agent", "put", "records/vehicle/2", False),
        ("vehicle", "put", "ground/formation", False),
        ("vehicle", "liveliness_token", "alive/vehicle/2", True),
        ("recorder", "declare_queryable", "_recorded/abc", True),
        ("recorder", "put", "vehicle/1/state", False),
        ("operator", "put", "ground/formation", True),
        ("operator", "put", "vehicle/1/mavlink/up", False),
        ("guest", "declare_subscriber", "vehicle/1/state", True),
        ("guest", "query", "ground/formation", True),
        ("guest", "query", "vehicle/1/link/set", False),
        ("guest", "put", "ground/formation", False),
        ("guest", "put", "vehicle/3/mavlink/up", False),
        ("guest", "liveliness_token", "alive/agent/9", False),
    ],
)
def test_each_role_may_send_what_the_docs_say_and_nothing_else(
    role: str, message: str, key: str, allowed: bool
) -> None:
    users = {r: f"{r}-x" for r in ROLES}
    acl = access_control("s1", users)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert _allowed(acl, f"{role}-x", message, f"uavlink/s1/{key}") is allowed
    # another swarm's keys: nothing, whatever the role
    assert not _allowed(acl, f"{role}-x", message, f"uavlink/s2/{key}")


def test_everybody_may_receive_everything_of_the_swarm() -> None:
    acl = access_control("s1", {r: r for r in ROLES})
    for role in ROLES:
        assert _allowed(acl, role, "put", "uavlink/s1/vehicle/1/state", flow="egress")
        assert not _allowed(acl, role, "put", "uavlink/other/vehicle/1/state", flow="egress")
    assert not _allowed(acl, "stranger", "declare_subscriber", "uavlink/s1/clock")


def test_the_users_config_is_merged_its_dictionary_users_are_peers(tmp_path: Path) -> None:
    theirs = tmp_path / "theirs.txt"
    theirs.write_text("host-b:pw-b\nviewer:pw-v\n")
    config = tmp_path / "router.json5"
    config.write_text(
        json.dumps(
            {
                "transport": {"auth": {"usrpwd": {"user": "host-a", "password": "pw-a", "dictionary_file": str(theirs)}}},
                "access_control": {
                    "enabled": True,
                    "default_permission": "deny",
                    "rules": [{"id": "view", "messages": ["declare_subscriber"], "flows": ["ingress"], "permission": "allow", "key_exprs": ["uavlink/**"]}],
                    "subjects": [{"id": "viewers", "usernames": ["viewer"]}],
                    "policies": [{"rules": ["view"], "subjects": ["viewers"]}],
                },
            }
        )
    )  # fmt: skip
    access = RunAccess("s1", tmp_path, config_file=str(config))
    settings = access.router_settings()
    usrpwd = settings["transport/auth/usrpwd"]
    assert (usrpwd["user"], usrpwd["password"]) == ("host-a", "pw-a")  # its own, for joining
    lines = Path(usrpwd["dictionary_file"]).read_text().splitlines()
    assert {"host-b:pw-b", "viewer:pw-v"} <= set(lines)
    assert len(lines) == len(ROLES) + 2
    assert stat.S_IMODE(os.stat(usrpwd["dictionary_file"]).st_mode) == 0o600
    acl = settings["access_control"]
    assert _allowed(acl, "host-b", "put", "uavlink/s1/ground/formation")  # a peer
    assert not _allowed(acl, "viewer", "put", "uavlink/s1/ground/formation")  # theirs: named
    assert _allowed(acl, "viewer", "declare_subscriber", "uavlink/s1/clock")


def test_a_bad_user_config_is_one_line(tmp_path: Path) -> None:
    config = tmp_path / "router.json5"
    config.write_text(
        json.dumps({"transport": {"auth": {"usrpwd": {"dictionary_file": str(tmp_path / "no")}}}})
    )
    with pytest.raises(UserError, match="dictionary_file"):
        RunAccess("s1", tmp_path, config_file=str(config)).router_settings()
    config.write_text("{ not json5")
    with pytest.raises(UserError, match="--zenoh-config"):
        RunAccess("s1", tmp_path, config_file=str(config)).router_settings()


def test_client_configs_join_as_their_role(tmp_path: Path) -> None:
    access = RunAccess("s1", tmp_path)
    path = access.client_config("guest", "tcp/127.0.0.1:7000")
    config = json.loads(path.read_text())
    assert config["connect"]["endpoints"] == ["tcp/127.0.0.1:7000"]
    assert config["transport"]["auth"]["usrpwd"]["user"] == access.credentials["guest"].user
    assert config["scouting"]["multicast"]["enabled"] is False
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600


def _frame(msg: mavlink.MAVLink_message) -> bytes:
    return bytes(msg.pack(mavlink.MAVLink(None, srcSystem=255, srcComponent=190)))


def test_the_commands_an_agent_logs_when_it_forwards_them() -> None:
    m = mavlink.MAVLink(None)
    assert vehicle_command(
        _frame(m.command_long_encode(3, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0))
    ) == ("COMMAND_LONG COMPONENT_ARM_DISARM")
    assert vehicle_command(_frame(m.command_long_encode(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))) == (
        "COMMAND_LONG COMPONENT_ARM_DISARM"  # arming, every param but one trimmed as zero
    )
    assert vehicle_command(
        _frame(m.command_int_encode(3, 1, 0, 176, 0, 0, 1, 4, 0, 0, 0, 0, 0))
    ) == ("COMMAND_INT DO_SET_MODE")
    assert vehicle_command(_frame(m.set_mode_encode(3, 1, 4))) == "SET_MODE"
    assert (
        vehicle_command(_frame(m.command_long_encode(3, 1, 512, 0, 33, 0, 0, 0, 0, 0, 0))) is None
    )
    assert vehicle_command(_frame(m.param_set_encode(3, 1, b"SYSID_THISMAV", 2, 9))) is None
    assert vehicle_command(b"\xfd\x00") is None


def test_the_routers_it_joins_are_let_in_by_interface_only() -> None:
    users = {r: r for r in ROLES}
    acl = access_control("s1", users, joined_interfaces=["veth-b", "veth-b"])
    (joined,) = [s for s in acl["subjects"] if s["id"] == "uavlink-joined"]
    assert joined == {"id": "uavlink-joined", "interfaces": ["veth-b"]}
    (policy,) = [p for p in acl["policies"] if p["subjects"] == ["uavlink-joined"]]
    (rule,) = [r for r in acl["rules"] if r["id"] in policy["rules"]]
    assert rule["key_exprs"] == ["uavlink/s1/**"] and set(rule["flows"]) == {"ingress", "egress"}
    assert "uavlink-joined" not in {s["id"] for s in access_control("s1", users)["subjects"]}
