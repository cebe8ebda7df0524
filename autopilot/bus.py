"""The Zenoh contract between the ground station and the autopilots (boundary, not pure).

Keys per vehicle ``rhc/<id>/...`` (one source of truth, :func:`keys`):

- queryables ``cmd/circle``, ``cmd/arm``, ``cmd/disarm``, ``cmd/controller``, ``cmd/param``: each
  answered with what was accepted (JSON) or ``reply_err`` with the reason (JSON ``{"error": ...}``).
  A command is executed only when it is asked for on its exact key with no selector parameters:
  a wildcard query (``rhc/**``, ``rhc/*/cmd/*``: what a monitoring tool reads with) reaches these
  queryables too, and is dropped unanswered and counted, never executed;
- queryables ``status`` and ``params`` (reads): answered on their own key, also to a wildcard;
- publisher ``telemetry``: one sample per tick (schema: :mod:`rhcflight.autopilot.telemetry`);
- liveliness token ``alive``;
- publisher ``phase``: the reference phase offset ``{"beta0": rad, "t_s": s}`` (fleet alignment:
  neighbours subscribe to it and drop a vehicle whose ``alive`` token goes).

Sessions default to embedded peers on loopback: peer mode, no router, multicast scouting and
gossip off; the autopilot listens on ``tcp/127.0.0.1:7447 + i``, the ground station and the
recorder connect and listen nowhere. So a stranger that connects to a vehicle's port learns of no
other session and reaches no other session: a peer does not forward between two others, and
without gossip nobody tells the stranger where the recorder is (docs/reliability.md). Mode,
endpoints, or a whole Zenoh config file (JSON5: a router, TLS, user/password, access control:
``rhc-ground demo --secure``) are configuration.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import zenoh

from .commands import COMMANDS, READS

__all__ = ["open_session", "keys", "VehicleKeys", "session_config", "default_endpoint", "default_endpoints", "VehicleBus", "ZENOH_PORT_BASE", "ROUTER_PORT"]

ZENOH_PORT_BASE = 7447
#: The port of ``rhc-ground router`` (a Zenoh session in router mode), below the vehicles' ports.
ROUTER_PORT = 7446


@dataclass(frozen=True)
class VehicleKeys:
    vehicle: str

    def cmd(self, name: str) -> str:
        return f"rhc/{self.vehicle}/cmd/{name}"

    @property
    def telemetry(self) -> str:
        return f"rhc/{self.vehicle}/telemetry"

    @property
    def alive(self) -> str:
        return f"rhc/{self.vehicle}/alive"

    @property
    def status(self) -> str:
        return f"rhc/{self.vehicle}/status"

    def read(self, name: str) -> str:
        """The key of a read (``status``, ``params``)."""
        return f"rhc/{self.vehicle}/{name}"

    @property
    def phase(self) -> str:
        """The vehicle's reference phase offset ``beta0`` (fleet alignment)."""
        return f"rhc/{self.vehicle}/phase"


def keys(vehicle: str) -> VehicleKeys:
    v = str(vehicle)
    if not v or any(ch in v for ch in "/*$?#") or len(v) > 64:
        raise ValueError(f"vehicle id {v!r} must be 1-64 characters with no '/', '*', '$', '?', '#'")
    return VehicleKeys(v)


def default_endpoint(instance: int) -> str:
    """The autopilot's default Zenoh endpoint for an instance (raises ValueError outside [0, 99])."""
    from rhcflight.common.link import check_instance  # the instance rule lives with the ports it offsets

    return f"tcp/127.0.0.1:{ZENOH_PORT_BASE + check_instance(instance)}"


