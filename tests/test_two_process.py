"""rhc-sitl and rhc-autopilot as real processes over MAVLink on 127.0.0.1."""

import os
import signal
import subprocess
import time

import pytest
from pymavlink import mavutil

from rhcflight.common.link import autopilot_sysid, gcs_port
from rhcflight.common.options import rt_priority_allowed

from .conftest import BIN, collect, finish_pair, last_json, physical

def fly_pair(procs, instance: int, *extra_sitl: str, scenario=("--scenario", "example2"), tlog=None):
    ap_args = [*scenario, "--instance", str(instance), "--duration", "30", "--json"]
    if tlog:
        ap_args += ["--tlog", str(tlog)]
    ap = procs.start("rhc-autopilot", *ap_args)
    sitl = procs.start("rhc-sitl", *scenario, "--instance", str(instance), "--json", *extra_sitl)
    return ap, sitl


def test_lockstep_flight_matches_rhc_sim_and_is_deterministic(procs, sim, tmp_path, new_instance):
    # two vehicles side by side (two instances), the same scenario: the determinism check
    a1, s1 = fly_pair(procs, new_instance(), tlog=tmp_path / "v1.tlog")
    a2, s2 = fly_pair(procs, new_instance())
    plant1, track1 = collect(procs, a1, s1)
    plant2, track2 = collect(procs, a2, s2)
    ref = sim("--scenario", "example2")
    assert plant1["ticks"] == track1["ticks"] == ref["ticks"] == 1500
    for key in ("r_min", "radius_violation_m"):
        assert abs(plant1[key] - ref[key]) <= 1e-4, key
    assert abs(track1["cost"] - ref["cost"]) <= 1e-4
    assert abs(track1["converged_s"] - ref["converged_s"]) <= ref["tick_s"] + 1e-9
    assert track1["qp_failures"] == 0 and plant1["radius_violation_m"] <= 1e-3
    assert track1["controller_faults"] == 0  # the fault guard flew no fallback (it would hide a controller's bug)
    # lockstep determinism: bit-identical apart from the timing fields
    assert physical(plant1) == physical(plant2)
    assert physical(track1) == physical(track2)
    # the autopilot's .tlog is a MAVLink log pymavlink's mavlogdump reads
    dump = subprocess.run([str(BIN / "mavlogdump.py"), "--types", "ODOMETRY", str(tmp_path / "v1.tlog")],
                          capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0
    assert dump.stdout.count("ODOMETRY") >= 1500


def test_lockstep_paper_scheme_matches_rhc_sim(procs, sim, new_instance):
    """--paper in the autopilot: plans held between updates across MAVLink ticks, the same flight."""
    vid = str(new_instance())
    ap = procs.start("rhc-autopilot", "--scenario", "example2", "--paper", "--instance", vid,
                     "--duration", "30", "--json")
    sitl = procs.start("rhc-sitl", "--scenario", "example2", "--instance", vid, "--json")
    plant, track = collect(procs, ap, sitl)
    ref = sim("--scenario", "example2", "--paper")
    assert abs(track["cost"] - ref["cost"]) <= 1e-4
    assert track["converged_s"] == ref["converged_s"] and abs(plant["r_min"] - ref["r_min"]) <= 1e-4


def test_lockstep_camera_dropout_and_a_weakened_fan_fly_as_rhc_sim_does(procs, sim, new_instance):
    """The SITL's camera goes dark for 0.5 s at 8 s and its port fan drops to 0.6 at 14 s: the
    autopilot (which knows neither) flies through the gap on its filter without a failsafe,
    declares the fan fault and slows the circle, and the flight is rhc-sim's with the same faults."""
    faults = ("--sensor-dropout", "8,8.5", "--fan-fault", "14,1,0.6")
    vid = str(new_instance())
    ap = procs.start("rhc-autopilot", "--scenario", "example2", "--instance", vid, "--duration", "30", "--json")
    sitl = procs.start("rhc-sitl", "--scenario", "example2", "--instance", vid, "--json", *faults)
    plant, track = collect(procs, ap, sitl)
    ref = sim("--scenario", "example2", "--duration", "30", *faults)
    assert plant["failsafes"] == [] and track["qp_failures"] == 0 and plant["radius_violation_m"] <= 1e-3
    assert tuple(plant["sensor"]["dropout_s"]) == (8.0, 8.5) and tuple(plant["plant"]["fan_fault"]) == (14.0, 1.0, 0.6)
    f, g = track["fan_fault"], ref["fan_fault"]
    assert f["side"] == "port" and 14.0 < f["declared_s"] < 15.5 and f["degraded"]["xi"] < 0.7
    # the same tick (the autopilot's clock is the SITL's microseconds), the same degraded circle
    assert abs(f["declared_s"] - g["declared_s"]) < 1e-6 and f["degraded"]["xi"] == pytest.approx(g["degraded"]["xi"])
    # the autopilot scores what it knows, its estimate against its target: rhc-sim's target_cost
    assert abs(track["cost"] - ref["target_cost"]) <= 1e-4 and abs(plant["r_min"] - ref["r_min"]) <= 1e-4


def test_lockstep_with_20_percent_loss_flies_the_same_flight(procs, new_instance):
    a1, s1 = fly_pair(procs, new_instance(), "--duration", "8", scenario=("--scenario", "example1"))
    a2, s2 = fly_pair(procs, new_instance(), "--duration", "8", "--loss", "0.2", "--seed", "5", scenario=("--scenario", "example1"))
    plant1, _ = finish_pair(procs, a1, s1)
    plant2, _ = finish_pair(procs, a2, s2)
    assert plant2["link"]["dropped"] > 50
    assert physical(plant1) == physical(plant2)


def test_realtime_flight_keeps_its_deadlines(procs, new_instance):
    vid = str(new_instance())
    ap = procs.start("rhc-autopilot", "--scenario", "example2", "--realtime", "--instance", vid, "--json")
    sitl = procs.start("rhc-sitl", "--scenario", "example2", "--realtime", "--duration", "12",
                       "--instance", vid, "--json")
    plant, track = finish_pair(procs, ap, sitl)
    assert plant["ticks"] == 600
    assert plant["radius_violation_m"] <= 1e-3 and plant["force_violation_n"] == 0.0
    assert track["ticks"] >= 570
    assert track["deadline_misses"] <= 0.05 * track["ticks"]  # a sanity bound: the CI's load decides
    assert set(track["jitter_ms"]) == {"p50", "p99", "max"}
    assert track["jitter_ms"]["p50"] < 5.0  # a sanity bound, not a benchmark
    assert plant["failsafes"] == []


def test_autopilot_killed_in_real_time_then_restarted(procs, new_instance):
    vid = str(new_instance())
    # Example 1 takes 12.1 s to come within 0.1 of the circle from its start; the new autopilot
    # takes over at 3.5-4.1 s (1.3-1.8 s after the kill), so 22 s leaves it 18 s to do so again.
    # 16 s left it 12 s: final errors 0.09-0.13, a coin toss on every machine.
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "22",
                       "--instance", vid, "--json")
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", vid)
    sitl.wait_for("autopilot answered: real time starts", timeout=30)
    time.sleep(2.0)  # the condition: fly a little under the first autopilot
    os.kill(ap.pid, signal.SIGKILL)
    ap.wait(timeout=10)
    sitl.wait_for("failsafe: no actuator controls", timeout=10)
    ap2 = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", vid, "--json")
    plant, track = finish_pair(procs, ap2, sitl)
    fs = plant["failsafes"]
    assert len(fs) >= 1
    # fans off within 0.2 s of simulated time (plus the tick that notices it)
    assert fs[0]["after_s"] <= 0.2 + 0.02 + 1e-9
    assert "until_s" in fs[0]  # the new autopilot's controls switched them back on
    assert plant["radius_violation_m"] <= 1e-3
    assert track["ticks"] > 400
    assert track["converged_s"] is not None and track["final_error"] < 0.1  # tracking again


