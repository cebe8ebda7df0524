"""Bad command payloads: property-based (pure) and a 10,000-payload fuzz of a live autopilot."""

import json
import random
import threading
import time

import pytest
from hypothesis import given, settings, strategies as st

from rhcflight.autopilot.commands import CommandError, parse_circle, parse_controller, parse_empty
from rhcflight.common.reference import reference_circle
from rhcflight.autopilot.telemetry import decode
from rhcflight.ground.station import CommandRejected, GroundStation

from ..conftest import wait_until

CURRENT = reference_circle(2.0, 0.7)
json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(),
                           lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                           max_leaves=12)


@settings(max_examples=3000, deadline=None)
@given(st.one_of(st.binary(max_size=200), json_values.map(lambda v: json.dumps(v).encode()),
                 st.dictionaries(st.sampled_from(["rho", "xi", "beta0", "x"]), json_values, max_size=4)
                 .map(lambda d: json.dumps(d).encode())))
def test_any_payload_is_a_circle_or_a_reasoned_rejection(payload):
    try:
        c = parse_circle(payload, CURRENT, 3.0)
    except CommandError as exc:
        assert str(exc).startswith("cmd/circle: ") and len(str(exc)) > 12
    else:  # an accepted circle is always a feasible one
        assert 0.8 <= c.rho <= 3.0 and c.xi != 0.0
        assert all(0.5 <= f <= 4.5 for f in c.trim_forces)
    for parse in (parse_controller, lambda p: parse_empty(p, "cmd/arm")):
        try:
            parse(payload)
        except CommandError:
            pass


def _payloads(rng: random.Random, n: int) -> list[bytes]:
    valid = json.dumps({"rho": 2.0, "xi": 0.7}).encode()
    out = []
    for k in range(n):
        kind = k % 4
        if kind == 0:
            out.append(bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 60))))
        elif kind == 1:
            out.append(valid[: rng.randrange(0, len(valid))])
        elif kind == 2:
            out.append(json.dumps({"rho": rng.choice([0.1, 5.0, -1, "2", None, True]),
                                   "xi": rng.choice([0, 0.7, "x", 1e9])}).encode())
        else:
            out.append(json.dumps({"rho": 2.0, "xi": 0.7, rng.choice("abcdef"): 1}).encode())
    return out


def test_ten_thousand_bad_commands_to_a_flying_vehicle(procs, new_instance):
    vid = str(new_instance())
    procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", vid)
    procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "60", "--instance", vid)
    gs = GroundStation(vehicles=[vid])
    samples, lock = [], threading.Lock()
    sub = gs.subscribe(vid, lambda _v, p: (lock.acquire(), samples.append(decode(p)), lock.release()))
    try:
        wait_until(lambda: samples, 20, "telemetry")
        payloads = _payloads(random.Random(11), 10_000)
        reasons = {"validated": 0, "rate limited": 0}
        # 600 a second, 60 queries in flight at a time: over the vehicle's 100 a second of validated
        # queries on one key (the rest are refused as rate limited, with the reason), under its 700 answers
        for start in range(0, len(payloads), 60):
            t_batch = time.monotonic()
            handlers = [gs.session.get(f"rhc/{vid}/cmd/circle", payload=p, timeout=10.0)
                        for p in payloads[start:start + 60]]
            for h in handlers:
                replies = list(h)
                assert len(replies) == 1 and replies[0].err is not None  # every one refused, with a reason
                reason = json.loads(replies[0].err.payload.to_bytes())["error"]
                assert reason.startswith("cmd/circle: ") or reason.startswith("rate limited: "), reason
                reasons["validated" if reason.startswith("cmd/") else "rate limited"] += 1
            time.sleep(max(0.0, 0.1 - (time.monotonic() - t_batch)))
        assert sum(reasons.values()) == 10_000 and reasons["validated"] >= 1500, reasons
        status = gs.command(vid, "status", b"")
        assert status["circle"]["rho"] == 2.0  # still flying the circle it had
        t1 = samples[-1]["t_s"]
        wait_until(lambda: samples[-1]["t_s"] > t1 + 0.1, 10, "flying on")
        assert samples[-1]["circle"]["rho"] == 2.0
        with pytest.raises(CommandRejected, match="off the floor"):
            gs.command(vid, "circle", {"rho": 0.1, "xi": 0.7})
    finally:
        sub.undeclare()
        gs.close()
