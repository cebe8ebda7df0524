"""The control loop comes first: no ground-station input can crash, starve or steer it.

In-process: every parameter's extremes through the one table, the corners of its ranges flown, a
controller that raises flown by the fallback. Real processes: the same extremes as datagrams on
the GCS port, floods from the GCS peer's port and from a Zenoh session during real-time flights
(bounded in time), a wildcard Zenoh read, and lockstep flights under refused floods compared bit
for bit with the same flight left alone.
"""

import json
import math
import signal
import socket
import time

import numpy as np
import pytest

from rhcflight.common import link
from rhcflight.autopilot.commands import CommandHandler
from rhcflight.autopilot.config import FlightConfig
from rhcflight.common.link import mavlink
from rhcflight.autopilot.params import PARAMS
from rhcflight.common.scenario import ScenarioSpec, example2
from rhcflight.autopilot.tick import FAULT_HOLD_S, ControllerTick
from rhcflight.common.vehicle import polar_to_cartesian

from ..conftest import collect, last_json, physical, start_pair, wait_until
from .floods import UdpFlood, ZenohFlood, gcs_packets

TICK_US = 20_000
ABSURD = (3.4e38, -3.4e38, 1e18, -1e18, 0.0, -0.0, math.nan, math.inf, -math.inf, 1e-300)


def _extremes(p):
    """A parameter's range ends, just outside them, and the absurd values of a careless script."""
    return (p.lo, p.hi, p.lo - max(1e-6, abs(p.lo) * 1e-3), p.hi + max(1e-6, abs(p.hi) * 1e-3), p.hi * 10) + ABSURD


def _flight(**kw):
    tk = ControllerTick(FlightConfig.of(ScenarioSpec(example2()), **kw), clock=lambda: 0.0)
    return tk, CommandHandler(tk, "0")


def _fly(tk, n: int, k0: int = 0):
    """``n`` ticks from Example 2's start state (the filter sees the same state: a disturbance to it)."""
    X = polar_to_cartesian(np.array(example2().z0))
    outs = []
    for k in range(k0, k0 + n):
        ans = tk.receive([(k * TICK_US, X)]).answer
        tk.prepare()
        assert ans is not None and np.all(np.isfinite(ans.forces)) and np.all((0 <= ans.forces) & (ans.forces <= 5.0))
        outs.append(ans)
    return outs


def test_every_parameter_extreme_is_refused_or_flies_and_no_later_command_fails():
    accepted = 0
    tk, h = _flight()
    _fly(tk, 2)
    for p in PARAMS:
        for v in _extremes(p):
            before = tk.view
            ok, reason = h.set_param(p.name, v)
            if not ok:  # refused: a reason naming the parameter, and nothing changed (the flight goes on)
                assert p.name in reason and tk.view.settings == before.settings and tk.view.circle is before.circle
                continue
            accepted += 1
            assert p.writable and p.lo <= v <= p.hi and math.isfinite(v)
            _fly(tk, 2, 2)
            # no accepted value makes a later command fail
            for payload in (b'{"rho": 1.5, "xi": 0.7}', b'{"rho": 2.0, "xi": -0.7}'):
                ok, body = h.handle("circle", payload)
                assert ok, (p.name, v, body)
            _fly(tk, 1, 4)
            assert tk.faults.count == 0, (p.name, v)
            tk, h = _flight()  # the next value on a fresh flight
            _fly(tk, 2)
    assert accepted >= 2 * sum(p.writable for p in PARAMS) - 8  # both ends of (nearly) every range
    tk, h = _flight()
    for name in ("NO_SUCH_PARAM", "\x1b[31mRED\x1b[0m", "Q_R\nFAKE LOG", ""):
        ok, reason = h.set_param(name, 1.0)
        assert not ok and "no such parameter" in reason and "\x1b" not in reason and "\n" not in reason


@pytest.mark.parametrize("corner", ["q_min_r_max", "q_max_r_min", "kf_min", "kf_max", "long_horizon", "fine_step"])
def test_the_corners_of_the_ranges_fly(corner):
    """Every weight at one end of its range and the filter's rates at theirs: the controller is
    built, flies, and takes a new circle (the ranges are what keeps OSQP and the LQR well posed)."""
    tk, h = _flight()
    _fly(tk, 1)
    sets = {"q_min_r_max": [(n, 1e-3) for n in ("Q_R", "Q_BETA", "Q_THETA", "Q_RDOT", "Q_BETADOT", "Q_THDOT")]
            + [("R_FS", 1e3), ("R_FP", 1e3)],
            "q_max_r_min": [(n, 1e3) for n in ("Q_R", "Q_BETA", "Q_THETA", "Q_RDOT", "Q_BETADOT", "Q_THDOT")]
            + [("R_FS", 1e-3), ("R_FP", 1e-3)],
            "kf_min": [("KF_BIAS_RATE", 1e-4), ("KF_FORCE_RATE", 1e-4), ("KF_ACCEL_STD", 1e-4)],
            "kf_max": [("KF_BIAS_RATE", 1.0), ("KF_FORCE_RATE", 1.0), ("KF_ACCEL_STD", 1.0)],
            # the most steps a change in flight may give the plan (MAX_FLIGHT_STEPS), both ways
            "long_horizon": [("RHC_HORIZON", 6.0)],
            "fine_step": [("RHC_HORIZON", 1.2), ("RHC_DT_PRED", 0.02)]}[corner]
    for name, value in sets:
        ok, reason = h.set_param(name, value)
        assert ok, reason
    _fly(tk, 30, 1)
    ok, body = h.handle("circle", b'{"rho": 1.5, "xi": -0.6}')
    assert ok, body
    _fly(tk, 10, 31)
    assert tk.faults.count == 0