def default_endpoints(vehicles) -> list[str]:
    """The endpoints a ground station connects to by default: ``7447 + i`` for each vehicle whose
    id is its instance number ``i`` (the autopilot's default). Any other id has no default.

    Raises
    ------
    ValueError
        For a vehicle id that is not an instance number, naming it and the way out.
    """
    out = []
    for v in vehicles:
        v = str(v)
        if not v.isdigit():
            raise ValueError(f"vehicle id {v!r} is not an instance number, so it has no default Zenoh endpoint: give "
                             f"--connect tcp/HOST:PORT (the autopilot listens on tcp/127.0.0.1:{ZENOH_PORT_BASE} + its "
                             f"--instance unless --zenoh-listen says otherwise) or --zenoh-config")
        out.append(default_endpoint(int(v)))
    return out or [default_endpoint(0)]


#: How a session dials a lost endpoint again (Zenoh's ``connect/retry``).
CONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


def session_config(*, mode: str = "peer", listen: list[str] | None = None, connect: list[str] | None = None,
                   config_file: str | None = None) -> zenoh.Config:
    """A Zenoh config: the embedded loopback default, or a file, with the given endpoints on top."""
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ValueError(f"zenoh config file {config_file!r} does not exist")
        cfg = zenoh.Config.from_file(str(path))
        try:
            users = json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file"))
        except Exception:  # no such key: no password dictionary in this config
            users = None
        if isinstance(users, str) and not Path(users).is_absolute():
            # a relative password dictionary is relative to its config file, not to the cwd
            cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(path.parent / users)))
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("scouting/multicast/enabled", "false")  # loopback only: no multicast discovery
        # no gossip: every link here is configured, and gossip would tell anyone who connects to
        # one session where the others listen (and have ours connect to it)
        cfg.insert_json5("scouting/gossip/enabled", "false")
        if listen is None:
            # Zenoh's own default listens on every interface (tcp/[::]:0). A session that connects
            # out needs no listener; any other listens on loopback only
            listen = [] if connect else ["tcp/127.0.0.1:0"]
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode {mode!r} must be peer, client or router")
    cfg.insert_json5("mode", json.dumps(mode))
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
        # a lost link dialled again every 0.25 s, then up to every 1 s (Zenoh's default: 1 s, then
        # 2 s, 4 s): a fleet's vehicles back through a restarted router in ~0.5 s, not ~3 s
        cfg.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    return cfg


def open_session(cfg: zenoh.Config) -> "zenoh.Session":
    """``zenoh.open``, with a taken listening port as a ValueError naming the endpoint (a second
    process of the same instance, usually) instead of Zenoh's own error."""
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        text = str(exc)
        if "Address already in use" in text:
            endpoint = text.split("bound to ", 1)[-1].split(":", 2)
            where = ":".join(endpoint[:2]) if len(endpoint) >= 2 else "its endpoint"
            raise ValueError(f"zenoh: cannot listen on {where}: the port is in use (another process of this "
                             f"instance? give --zenoh-listen or --vehicle/--instance)") from None
        raise ValueError(f"zenoh: cannot open the session: {text.split(' at /')[0]}") from None


#: Queries waiting in Zenoh's ring for the ground service, per key: beyond it the oldest are lost
#: inside Zenoh (at 100 polls a second: over 100,000 queries a second on one key).
QUERY_RING = 1024