def test_ground_station_sees_telemetry_and_arms(procs, new_instance):
    vid = str(new_instance())
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port(int(vid))}", source_system=255, source_component=190)
    texts = []

    def wait_for(pred, timeout=10.0):
        """Read every message (keeping the STATUSTEXTs) until one satisfies pred."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = gcs.recv_match(blocking=True, timeout=0.5)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            if pred(m):
                return m
        pytest.fail("expected message never came")

    try:
        procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", vid, "--start-disarmed")
        procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "15", "--instance", vid)
        hb = wait_for(lambda m: m.get_type() == "HEARTBEAT")
        assert hb.get_srcSystem() == autopilot_sysid(int(vid))  # instance i -> system id i + 1
        assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        pos = wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED")
        assert abs((pos.x ** 2 + pos.y ** 2) ** 0.5 - 3.0) < 0.5  # Example 1 starts at r = 3 m
        wait_for(lambda m: m.get_type() == "ATTITUDE")
        wait_for(lambda m: m.get_type() == "SYS_STATUS")
        for arm in (1, 0):
            gcs.mav.command_long_send(autopilot_sysid(int(vid)), 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, arm, 0, 0, 0, 0, 0, 0)
            ack = wait_for(lambda m: m.get_type() == "COMMAND_ACK")
            assert ack.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
            wait_for(lambda m: m.get_type() == "HEARTBEAT"
                     and bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == bool(arm))
        assert "armed" in texts and "disarmed" in texts
        # anything but arm/disarm is refused, with an ACK that says so
        gcs.mav.command_long_send(autopilot_sysid(int(vid)), 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = wait_for(lambda m: m.get_type() == "COMMAND_ACK")
        assert ack.result == mavutil.mavlink.MAV_RESULT_UNSUPPORTED
    finally:
        gcs.close()


def test_sitl_restart_starts_a_new_flight_without_restarting_the_autopilot(procs, new_instance):
    vid = str(new_instance())
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--instance", vid, "--json")
    first = procs.start("rhc-sitl", "--scenario", "example1", "--instance", vid, "--duration", "4", "--json")
    rc, out, err = procs.finish(first)
    assert rc == 0 and last_json(out)["ticks"] == 200, err
    second = procs.start("rhc-sitl", "--scenario", "example1", "--instance", vid, "--duration", "3", "--json")
    rc, out, err = procs.finish(second)
    assert rc == 0 and last_json(out)["ticks"] == 150, err
    ap.send_signal(signal.SIGTERM)
    rc, out, err = procs.finish(ap)
    assert rc == 0
    assert "sitl restarted: new flight" in err
    assert last_json(out)["ticks"] == 150  # the summary is the new flight's


def test_a_mismatched_vehicle_with_a_camera_flies_as_in_rhc_sim(procs, sim, new_instance):
    """The SITL simulates the plant and the sensor (noise from its seed); the autopilot's filter is
    told the sensor's noise and latency: together they fly rhc-sim's flight of the same case."""
    sensor = ("--pos-noise", "0.01", "--angle-noise", "0.02", "--vel-noise", "0.02", "--latency", "0.03")
    plant = ("--mass-scale", "1.2", "--meas-rate", "60", "--seed", "3")
    vid = str(new_instance())
    ap = procs.start("rhc-autopilot", "--scenario", "example2", "--instance", vid, "--duration", "20", "--json",
                     "--no-zenoh", *sensor)
    sitl = procs.start("rhc-sitl", "--scenario", "example2", "--instance", vid, "--duration", "20", "--json",
                       *sensor, *plant)
    p, t = collect(procs, ap, sitl)
    ref = sim("--scenario", "example2", "--duration", "20", *sensor, *plant)
    assert p["plant"] == ref["plant"] and p["sensor"] == ref["sensor"]
    assert t["estimator"] == ref["estimator"] == "kf"
    for key in ("r_min", "radius_violation_m"):
        assert abs(p[key] - ref[key]) <= 1e-4, key
    # the autopilot scores what it flew (its estimate against its target): rhc-sim's target_* figures
    assert abs(t["cost"] - ref["target_cost"]) <= 1e-4
    assert abs(t["final_error"] - ref["target_final_error"]) <= 1e-4
    assert abs(t["converged_s"] - ref["target_converged_s"]) <= ref["tick_s"] + 1e-9


def _threads(pid: int) -> list[int]:
    """Every thread of process ``pid`` and of its children's (the autopilot's ground service is a
    process of its own, with its Zenoh session's threads)."""
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        out.append(int(tid))
        with open(f"/proc/{pid}/task/{tid}/children") as f:
            for child in f.read().split():
                out += _threads(int(child))
    return out