class _Exploding:
    """A controller that raises inside its step from the ``after``-th call on (a solver's exception)."""

    def __init__(self, inner, after: int):
        self.inner, self.after, self.calls = inner, after, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, t, Z):
        self.calls += 1
        if self.calls >= self.after:
            raise RuntimeError("OSQPException: 4 (a solver gone wrong)")
        return self.inner.step(t, Z)


def test_a_plan_of_more_steps_is_not_a_change_in_flight():
    tk, h = _flight()
    ok, reason = h.set_param("RHC_HORIZON", 10.0)  # N = 100 of 0.1 s
    assert not ok and "N=100 steps" in reason and "N <= 60" in reason and tk.settings.horizon_s == 3.0
    ok, reason = h.set_param("RHC_DT_PRED", 0.02)  # N = 150 of 0.02 s
    assert not ok and "N=150 steps" in reason and tk.settings.dt_pred_s == 0.1


def test_a_controller_exception_is_flown_by_the_fallback_counted_and_recovered():
    tk, h = _flight()
    _fly(tk, 3)
    tk.ctrl = _Exploding(tk.ctrl, after=2)
    outs = _fly(tk, 10, 3)  # forces finite and within the fans' limits throughout
    assert outs[0].out.mode != "fallback_lqr" and outs[1].out.mode == "fallback_lqr" and outs[1].out.qp_failed
    assert tk.faults.count == 1 and any("controller fault" in t for _, t in tk.pop_events())
    n_hold = round(FAULT_HOLD_S / 0.02)
    outs = _fly(tk, n_hold + 2, 13)
    assert outs[-1].out.mode == "rhc" and not isinstance(tk.ctrl, _Exploding)  # rebuilt, closed loop again
    assert any("controller rebuilt" in t for _, t in tk.pop_events())
    assert tk.summary()["controller_faults"] == 1


# ---------------------------------------------------------------------------- real processes
def _gcs_socket(i):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((link.HOST, link.gcs_port(i)))
    s.settimeout(0.2)
    return s


def _autopilot_addr(s, deadline=30.0):
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        try:
            _, addr = s.recvfrom(65535)
            return addr
        except socket.timeout:
            pass
    raise AssertionError("the autopilot never sent telemetry to its GCS port")


def test_param_set_extremes_and_unknown_names_over_mavlink_leave_it_flying(procs, new_instance):
    """Every extreme of every parameter as a PARAM_SET datagram on the GCS port (the issue's one
    datagram that killed it: Q_BETA = 3.4e38), and names with escape codes: the autopilot flies on,
    answers each known one with its value, never prints a control character."""
    i = new_instance()
    sysid = link.autopilot_sysid(i)
    gcs = _gcs_socket(i)
    try:
        # lockstep flies 600 s in well under the 10 s of datagrams below: a day outlasts the test
        ap = procs.start("rhc-autopilot", "--scenario", "example2", "--instance", str(i), "--json", "--no-zenoh",
                         "--duration", "86400")
        sitl = procs.start("rhc-sitl", "--scenario", "example2", "--instance", str(i), "--duration", "86400")
        addr = _autopilot_addr(gcs)
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        sent = 0
        for p in PARAMS:
            for v in _extremes(p):
                gcs.sendto(mav.param_set_encode(sysid, 1, p.name.encode(), v, mavlink.MAV_PARAM_TYPE_REAL32).pack(mav),
                           addr)
                sent += 1
                time.sleep(0.03)  # within the command rate: each one is handled, none dropped
        time.sleep(2.5)  # the events' rate limit full again: the next three are said, not suppressed
        for name in (b"\x1b[31mRED", b"Q_R\nFAKE", b"NO_SUCH"):
            gcs.sendto(mav.param_set_encode(sysid, 1, name, 1.0, mavlink.MAV_PARAM_TYPE_REAL32).pack(mav), addr)
        wait_until(lambda: "NO_SUCH: no such parameter" in ap.stderr_text, 10, "the unknown names said")
        assert ap.poll() is None and sitl.poll() is None  # both alive
        ap.send_signal(signal.SIGTERM)
        rc, out, err = procs.finish(ap)
        assert rc == 0, err[-2000:]
        s = last_json(out)
        assert s["controller_faults"] == 0 and s["ticks"] > 100
        # the few in range are accepted: each parameter's lo and hi, and 0 for some (at most 3 each)
        assert s["commands"]["rejected"] >= sent - 3 * len(PARAMS)
        assert "\x1b" not in err and "Q_R\nFAKE" not in err and "\\x1b[31mRED" in err  # escaped, not raw
    finally:
        gcs.close()


