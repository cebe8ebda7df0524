"""Bytes on every MAVLink port during a real-time flight: counted and dropped, the flight goes on."""

import math
import os
import random
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from rhcflight.common.link import gcs_port, sim_port
from ..conftest import finish_pair, last_json  # noqa: E402

N_PER_PORT = 10_000


def _odometry(mav, t_usec, x=1.0, y=0.0, yaw=0.0, v=0.0):
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    return mav.odometry_encode(t_usec, 1, 1, x, y, 0.0, q, v, v, 0.0, 0.0, 0.0, 0.0, [math.nan] + [0.0] * 20,
                               [math.nan] + [0.0] * 20, 0, 0, 100).pack(mav)


def _fuzz_datagrams(rng: random.Random, n: int, sysid: int) -> list[bytes]:
    """Random bytes, truncated frames, and valid frames with absurd values, in equal parts."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_USER1)
    good = _odometry(mav, 1_000_000)
    out = []
    absurd = [
        lambda: _odometry(mav, 2_000_000, x=math.nan),
        lambda: _odometry(mav, 2_000_000, x=math.inf),
        lambda: _odometry(mav, 2_000_000, x=1e9, y=-1e9),
        lambda: _odometry(mav, 2_000_000, v=1e6),
        lambda: _odometry(mav, rng.randrange(1, 10_000), x=1.0),  # time going backwards
        lambda: mav.hil_actuator_controls_encode(1, [math.nan] * 16, 128, 1).pack(mav),
        lambda: mav.hil_actuator_controls_encode(1, [1e9] * 16, 128, 1).pack(mav),
        lambda: mav.command_long_encode(1, 1, 400, 0, math.nan, 0, 0, 0, 0, 0, 0).pack(mav),
    ]
    for k in range(n):
        kind = k % 3
        if kind == 0:
            out.append(bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 300))))
        elif kind == 1:
            out.append(good[: rng.randrange(1, len(good))])
        else:
            out.append(absurd[k % len(absurd)]())
    return out


def test_fuzzed_mavlink_ports_change_nothing(procs, new_instance):
    i = new_instance()
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", str(i), "--json",
                     "--no-zenoh")
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "14",
                       "--instance", str(i), "--json")
    rng = random.Random(7)
    sim_data = _fuzz_datagrams(rng, N_PER_PORT, i + 1)
    gcs_data = _fuzz_datagrams(rng, N_PER_PORT, 255)
    sitl.wait_for("real time starts", timeout=30)  # flying (the autopilot's start-up is not a fixed time)
    time.sleep(1.0)  # the condition: a second of genuine flight before the fuzzing
    inj = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", gcs_port(i)))  # the autopilot sends its telemetry here and reads replies
    gcs.setblocking(False)
    try:
        t0 = time.monotonic()
        for k, (a, b) in enumerate(zip(sim_data, gcs_data)):
            inj.sendto(a, ("127.0.0.1", sim_port(i)))  # the autopilot's sim port
            try:
                _, ap_gcs_addr = gcs.recvfrom(4096)
                gcs.sendto(b, ap_gcs_addr)  # answer on the GCS link with garbage
            except BlockingIOError:
                pass
            if k % 50 == 0:
                time.sleep(0.01)  # ~5,000 datagrams a second
        assert time.monotonic() - t0 < 10  # the flight (14 s) outlasts the injection
    finally:
        inj.close()
        gcs.close()
    plant, track = finish_pair(procs, ap, sitl, timeout=120)
    # the flight went on as if nothing happened
    assert plant["ticks"] == 700 and plant["failsafes"] == []
    assert plant["radius_violation_m"] == 0.0
    assert track["final_error"] < 0.1
    # and every injected datagram was counted: the sim port hears only the SITL it pinned, so all
    # of them are foreign, dropped unread
    c = track["link"]
    assert c["foreign"] >= N_PER_PORT - 10


def test_fuzzed_sitl_port_changes_nothing(procs, new_instance):
    """A fake autopilot answers each state with garbage, absurd controls and stale echoes, then
    the real answer: the SITL flies every tick with the real controls only, and counts the rest."""
    i = new_instance()
    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    srv.bind(("127.0.0.1", sim_port(i)))  # where the SITL sends its states
    srv.settimeout(10.0)
    mav = mavlink.MAVLink(None, srcSystem=i + 1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    rng = random.Random(9)
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--instance", str(i), "--duration", "70", "--json",
                       "--resend", "0.05")
    sent_bad = 0
    answered = set()
    try:
        while sent_bad < N_PER_PORT or len(answered) < 3500:
            try:
                data, addr = srv.recvfrom(4096)
            except socket.timeout:
                break
            msgs = parser.parse_buffer(data) or []
            for m in msgs:
                if m.get_type() != "ODOMETRY":
                    continue
                t = m.time_usec
                for bad in (bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 80))),
                            mav.hil_actuator_controls_encode(t, [math.nan] * 16, 128, 1).pack(mav),
                            mav.hil_actuator_controls_encode(t, [1e6] * 16, 128, 1).pack(mav)[:-3]):
                    srv.sendto(bad, addr)
                    sent_bad += 1
                srv.sendto(mav.hil_actuator_controls_encode(t, [0.8, 0.7] + [0.0] * 14, 128, 1).pack(mav), addr)
                if t > 0:  # and a stale echo of the previous tick
                    srv.sendto(mav.hil_actuator_controls_encode(t - 20_000, [1.0] * 16, 128, 1).pack(mav), addr)
                answered.add(t)
        rc, out, err = procs.finish(sitl, timeout=120)
    finally:
        srv.close()
    assert rc == 0, err
    plant = last_json(out)
    assert plant["ticks"] == 3500 and sent_bad >= N_PER_PORT
    c = plant["link"]
    assert c["malformed"] + c["invalid"] >= (2 * N_PER_PORT) // 3 - 10
    assert c["duplicate"] >= 3000  # the stale echoes
    # only the real answers were flown: forces exactly 0.8 and 0.7 of f_max, all the way
    assert abs(plant["force_min_n"] - 3.5) < 1e-6 and abs(plant["force_max_n"] - 4.0) < 1e-6  # float32
