"""The ground station's Zenoh session: commands to vehicles, their liveliness, their telemetry."""

from __future__ import annotations

import json

import zenoh

from rhcflight.autopilot.bus import default_endpoints, keys, session_config
from rhcflight.autopilot.commands import READS

__all__ = ["GroundStation", "CommandRejected", "NoReply"]


class CommandRejected(Exception):
    """The vehicle answered with ``reply_err``; the message is its reason."""


class NoReply(Exception):
    """No vehicle answered in time (not running, or not reachable)."""


class GroundStation:
    """A Zenoh session connected to the vehicles' endpoints (loopback peers by default)."""

    def __init__(self, connect: list[str] | None = None, *, vehicles: list[str] = ("0",), mode: str = "peer",
                 config_file: str | None = None):
        if connect is None and config_file is None:
            connect = default_endpoints(vehicles)
        self.session = zenoh.open(session_config(mode=mode, connect=connect, config_file=config_file))

    def command(self, vehicle: str, name: str, payload: bytes | str | dict = b"", timeout: float = 5.0) -> dict:
        """Send ``cmd/<name>`` (or read ``status``, ``params``); return the accepted reply, raise on
        rejection."""
        k = keys(vehicle)
        key = k.read(name) if name in READS else k.cmd(name)
        if isinstance(payload, dict):
            payload = json.dumps(payload)
        if isinstance(payload, str):
            payload = payload.encode()
        for reply in self.session.get(key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            err = reply.err.payload.to_bytes()
            try:
                reason = json.loads(err)["error"]
            except (ValueError, KeyError, TypeError):
                reason = err.decode(errors="replace")
            if reason == "Timeout":
                break
            raise CommandRejected(reason)
        raise NoReply(f"no vehicle {vehicle!r} answered {key} within {timeout:g} s")

    def alive(self, timeout: float = 1.0) -> list[str]:
        """Ids of the vehicles whose liveliness token is up."""
        out = []
        for reply in self.session.liveliness().get("rhc/*/alive", timeout=timeout):
            if reply.ok is not None:
                out.append(str(reply.ok.key_expr).split("/")[1])
        return sorted(set(out))

    def subscribe(self, vehicle: str, callback):
        """Telemetry of one vehicle (``"*"``: all) to ``callback(vehicle_id, payload_bytes)``."""
        key = "rhc/*/telemetry" if vehicle == "*" else keys(vehicle).telemetry

        def on_sample(sample):
            callback(str(sample.key_expr).split("/")[1], sample.payload.to_bytes())

        return self.session.declare_subscriber(key, on_sample)

    def close(self) -> None:
        self.session.close()
