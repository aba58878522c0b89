"""Who may do what on a swarm's router: per-run credentials and an access-control list.

``uavlink run`` starts its router with Zenoh's username/password authentication and an
access-control list generated for that run (docs/security.md). Each kind of process gets a
role with its own user name and a fresh random password:

| role | may publish (besides reading everything of the swarm) |
| --- | --- |
| ``vehicle`` | its frames (a tick's in ``records/vehicle/*``), its state (``--publish-state``), lockstep reports, liveliness |
| ``agent`` | ``state``, ``status``; ``control`` and ``link`` (a tick's in ``records/agent/*``); the ``link/set`` queryable; lockstep reports, liveliness |
| ``ground`` | ``ground/formation``, ``ground/event``, ``obstacles``, GCS frames on ``mavlink/up``; their queryables |
| ``recorder`` | its ``_recorded`` queryable and liveliness |
| ``operator`` | ``ground/formation`` (``uavlink ground formation``) |
| ``guest`` | nothing: it watches |
| ``gateway`` | nothing: the run's guest gateway, which carries the guests' watching |

Every role that publishes (not the recorder, not a guest) may also put its flush marker on
``_flush/<zid>``, and every role may ask the recorder about one (closing a session, docs/logs.md
"Nothing lost on close"); the recorder keeps each zid's last few markers, so a forged one
delays nobody. A session without credentials is refused by the
router; one with credentials is denied whatever its role does not list. The run's own
session (its router's: the clock, a test's ``set_link``) is local to the router and not
subject to the list. Users of the user's own ``--zenoh-config`` dictionary (other hosts'
routers, docs/multihost.md) are ``peer``s: everything under the swarm, unless the user's
own list names them.

Guests do not connect to the run's router but to its guest gateway, a router of its own
(:func:`gateway_access_control`, docs/security.md "Denials are counted") joined to the run's
as the ``gateway`` role, which may watch and ask what a guest may.

Children learn their credentials from :data:`CREDENTIALS_ENV` (``USER:PASSWORD``), never
from their command line; outside clients use the client configs a run writes
(:meth:`RunAccess.client_config`).
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavlink.bus.keys import swarm_prefix
from uavlink.errors import UserError

__all__ = [
    "CHILD_ROLES",
    "CREDENTIALS_ENV",
    "ROLES",
    "Credentials",
    "RunAccess",
    "access_control",
    "credentials_from_env",
    "gateway_access_control",
    "role_of_user",
    "user_settings",
]

CREDENTIALS_ENV = "UAVLINK_ZENOH_AUTH"
CHILD_ROLES = ("vehicle", "agent", "ground", "recorder")
ROLES = (*CHILD_ROLES, "operator", "guest", "gateway")

# Zenoh 1.10's ACL message kinds.
_ALL_MESSAGES = (
    "put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
)  # fmt: skip
_WATCH_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")

# What each role may send into the swarm, as (messages, keys under uavlink/<swarm>/).
_GRANTS: dict[str, list[tuple[tuple[str, ...], tuple[str, ...]]]] = {
    "vehicle": [
        (("put",), ("records/vehicle/*", "vehicle/*/state")),
        (("put",), ("lockstep/vehicle/*", "lockstep/agent/*")),
        (("liveliness_token",), ("alive/vehicle/*", "alive/agent/*")),
    ],
    "agent": [
        (("put",), ("vehicle/*/state", "vehicle/*/status", "records/agent/*")),
        (("put",), ("lockstep/agent/*",)),
        (("declare_queryable", "reply"), ("vehicle/*/link/set",)),
        (("liveliness_token",), ("alive/agent/*",)),
    ],
    "ground": [
        (("put",), ("ground/formation", "ground/event", "obstacles", "vehicle/*/mavlink/up")),
        (("put",), ("lockstep/ground/*",)),
        (("declare_queryable", "reply"), ("ground/formation", "obstacles")),
        (("liveliness_token",), ("alive/ground/*",)),
    ],
    "recorder": [
        (("declare_queryable", "reply"), ("_recorded/*",)),
        (("liveliness_token",), ("alive/recorder/*",)),
    ],
    "operator": [(("put",), ("ground/formation",))],
    "guest": [],
    "gateway": [],
}


# The roles that publish, and so put a flush marker when they close (docs/logs.md).
_PUBLISHERS = ("vehicle", "agent", "ground", "operator")


def role_of_user(user: str) -> str | None:
    """The role of one of a run's user names (``<role>-<tag>``, :class:`RunAccess`)."""
    role, sep, tag = user.rpartition("-")
    return role if sep and role in ROLES and len(tag) == 6 else None


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str

    def env(self) -> dict[str, str]:
        """The environment entry that gives a child process these credentials."""
        return {CREDENTIALS_ENV: f"{self.user}:{self.password}"}

    def config(self) -> dict[str, Any]:
        """The Zenoh settings that authenticate a session with them."""
        return {
            "transport/auth/usrpwd/user": self.user,
            "transport/auth/usrpwd/password": self.password,
        }


