"""``rhc-ground fleet --hosts FILE``: where each process of a fleet runs (issue 30).

The file (TOML) gives the router's host and endpoint, and one host per vehicle, each as the
command prefix that runs a process there::

    [router]
    run = ["ip", "netns", "exec", "ns3"]   # a prefix ([] or absent: this host)
    listen = "tcp/10.77.0.4:7446"          # the router's endpoint: every vehicle and this ground station dial it

    [[vehicle]]                             # vehicle 0: its SITL and its autopilot
    run = ["ip", "netns", "exec", "ns0"]
    [[vehicle]]                             # vehicle 1
    run = ["ssh", "pi1"]

A vehicle's SITL and autopilot talk MAVLink on their host's loopback; vehicles reach each other
(their phases) and this ground station (telemetry, commands) only through the router. The
prefix runs this environment's console scripts by their absolute path, and they read the
fleet's scenario files and signing key from its scratch directory: a host reached by ``ssh``
needs the same paths (the same install, the scratch directory on a shared filesystem).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

__all__ = ["FleetHosts", "load_hosts"]


@dataclass(frozen=True)
class FleetHosts:
    router_run: tuple[str, ...]
    router_listen: str
    vehicles: tuple[tuple[str, ...], ...]  # each vehicle's prefix


def _prefix(value, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ValueError(f"{where}.run = {value!r}: a list of non-empty strings (a command prefix)")
    return tuple(value)


def load_hosts(path) -> FleetHosts:
    """The hosts file (module docstring); ValueError naming the file, the key and the rule."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"--hosts {path}: {exc}") from None
    unknown = set(data) - {"router", "vehicle"}
    if unknown:
        raise ValueError(f"--hosts {path}: unknown table {', '.join(sorted(unknown))} (the tables are router, vehicle)")
    router = data.get("router")
    if not isinstance(router, dict) or not isinstance(router.get("listen"), str):
        raise ValueError(f"--hosts {path}: [router] needs listen = \"tcp/ADDRESS:PORT\" (the endpoint every host dials)")
    listen = router["listen"]
    proto, _, rest = listen.partition("/")
    host, sep, port = rest.rpartition(":")
    if proto not in ("tcp", "udp", "quic", "tls") or not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"--hosts {path}: router.listen = {listen!r}: expected tcp/ADDRESS:PORT (port 1..65535)")
    if host in ("127.0.0.1", "localhost", "[::1]") and any(v.get("run") for v in data.get("vehicle", []) if isinstance(v, dict)):
        raise ValueError(f"--hosts {path}: router.listen = {listen!r} is loopback: the other hosts cannot dial it")
    vehicles = data.get("vehicle")
    if not isinstance(vehicles, list) or not vehicles:
        raise ValueError(f"--hosts {path}: no [[vehicle]] table (one per vehicle, in order)")
    prefixes = []
    for i, v in enumerate(vehicles):
        if not isinstance(v, dict) or set(v) - {"run"}:
            raise ValueError(f"--hosts {path}: vehicle {i}: only run = [...] is read (got {v!r})")
        prefixes.append(_prefix(v.get("run"), f"vehicle {i}"))
    return FleetHosts(_prefix(router.get("run"), "router"), listen, tuple(prefixes))
