"""Link faults injected by the SITL (seeded): nothing crashes or deadlocks; what differs is said."""

import signal

from ..conftest import finish_pair, physical, start_pair, wait_until


def _pair(procs, instance, *sitl_extra, scenario="example1", duration="8", realtime=False):
    mode = ["--realtime"] if realtime else []
    ap, sitl = start_pair(procs, instance, "--scenario", scenario, "--json", *mode, ap=("--no-zenoh",),
                          sitl=("--duration", duration, *sitl_extra))
    return finish_pair(procs, ap, sitl)


def test_lockstep_under_every_fault_flies_the_clean_flight(procs, new_instance):
    clean, clean_ap = _pair(procs, new_instance())
    faulty, faulty_ap = _pair(procs, new_instance(), "--loss", "0.1", "--delay", "0.002", "--jitter", "0.002",
                              "--duplicate", "0.1", "--reorder", "0.1", "--seed", "3")
    f = faulty["link"]
    assert f["dropped"] > 20 and f["duplicated"] > 20 and f["reordered"] > 20
    # resend + de-duplication by time_usec make the faults invisible to the flight
    assert physical(faulty) == physical(clean)
    assert physical(faulty_ap) == physical(clean_ap)
    # and the autopilot saw (and dropped, counted) the duplicates and stale copies
    assert faulty_ap["link"]["duplicate"] + faulty_ap["link"]["stale"] > 10


def test_realtime_example2_with_20_percent_loss_both_ways(procs, new_instance):
    # Example 2 converges at ~18.6 s with 20% loss (docs/reliability.md): 25 s leave it room
    plant, track = _pair(procs, new_instance(), "--loss", "0.2", "--seed", "1", scenario="example2", duration="25",
                         realtime=True)
    assert plant["link"]["dropped"] > 0.15 * plant["link"]["sent"]
    assert plant["radius_violation_m"] <= 0.02
    assert track["converged_s"] is not None and track["converged_s"] <= 23.0


def test_sitl_killed_in_real_time_autopilot_flies_the_plan_then_zero(procs, new_instance):
    vid = str(new_instance())
    import os
    import threading

    from rhcflight.autopilot.telemetry import decode
    from rhcflight.ground.station import GroundStation

    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", vid)
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "60", "--instance", vid)
    gs = GroundStation(vehicles=[vid])
    samples, lock = [], threading.Lock()
    sub = gs.subscribe(vid, lambda _v, p: (lock.acquire(), samples.append(decode(p)), lock.release()))
    try:
        wait_until(lambda: len(samples) >= 100, 20, "100 samples")
        os.kill(sitl.pid, signal.SIGKILL)
        sitl.wait(timeout=10)
        ap.wait_for("link lost: plan used up, commanding zero", timeout=20)  # 5 ticks, the 3 s plan, then zero
        # the zero-force sample is published right after the event
        wait_until(lambda: samples[-1]["forces_n"] == [0.0, 0.0], 5, "the zero-force sample")
        with lock:
            tail = list(samples[-40:])
        assert tail[-1]["mode"] == "open_loop" and tail[-1]["forces_n"] == [0.0, 0.0]
        assert any(s["mode"] == "open_loop" and s["forces_n"] != [0.0, 0.0] for s in samples)  # the plan first
    finally:
        sub.undeclare()
        gs.close()
    ap.send_signal(signal.SIGTERM)
    rc, out, err = procs.finish(ap)
    assert rc == 0
    assert "failsafe: no state for 5 ticks: open loop" in err
    assert "link lost: plan used up, commanding zero" in err


def test_recorder_killed_and_restarted_mid_flight(procs, tmp_path, new_instance):
    vid = str(new_instance())
    import os
    import subprocess
    import time

    from rhcflight.ground.playback import entity_rows

    from ..conftest import BIN, last_json

    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", vid, "--json")
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "14", "--instance", vid,
                       "--json")
    first = procs.start("rhc-ground", "record", "--out", str(tmp_path / "a.rrd"), "--vehicle", vid)
    first.wait_for(f"vehicle {vid} seen", timeout=30)  # its subscription is at the vehicle
    time.sleep(2.0)  # the condition: ~100 samples recorded, flushed every 0.2 s
    os.kill(first.pid, signal.SIGKILL)
    first.wait(timeout=10)
    # what the killed recorder had flushed (every 0.2 s) is in its streamed file; repair finishes it
    assert not (tmp_path / "a.rrd").exists()
    rp = subprocess.run([str(BIN / "rhc-ground"), "repair", str(tmp_path / "a.rrd.part")], capture_output=True,
                        text=True, timeout=120)
    assert rp.returncode == 0, rp.stderr
    assert entity_rows(tmp_path / "a.rrd")[f"/data/{vid}/X"] > 50  # ~2 s at 50 Hz, less the last flush
    second = procs.start("rhc-ground", "record", "--out", str(tmp_path / "b.rrd"), "--vehicle", vid)
    second.wait_for(f"vehicle {vid} seen", timeout=30)
    time.sleep(2.0)  # the condition: a recording of ~2 s
    second.send_signal(signal.SIGTERM)
    rc, out, err = procs.finish(second)
    assert rc == 0, err
    rows = last_json(out)["rows"][vid]
    assert rows > 50
    assert entity_rows(tmp_path / "b.rrd")[f"/data/{vid}/X"] == rows  # complete, nothing lost after SIGTERM
    for name in ("a.rrd", "b.rrd"):
        verify = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(tmp_path / name)], capture_output=True,
                                text=True, timeout=120, env={"CI": "1", "PATH": "/usr/bin:/bin"})
        assert verify.returncode == 0, (name, verify.stderr)
    assert not (tmp_path / "b.rrd.part").exists()
    plant, track = finish_pair(procs, ap, sitl)
    assert plant["failsafes"] == [] and plant["ticks"] == 700  # the flight never noticed


def test_solver_overrun_in_flight_is_counted_said_and_flown_by_the_fallback(procs, tmp_path, new_instance):
    vid = str(new_instance())
    import subprocess

    from ..conftest import BIN

    tlog = tmp_path / "f.tlog"
    # OSQP's timer (the structured solver's time is bounded by its iteration caps instead)
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--instance", vid, "--json", "--no-zenoh",
                     "--time-budget", "0.000001", "--qp-solver", "osqp", "--tlog", str(tlog))
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--instance", vid, "--duration", "3", "--json")
    rc, out, err = procs.finish(sitl)
    assert rc == 0, err
    ap.send_signal(signal.SIGTERM)  # SIGTERM: a clean stop, the .tlog closed and readable
    rc_a, out_a, err_a = procs.finish(ap)
    assert rc_a == 0
    from ..conftest import last_json

    track, plant = last_json(out_a), last_json(out)
    assert track["qp_failures"] == track["ticks"] == 150  # every tick over budget -> fallback
    assert "fallback: fallback_lqr (run time limit reached)" in err_a
    assert plant["force_violation_n"] == 0.0
    dump = subprocess.run([str(BIN / "mavlogdump.py"), "--types", "STATUSTEXT,ODOMETRY", str(tlog)],
                          capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0 and dump.stdout.count("ODOMETRY") >= 150
