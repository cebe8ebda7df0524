"""``--secure``: Zenoh user/password authentication and access control for a launched stack.

:func:`write_secure_configs` writes, into a directory only this user may enter, one fresh random
password per role and the Zenoh configs of every session of a stack (each file 0600):

- ``vehicle<i>.json5``: autopilot ``i``. It listens on its own loopback port, proves itself as
  user ``vehicle``, checks every peer's password (``users.txt``) and enforces the access control
  below on every link.
- ``operator.json5``: the ground station that commands (``rhc-ground demo``'s own session).
- ``viewer.json5``: the recorder. It only reads, and it also enforces access control of its own:
  telemetry is taken only from the stack's vehicles.

:func:`write_secure_router_configs` does the same for a fleet through a router (``--hosts``,
``--router``): every session is a client of the router, which checks every password and enforces
the same roles on what it routes.

Zenoh checks a password on the accepting side of a link only, so a session that connects out
(the recorder; a fleet vehicle dialling its neighbour) knows its peer by Zenoh id instead: every
vehicle gets a fresh random id in its config, and those ids are the ``vehicle`` subject there.
(An id is only a claim, but the recorder listens nowhere and dials only the vehicles' ports, and a
vehicle's port lets no one in without a password.)

Roles, as the vehicle enforces them (``ingress``: arriving from that peer; ``egress``: sent to it):

=========  =========================================================================
operator   subscribe to / query telemetry, status, phase, liveliness; query ``cmd/*``
viewer     subscribe to / query telemetry, status, phase, liveliness; nothing else
vehicle    everything under ``rhc/**`` (a fleet's neighbours exchange phases)
=========  =========================================================================

Nobody but a vehicle may publish telemetry or phases, or declare a queryable: a viewer's or an
operator's forged sample is dropped at the vehicle. Sessions without a password are not let in
at all. Every session has multicast scouting and gossip off and listens on loopback only (the
ground sessions nowhere). Zenoh's documentation: "Access Control" and "User-Password
authentication" (zenoh.io/docs/manual).
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from rhcflight.autopilot.bus import CONNECT_RETRY, default_endpoint

from .launch import write_private

__all__ = ["SecureStack", "SecureRouted", "write_secure_configs", "write_secure_router_configs", "ROLES"]

ROLES = ("operator", "viewer", "vehicle")
#: The keys a ground session may read (subscribe, query, liveliness).
_READ_KEYS = ["rhc/*/telemetry", "rhc/*/alive", "rhc/*/status", "rhc/*/phase"]
_CMD_KEYS = ["rhc/*/cmd/*"]


@dataclass(frozen=True)
class SecureStack:
    """Where the configs of one stack are (all in ``directory``, which the caller removes)."""

    directory: Path
    vehicles: dict[int, Path]
    operator: Path
    viewer: Path


def _rule(rid: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys}


def _vehicle_subjects(zids: list[str]) -> list[dict]:
    return [{"id": "vehicle", "usernames": ["vehicle"]}, {"id": "vehicle-id", "zids": zids}]


def _vehicle_acl(zids: list[str]) -> dict:
    rules = [
        # a ground session asks: subscriptions, queries, liveliness interest ...
        _rule("observe-in", "ingress", ["declare_subscriber", "query", "declare_liveliness_subscriber",
                                        "liveliness_query"], _READ_KEYS),
        # ... and is sent what it asked for
        _rule("observe-out", "egress", ["put", "delete", "reply", "liveliness_token", "declare_queryable"],
              _READ_KEYS),
        _rule("command-in", "ingress", ["query"], _CMD_KEYS),
        _rule("command-out", "egress", ["reply", "declare_queryable"], _CMD_KEYS),
    ]
    every = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
             "declare_liveliness_subscriber", "liveliness_query"]
    rules += [_rule("fleet-in", "ingress", every, ["rhc/**"]), _rule("fleet-out", "egress", every, ["rhc/**"])]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": "operator", "usernames": ["operator"]}, {"id": "viewer", "usernames": ["viewer"]},
                     *_vehicle_subjects(zids)],
        "policies": [
            {"rules": ["observe-in", "observe-out", "command-in", "command-out"], "subjects": ["operator"]},
            {"rules": ["observe-in", "observe-out"], "subjects": ["viewer"]},
            {"rules": ["fleet-in", "fleet-out"], "subjects": ["vehicle", "vehicle-id"]},
        ],
    }


def _recorder_acl(zids: list[str]) -> dict:
    """The recorder takes samples, tokens and replies from vehicles only, and asks only them."""
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            _rule("from-vehicle", "ingress", ["put", "delete", "reply", "liveliness_token", "declare_queryable"],
                  ["rhc/**"]),
            _rule("to-vehicle", "egress", ["declare_subscriber", "query", "declare_liveliness_subscriber",
                                           "liveliness_query"], ["rhc/**"]),
        ],
        "subjects": [{"id": "vehicle-id", "zids": zids}],
        "policies": [{"rules": ["from-vehicle", "to-vehicle"], "subjects": ["vehicle-id"]}],
    }


def write_secure_configs(directory, instances) -> SecureStack:
    """Fresh passwords and the Zenoh configs of a stack of vehicles ``instances`` (module docstring).

    ``directory`` must exist and be this user's alone (``tempfile.mkdtemp`` makes it 0700); the
    ground sessions' ``connect`` endpoints are given on their command lines, as without ``--secure``.
    """
    d = Path(directory).resolve()
    if os.stat(d).st_mode & 0o077:
        raise ValueError(f"{d} is readable by others: the passwords must not be")
    passwords = {r: secrets.token_urlsafe(24) for r in ROLES}
    users = write_private(d / "users.txt", "".join(f"{r}:{p}\n" for r, p in passwords.items()))

    # a Zenoh id is 1-16 bytes in hex without a leading zero: the top bit set keeps 32 digits
    zids = {i: f"{secrets.randbits(128) | 1 << 127:032x}" for i in instances}

    def config(user: str, listen: list[str], acl: dict | None, check_peers: bool, zid: str | None = None) -> dict:
        auth = {"user": user, "password": passwords[user]}
        if check_peers:
            auth["dictionary_file"] = str(users)
        c = {**({"id": zid} if zid else {}), "mode": "peer", "listen": {"endpoints": listen},
             "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
             "transport": {"auth": {"usrpwd": auth}}}
        if acl is not None:
            c["access_control"] = acl
        return c

    ids = list(zids.values())
    vehicles = {i: write_private(d / f"vehicle{i}.json5", json.dumps(
                    config("vehicle", [default_endpoint(i)], _vehicle_acl(ids), True, zids[i]), indent=1))
                for i in instances}
    operator = write_private(d / "operator.json5", json.dumps(config("operator", [], None, False), indent=1))
    viewer = write_private(d / "viewer.json5", json.dumps(config("viewer", [], _recorder_acl(ids), False), indent=1))
    return SecureStack(d, vehicles, operator, viewer)


@dataclass(frozen=True)
class SecureRouted:
    """Where the configs of a fleet through a router are (all in ``directory``)."""

    directory: Path
    router: Path
    vehicle: Path
    operator: Path
    viewer: Path


def write_secure_router_configs(directory, listen: str) -> SecureRouted:
    """Fresh passwords and the Zenoh configs of a fleet whose sessions are all clients of one router
    listening on ``listen`` (``--hosts`` / ``--router`` with ``--secure``).

    Every link is accepted by the router, so the router checks every password (``users.txt``;
    a session without one, or with a wrong one, is not let in) and enforces the roles of the module
    docstring on everything it routes: ``ingress`` is what arrives from a session of that role,
    ``egress`` what the router passes to it. The vehicles share the role ``vehicle`` (their phases
    go to one another through the router), and carry no access control of their own.
    """
    d = Path(directory).resolve()
    if os.stat(d).st_mode & 0o077:
        raise ValueError(f"{d} is readable by others: the passwords must not be")
    passwords = {r: secrets.token_urlsafe(24) for r in ROLES}
    users = write_private(d / "users.txt", "".join(f"{r}:{p}\n" for r, p in passwords.items()))
    quiet = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    acl = _vehicle_acl([])
    acl["subjects"] = [s for s in acl["subjects"] if s["id"] != "vehicle-id"]
    for p in acl["policies"]:
        p["subjects"] = [s for s in p["subjects"] if s != "vehicle-id"]
    router = {"mode": "router", "listen": {"endpoints": [listen]}, "scouting": quiet,
              "transport": {"auth": {"usrpwd": {"user": "router", "password": secrets.token_urlsafe(24),
                                                "dictionary_file": str(users)}}},
              "access_control": acl}

    def client(user: str) -> Path:
        c = {"mode": "client", "connect": {"endpoints": [listen], "retry": CONNECT_RETRY}, "listen": {"endpoints": []},
             "scouting": quiet,
             "transport": {"auth": {"usrpwd": {"user": user, "password": passwords[user]}}}}
        return write_private(d / f"{user}.json5", json.dumps(c, indent=1))

    return SecureRouted(d, write_private(d / "router.json5", json.dumps(router, indent=1)), client("vehicle"),
                        client("operator"), client("viewer"))