def _realtime_pair(procs, i, *ap_extra, duration=16):
    key = ["--signing-key", ap_extra[ap_extra.index("--signing-key") + 1]] if "--signing-key" in ap_extra else []
    return start_pair(procs, i, "--scenario", "example2", "--realtime", "--json", ap=ap_extra,
                      sitl=("--duration", str(duration), *key))


def _finish_realtime(procs, ap, sitl, flight_over=None):
    """The pair's summaries once the flight is over; ``flight_over()`` is called as soon as the
    SITL has ended, before the autopilot is stopped (a flood stopped there is counted against the
    flight, not against the processes' teardown, when nobody reads its port any more)."""
    rc, out, err = procs.finish(sitl, timeout=120)
    assert rc == 0, err
    if flight_over is not None:
        flight_over()
    ap.send_signal(signal.SIGTERM)
    rca, outa, erra = procs.finish(ap, timeout=60)
    assert rca == 0, erra[-2000:]
    return last_json(out), last_json(outa)


def _report(name: str, **figures) -> None:
    """The figures docs/reliability.md quotes (``pytest -s`` prints them)."""
    print(f"\nreliability[{name}]: {json.dumps(figures)}")


def _assert_flew_through(plant, track, n_ticks):
    assert track["ticks"] >= 0.99 * n_ticks, track["ticks"]  # >= 99% of the ticks flown
    assert plant["failsafes"] == [], plant["failsafes"]  # the fans never cut
    assert plant["radius_violation_m"] <= 1e-3 and plant["force_violation_n"] == 0.0  # constraints kept
    assert track["controller_faults"] == 0


def test_a_20k_datagram_flood_and_a_zenoh_query_flood_do_not_starve_the_tick(procs, new_instance):
    """From the GCS peer's own port, 20,000 datagrams a second (heartbeats, parameter lists,
    message requests, out-of-range PARAM_SETs, NaN arms, garbage), and 700 Zenoh queries a second
    (reads, wildcard reads, bad and wildcard commands), through a 16 s real-time flight."""
    i = new_instance()
    flood = UdpFlood(link.gcs_port(i), gcs_packets(link.autopilot_sysid(i)), rate=20_000)
    try:
        ap, sitl = _realtime_pair(procs, i)
        z = ZenohFlood(i, rate=700)
        flood.start()
        z.start()
        plant, track = _finish_realtime(procs, ap, sitl, flight_over=flood.stop)
    finally:
        flood.stop()
    z.stop()
    assert flood.sent > 200_000 and z.sent > 8000  # the floods ran through the flight
    _report("gcs+zenoh flood", udp_sent=flood.sent, zenoh_sent=z.sent, ticks=track["ticks"], of=800,
            deadline_misses=track["deadline_misses"], failsafes=len(plant["failsafes"]), r_min=plant["r_min"],
            compute_ms=track["compute_ms"], bytes_in=flood.sent_bytes, bytes_out=flood.received_bytes,
            ground=track["ground_service"], kernel_dropped=track["gcs_link"]["kernel_dropped"],
            unread_at_close=track["gcs_link"]["unread_at_close"])
    _assert_flew_through(plant, track, 800)
    g, gl = track["ground_service"], track["gcs_link"]
    # every datagram read and counted, dropped by the kernel (the service's budget spent) and
    # counted, or counted as still queued when the service stopped: none lost uncounted (the 1%
    # allows for loopback's backlog, whose drops no socket counts)
    assert gl["received"] + gl["kernel_dropped"] + gl["unread_at_close"] >= 0.99 * flood.sent, (gl, flood.sent)
    # of those read, at most the total rate limit (500 a second) parsed: the rest dropped unread
    assert gl["received"] - g["datagrams_limited"] <= 500 * 20, (g, gl)
    assert g["zenoh_wildcard"] > 0 and track["commands"]["accepted"] == 0  # no command among them executed
    # answers paced: the ground station got back far fewer bytes than it sent
    assert flood.received_bytes < 0.05 * flood.sent_bytes, (flood.received_bytes, flood.sent_bytes)
    assert z.ok_keys and set(z.ok_keys) <= {f"rhc/{i}/status", f"rhc/{i}/params"}  # reads answered, nothing else