@pytest.mark.skipif(not rt_priority_allowed(), reason="SCHED_FIFO needs root or CAP_SYS_NICE (ulimit -r)")
def test_rt_priority_flies_every_thread_under_sched_fifo_and_the_same_flight(procs, new_instance):
    """``--rt-priority``: every thread of the autopilot (the builder's, and its ground service's
    process with its Zenoh session's too) under SCHED_FIFO, the flight (its SITL too under
    SCHED_FIFO) bit for bit the normal one; without the privilege, refused at start naming what is
    missing. (``--spin 0``: the suite's other worker keeps its cores while these two wait for
    each other.)"""
    flown = []
    for rt in ("0", "5"):
        i = str(new_instance())
        common = ["--scenario", "example1", "--duration", "5", "--instance", i, "--spin", "0", "--rt-priority", rt]
        ap = procs.start("rhc-autopilot", *common, "--json")
        ap.wait_for("autopilot up", timeout=60)
        want = {os.SCHED_FIFO} if rt == "5" else {os.SCHED_OTHER}
        threads = _threads(ap.pid)  # up: the builder, the ground service and its session have started
        assert len(threads) >= 5, threads
        assert {os.sched_getscheduler(t) for t in threads} == want
        sitl = procs.start("rhc-sitl", *common, "--json")
        plant, track = collect(procs, ap, sitl)
        assert plant["ticks"] == 250
        flown.append((physical(plant), physical(track)))
    assert flown[0] == flown[1]
    setpriv = "/usr/bin/setpriv"
    if os.geteuid() == 0 and os.path.exists(setpriv):  # root without CAP_SYS_NICE: what a user is
        r = subprocess.run([setpriv, "--bounding-set=-sys_nice", str(BIN / "rhc-sitl"), "--rt-priority", "10"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "the kernel refused SCHED_FIFO: it needs root or CAP_SYS_NICE" in r.stderr, r.stderr
        assert "ulimit -r 10" in r.stderr