class VehicleBus:
    """The autopilot's side: queryables, telemetry, liveliness.

    No Python runs on Zenoh's threads (a callback there, dropped while the interpreter exits,
    aborts the process): every queryable and subscription delivers into a ring of its own, which
    the ground service drains with :meth:`poll` (a command only on its exact key with no selector
    parameters, see the module docstring), rate-limits, validates off the control loop, and
    answers with :meth:`accept` or :meth:`reject` once the control loop has applied it.

    Parameters
    ----------
    vehicle : str
    cfg : zenoh.Config
    realtime : bool
        Real time: telemetry that cannot be sent at once is dropped (a slow or stopped subscriber
        must never hold the control loop: the recorder counts the gaps); lockstep: it waits, so
        a lockstep recording has every tick.
    """

    def __init__(self, vehicle: str, cfg: zenoh.Config, *, realtime: bool = False):
        self.keys = keys(vehicle)
        self.session = open_session(cfg)
        self.wildcard = 0  # command queries dropped unexecuted: a wildcard or selector parameters
        self._queryables = [(n, self.keys.cmd(n), True, self.session.declare_queryable(
            self.keys.cmd(n), zenoh.handlers.RingChannel(QUERY_RING))) for n in COMMANDS]
        self._queryables += [(n, self.keys.read(n), False, self.session.declare_queryable(
            self.keys.read(n), zenoh.handlers.RingChannel(QUERY_RING))) for n in READS]
        cc = zenoh.CongestionControl.DROP if realtime else zenoh.CongestionControl.BLOCK
        self._pub = self.session.declare_publisher(self.keys.telemetry, congestion_control=cc)
        self._token = self.session.liveliness().declare_token(self.keys.alive)  # kept: dropped = undeclared
        self._nb: list = []

    def poll(self, limit: int = 64) -> list:
        """Up to ``limit`` waiting queries ``[(name, query), ...]`` (never blocks). A command
        query on a wildcard or with selector parameters is dropped here, counted, never returned."""
        out = []
        for name, key, command, q in self._queryables:
            while len(out) < limit:
                query = q.try_recv()
                if query is None:
                    break
                if command and (str(query.key_expr) != key or str(query.parameters)):
                    self.wildcard += 1
                    query.drop()  # a read of many keys, or a selector: never a command
                    continue
                out.append((name, query))
        return out

    @staticmethod
    def payload(query) -> bytes:
        return query.payload.to_bytes() if query.payload is not None else b""

    def accept(self, name: str, query, body: dict) -> None:
        """Reply to a command or a read on its own key (also when the query was a wildcard)."""
        key = self.keys.cmd(name) if name in COMMANDS else self.keys.read(name)
        with query:  # leaving the block finalizes the query (the asker stops waiting)
            query.reply(key, json.dumps(body))

    @staticmethod
    def reject(query, reason: str) -> None:
        with query:
            query.reply_err(json.dumps({"error": reason}))

    @staticmethod
    def drop(query) -> None:
        """Finalize a query without an answer (over a rate limit: the asker times out)."""
        query.drop()

    def publish(self, payload: bytes) -> None:
        self._pub.put(payload)

    @property
    def telemetry_wanted(self) -> bool:
        """A subscriber matches the telemetry key (Zenoh's matching status: a recorder, a ground
        station, a browser through a router; ~2 us). True when Zenoh cannot say."""
        try:
            return bool(self._pub.matching_status.matching)
        except Exception:  # (a session closing under us: publish as before)
            return True

    def track_neighbours(self, ids: list[str]) -> None:
        """Follow the neighbours' phases and liveliness (fleet alignment); see :meth:`neighbour_phases`."""
        self._phase_pub = self.session.declare_publisher(self.keys.phase)
        self._phases: dict[str, float] = {}
        self._alive: set[str] = set()
        for j in ids:
            kj = keys(j)
            self._nb.append((j, False, self.session.declare_subscriber(kj.phase, zenoh.handlers.RingChannel(8))))
            self._nb.append((j, True, self.session.liveliness().declare_subscriber(
                kj.alive, zenoh.handlers.RingChannel(8), history=True)))

    def neighbour_phases(self) -> dict[str, float]:
        """Latest phase of every neighbour that is alive and has spoken (the rings drained now)."""
        for j, alive, sub in self._nb:
            while (sample := sub.try_recv()) is not None:
                if alive:
                    if sample.kind == zenoh.SampleKind.PUT:
                        self._alive.add(j)
                    else:
                        self._alive.discard(j)
                        self._phases.pop(j, None)
                else:
                    try:
                        self._phases[j] = float(json.loads(sample.payload.to_bytes())["beta0"])
                    except (ValueError, KeyError, TypeError):
                        pass  # a malformed phase is dropped
        return {j: b for j, b in self._phases.items() if j in self._alive}

    def publish_phase(self, beta0: float, t_s: float) -> None:
        self._phase_pub.put(json.dumps({"beta0": beta0, "t_s": t_s}))

    def close(self) -> None:
        try:
            self._token.undeclare()
        finally:
            self.session.close()