def credentials_from_env(environ: Mapping[str, str] | None = None) -> Credentials | None:
    """The credentials in :data:`CREDENTIALS_ENV` (``USER:PASSWORD``), or None if unset."""
    text = (os.environ if environ is None else environ).get(CREDENTIALS_ENV)
    if not text:
        return None
    user, sep, password = text.partition(":")
    if not sep or not user or not password:
        raise UserError(f"{CREDENTIALS_ENV}: expected USER:PASSWORD")
    return Credentials(user, password)


def _rule(
    rule_id: str, messages: Iterable[str], flows: Iterable[str], keys: Iterable[str]
) -> dict[str, Any]:
    return {
        "id": f"uavlink-{rule_id}",
        "messages": list(messages),
        "flows": list(flows),
        "permission": "allow",
        "key_exprs": list(keys),
    }


def access_control(
    swarm: str,
    users: Mapping[str, str],
    peers: Iterable[str] = (),
    joined_interfaces: Iterable[str] = (),
) -> dict[str, Any]:
    """Zenoh's ``access_control`` settings for ``swarm``: ``users`` maps a role (:data:`ROLES`)
    to its user name; ``peers`` are user names allowed everything under the swarm.

    ``joined_interfaces``: the network interfaces on which this router opens links to the
    routers it joins, whose traffic is allowed everything under the swarm too. Zenoh's
    user/password authentication is one way: the router a link is opened to knows the
    opener's user name (a peer), but the opener knows nothing of the other side, so its
    list, which denies by default, would block everything on that link. The opener's side
    of such a link is matched by its interface instead (docs/multihost.md), never loopback,
    where this host's own processes connect."""
    prefix = swarm_prefix(swarm)
    everyone = [role for role in ROLES if role in users]
    rules = [
        _rule("egress", _ALL_MESSAGES, ["egress"], [f"{prefix}/**"]),
        _rule("watch", _WATCH_MESSAGES, ["ingress"], [f"{prefix}/**"]),
        _rule("ask", ["query"], ["ingress"], [f"{prefix}/ground/formation", f"{prefix}/obstacles"]),
        _rule("flush-ask", ["query"], ["ingress"], [f"{prefix}/_recorded/*", "uavlink/_flush/*"]),
    ]
    subjects = [{"id": f"uavlink-{role}", "usernames": [users[role]]} for role in everyone]
    policies = [
        {
            "rules": [rule["id"] for rule in rules],
            "subjects": [subject["id"] for subject in subjects],
        }
    ]
    for role in everyone:
        ids = []
        grants = _GRANTS[role] + ([(("put",), ("_flush/*",))] if role in _PUBLISHERS else [])
        for n, (messages, keys) in enumerate(grants):
            rules.append(
                _rule(f"{role}-{n}", messages, ["ingress"], [f"{prefix}/{k}" for k in keys])
            )
            ids.append(rules[-1]["id"])
        if ids:
            policies.append({"rules": ids, "subjects": [f"uavlink-{role}"]})
    peers = sorted(set(peers))
    if peers:
        rules.append(_rule("peer", _ALL_MESSAGES, ["ingress", "egress"], [f"{prefix}/**"]))
        subjects.append({"id": "uavlink-peer", "usernames": peers})
        policies.append({"rules": ["uavlink-peer"], "subjects": ["uavlink-peer"]})
    interfaces = sorted(set(joined_interfaces))
    if interfaces:
        rules.append(_rule("joined", _ALL_MESSAGES, ["ingress", "egress"], [f"{prefix}/**"]))
        subjects.append({"id": "uavlink-joined", "interfaces": interfaces})
        policies.append({"rules": ["uavlink-joined"], "subjects": ["uavlink-joined"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# What the gateway denies a guest: every message that writes into the swarm. (What a guest
# may ask and watch, the run's router decides: the gateway's own rights there are a guest's.)
_GUEST_DENIED = ("put", "delete", "declare_queryable", "reply", "liveliness_token")


def gateway_access_control(guests: Iterable[str]) -> dict[str, Any]:
    """The guest gateway's ``access_control``: the users ``guests`` may send no message that
    writes (:data:`_GUEST_DENIED`) on any key; everything else passes, to be judged by the
    run's router. The list allows by default and checks only what guests send in
    (``ingress``), so the traffic from the run's router to the guests is never looked at
    (nor traced: Zenoh traces a decision only for a session the list names)."""
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": [
            {
                "id": "uavlink-guest-writes",
                "messages": list(_GUEST_DENIED),
                "flows": ["ingress"],
                "permission": "deny",
                "key_exprs": ["**"],
            }
        ],
        "subjects": [{"id": "uavlink-guests", "usernames": sorted(set(guests))}],
        "policies": [{"rules": ["uavlink-guest-writes"], "subjects": ["uavlink-guests"]}],
    }


def user_settings(config_file: str | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """``transport/auth/usrpwd`` and ``access_control`` of the user's Zenoh config file
    (empty where it has none), which :meth:`RunAccess.router_settings` merges with the run's."""
    if not config_file:
        return {}, {}
    import zenoh

    try:
        config = zenoh.Config.from_file(config_file)
    except Exception as exc:  # zenoh raises ZError with its own message
        raise UserError(f"--zenoh-config {config_file}: {exc}") from None
    usrpwd = json.loads(config.get_json("transport/auth/usrpwd") or "null") or {}
    acl = json.loads(config.get_json("access_control") or "null") or {}
    return usrpwd, (acl if acl.get("enabled") else {})


@dataclass
class RunAccess:
    """One run's credentials (a fresh password per role) and its router's settings.

    ``directory`` (private to this user, e.g. the run's process-log folder) receives the
    router's password dictionary and the client configs of the outside roles, all 0600.
    """

    swarm: str
    directory: Path
    config_file: str | None = None  # the user's own router config (--zenoh-config)
    credentials: dict[str, Credentials] = field(init=False)

    def __post_init__(self) -> None:
        tag = secrets.token_hex(3)
        self.credentials = {
            role: Credentials(f"{role}-{tag}", secrets.token_urlsafe(18)) for role in ROLES
        }

    def _private(self, name: str, text: str) -> Path:
        path = self.directory / name
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as out:
            out.write(text)
        return path

    def router_settings(self, joined_interfaces: Iterable[str] = ()) -> dict[str, Any]:
        """The router's auth and ACL settings: the run's roles, merged with the user's own
        config file's (:func:`user_settings`). Its ``user``/``password`` are kept (the
        router's own outgoing connections), its ``dictionary_file`` users join the run's
        dictionary, its ACL rules, subjects and policies are kept beside the run's, and its
        dictionary users that its ACL does not name are peers; ``joined_interfaces`` as in
        :func:`access_control`."""
        own, own_acl = user_settings(self.config_file)
        lines = [f"{c.user}:{c.password}" for c in self.credentials.values()]
        peers: list[str] = []
        if own.get("dictionary_file"):
            try:
                theirs = Path(own["dictionary_file"]).read_text().splitlines()
            except OSError as exc:
                raise UserError(
                    f"--zenoh-config {self.config_file}: dictionary_file {own['dictionary_file']}: {exc.strerror}"
                ) from None
            theirs = [line for line in theirs if ":" in line]
            lines += theirs
            named = {
                u
                for subject in own_acl.get("subjects") or []
                for u in subject.get("usernames") or []
            }
            peers = [line.split(":", 1)[0] for line in theirs if line.split(":", 1)[0] not in named]
        dictionary = self._private("zenoh-users.txt", "\n".join(lines) + "\n")
        usrpwd: dict[str, Any] = {"dictionary_file": str(dictionary)}
        if own.get("user") and own.get("password"):
            usrpwd.update(user=own["user"], password=own["password"])
        users = {role: c.user for role, c in self.credentials.items()}
        acl = access_control(self.swarm, users, peers, joined_interfaces)
        for part in ("rules", "subjects", "policies"):
            acl[part] += own_acl.get(part) or []
        return {"transport/auth/usrpwd": usrpwd, "access_control": acl}

    def gateway_config(self) -> Path:
        """Write the guest gateway's Zenoh settings (its guests' dictionary and
        :func:`gateway_access_control`; its own credentials come from its environment);
        returns the path of the JSON file, 0600."""
        guest = self.credentials["guest"]
        dictionary = self._private("gateway-users.txt", f"{guest.user}:{guest.password}\n")
        config = {
            "transport": {"auth": {"usrpwd": {"dictionary_file": str(dictionary)}}},
            "access_control": gateway_access_control([guest.user]),
        }
        return self._private("gateway.json5", json.dumps(config, indent=2) + "\n")

    def client_config(self, role: str, endpoint: str) -> Path:
        """Write a client config for ``role`` connecting to ``endpoint``; returns its path."""
        creds = self.credentials[role]
        config = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": creds.user, "password": creds.password}}},
        }
        return self._private(f"{role}.json5", json.dumps(config, indent=2) + "\n")
