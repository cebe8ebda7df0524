"""Several "hosts" on this machine, for the tests and benchmarks of what crosses a network:
network namespaces, each with one veth into a bridge that lives in a namespace of its own,
addresses 10.77.0.1, .2, ... (issue 30). Traffic goes only
between these namespaces: none of them has a route out, the machine's own namespace is not
joined. Root only (``ip netns``); :func:`unavailable` says why not, for the tests to skip.

A process is started in host ``i`` with ``hosts.run(i) + argv`` (``ip netns exec`` executes the
command in place: its PID is the process's own, ended by it as every test process is).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

__all__ = ["Hosts", "unavailable"]

SUBNET = "10.77.0"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"rhcprobe{os.getpid()}"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"ip netns add failed: {r.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


class Hosts:
    """``n`` namespaces on one bridge (module docstring); a context manager that deletes them."""

    def __init__(self, n: int):
        tag = f"{os.getpid() % 100000}"
        self.switch = f"rhcsw{tag}"
        self.names = [f"rhc{tag}h{i}" for i in range(n)]
        self._made: list[str] = []
        try:
            self._add(self.switch)
            _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.switch, "link", "set", "br0", "up")
            for i, name in enumerate(self.names):
                self._add(name)
                a, b = f"v{tag}x{i}a", f"v{tag}x{i}b"  # made here, then one end moved into each namespace
                _ip("link", "add", a, "type", "veth", "peer", "name", b)
                _ip("link", "set", a, "netns", name)
                _ip("link", "set", b, "netns", self.switch)
                _ip("-n", name, "link", "set", a, "name", "eth0")
                _ip("-n", name, "addr", "add", f"{self.addr(i)}/24", "dev", "eth0")
                _ip("-n", name, "link", "set", "eth0", "up")
                _ip("-n", self.switch, "link", "set", b, "master", "br0")
                _ip("-n", self.switch, "link", "set", b, "up")
        except Exception:
            self.close()
            raise

    def _add(self, name: str) -> None:
        _ip("netns", "add", name)
        self._made.append(name)
        _ip("-n", name, "link", "set", "lo", "up")

    def addr(self, i: int) -> str:
        return f"{SUBNET}.{i + 1}"

    def run(self, i: int) -> list[str]:
        """The prefix that runs a command in host ``i``."""
        return ["ip", "netns", "exec", self.names[i]]

    def fleet_hosts(self, path, router: int, vehicles) -> Path:
        """A ``rhc-ground fleet --hosts`` file (ground/hosts.py) at ``path``: the router in host
        ``router`` on port 7446, vehicle ``k`` in host ``vehicles[k]``."""
        path = Path(path)
        path.write_text(f'[router]\nrun = {json.dumps(self.run(router))}\nlisten = "tcp/{self.addr(router)}:7446"\n'
                        + "".join(f"[[vehicle]]\nrun = {json.dumps(self.run(i))}\n" for i in vehicles))
        return path

    def cut(self, i: int) -> None:
        """Host ``i`` off the network (its link down): a lost host."""
        _ip("-n", self.names[i], "link", "set", "eth0", "down")

    def close(self) -> None:
        for name in reversed(self._made):  # deleting a namespace deletes its veth ends
            _ip("netns", "del", name, check=False)
        self._made = []

    def __enter__(self) -> "Hosts":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