def test_a_param_list_flood_on_a_signed_gcs_link(procs, tmp_path, new_instance):
    """PARAM_REQUEST_LIST at 1,000 a second with --gcs-require-signing (the issue's 9 failsafes and
    0.29 m into the obstacle), and unsigned disarms among them: flown through, never disarmed,
    the answers paced (one list at a time)."""
    i = new_instance()
    key = tmp_path / "k"
    key.write_text("ab" * 32)
    sysid = link.autopilot_sysid(i)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    disarm = mav.command_long_encode(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
    packets = gcs_packets(sysid, kinds=("list",)) + [disarm]
    flood = UdpFlood(link.gcs_port(i), packets, rate=1000)
    try:
        ap, sitl = _realtime_pair(procs, i, "--gcs-require-signing", "--signing-key", str(key), "--no-zenoh")
        flood.start()
        plant, track = _finish_realtime(procs, ap, sitl)
    finally:
        flood.stop()
    assert flood.sent > 10_000
    _report("param list flood, signed", sent=flood.sent, ticks=track["ticks"], of=800, r_min=plant["r_min"],
            failsafes=len(plant["failsafes"]), param_values=flood.received_types.get(mavlink.MAVLINK_MSG_ID_PARAM_VALUE, 0),
            bytes_in=flood.sent_bytes, bytes_out=flood.received_bytes, unsigned=track["gcs_link"]["unsigned"],
            accepted=track["commands"]["accepted"])
    _assert_flew_through(plant, track, 800)
    assert plant["r_min"] >= 0.8 - 1e-3
    assert track["commands"]["accepted"] == 0  # no unsigned disarm obeyed
    assert track["gcs_link"]["unsigned"] > 0
    values = flood.received_types.get(mavlink.MAVLINK_MSG_ID_PARAM_VALUE, 0)
    assert values <= 2.5 * len(PARAMS) * 16 + len(PARAMS), values  # at most two lists a second answered


FLIGHT = ("--scenario", "example1", "--duration", "6")


def _flown(summary: dict) -> dict:
    """The flight's own fields: ``physical`` without the refused commands' count."""
    return {k: v for k, v in physical(summary).items() if k != "commands"}


@pytest.fixture(scope="module")
def clean():
    """The lockstep flight left alone (its own processes, its own instance)."""
    from ..conftest import Procs

    ps = Procs()
    try:
        ap = ps.start("rhc-autopilot", *FLIGHT, "--instance", "97", "--json")
        ap.wait_for("autopilot up")
        sitl = ps.start("rhc-sitl", *FLIGHT, "--instance", "97", "--json")
        return collect(ps, ap, sitl)
    finally:
        ps.close()


def test_lockstep_under_refused_floods_and_wildcard_reads_is_the_clean_flight(procs, clean, new_instance):
    """A lockstep flight while the GCS peer floods refused and read-only traffic and a Zenoh
    session reads ``rhc/**``, ``rhc/*/cmd/*`` and ``cmd/disarm?now=1`` (a monitoring tool's reads):
    bit-identical to the flight left alone, never disarmed, the reads answered."""
    i = new_instance()
    flood = UdpFlood(link.gcs_port(i), gcs_packets(link.autopilot_sysid(i)), rate=20_000)
    try:
        ap = procs.start("rhc-autopilot", *FLIGHT, "--instance", str(i), "--json")
        ap.wait_for("autopilot up")
        z = ZenohFlood(i, rate=300, selectors=[("rhc/**", b""), ("rhc/*/cmd/*", b""),
                                               (f"rhc/{i}/cmd/disarm?now=1", b""), (f"rhc/{i}/cmd/arm?x", b"")])
        z.start()
        flood.start()
        wait_until(lambda: flood.sent > 1000 and z.sent > 10, 10, "the floods under way")
        sitl = procs.start("rhc-sitl", *FLIGHT, "--instance", str(i), "--json")
        plant, track = collect(procs, ap, sitl)
    finally:
        flood.stop()
    z.stop()
    _report("lockstep under refused floods", udp_sent=flood.sent, zenoh_sent=z.sent, ok_keys=z.ok_keys,
            wildcard=track["ground_service"]["zenoh_wildcard"], identical=_flown(track) == _flown(clean[1]))
    assert physical(plant) == physical(clean[0])
    assert _flown(track) == _flown(clean[1])  # bit-identical, the command counters aside
    assert track["commands"]["accepted"] == 0 and track["ground_service"]["zenoh_wildcard"] > 0
    assert z.ok_keys.get(f"rhc/{i}/status", 0) > 0 and set(z.ok_keys) <= {f"rhc/{i}/status", f"rhc/{i}/params"}
