"""Zenoh user/password authentication and access control with the ready config in config/zenoh/."""

import threading
from pathlib import Path

import pytest

from rhcflight.autopilot.bus import default_endpoint
from rhcflight.ground.station import GroundStation, NoReply

from ..conftest import wait_until

CONFIG = Path(__file__).resolve().parents[2] / "config" / "zenoh"


def test_only_the_operator_commands_while_viewers_read_telemetry(procs, new_instance):
    i = new_instance()
    ep = default_endpoint(i)
    procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", str(i),
                "--zenoh-config", str(CONFIG / "vehicle-acl.json5"), "--zenoh-listen", ep)
    procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "30", "--instance", str(i))
    operator = GroundStation([ep], config_file=str(CONFIG / "operator.json5"))
    viewer = GroundStation([ep], config_file=str(CONFIG / "viewer.json5"))
    anonymous = GroundStation([ep])
    seen = {"operator": 0, "viewer": 0, "anonymous": 0}
    lock = threading.Lock()

    def counter(name):
        def on(_v, _p):
            with lock:
                seen[name] += 1
        return on

    subs = [gs.subscribe(str(i), counter(n)) for n, gs in (("operator", operator), ("viewer", viewer),
                                                             ("anonymous", anonymous))]
    try:
        wait_until(lambda: seen["operator"] >= 20, 20, "telemetry for the operator")
        wait_until(lambda: seen["viewer"] > 10, 10, "telemetry for the viewer")  # telemetry stays readable
        assert seen["anonymous"] == 0  # an unauthenticated session is not let in at all
        with pytest.raises(NoReply):
            viewer.command(str(i), "circle", {"rho": 1.5, "xi": 0.7}, timeout=2.0)
        with pytest.raises(NoReply):
            anonymous.command(str(i), "circle", {"rho": 1.5, "xi": 0.7}, timeout=2.0)
        ack = operator.command(str(i), "circle", {"rho": 1.5, "xi": 0.7})
        assert ack["rho"] == 1.5
    finally:
        for s in subs:
            s.undeclare()
        for gs in (operator, viewer, anonymous):
            gs.close()
