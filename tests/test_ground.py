"""The ground station over real Zenoh sessions (separate processes, loopback) and the demo."""

import json
import subprocess
import threading
import time

import pytest

from rhcflight.autopilot.telemetry import decode
from rhcflight.ground.playback import blueprint_entities, entity_rows, trace_from_recording
from rhcflight.ground.station import CommandRejected, GroundStation, NoReply

from .conftest import BIN, last_json, run_script, wait_until

INVALID = [
    (b'{"rho": 0.5, "xi": 0.7}', "rho=0.5 m is off the floor"),
    (b'{"rho": 2.0, "xi": 0.0}', "xi=0 rad/s"),
    (b'{"rho": 2.9, "xi": 0.7}', "trim force F_sr=6.025 N"),
    (b'{"rho": NaN, "xi": 0.7}', "NaN is not JSON"),
    (b'{"rho": "wide", "xi": 0.7}', "rho: Input should be a valid number"),
    (b'{"rho": 2.0, "xi": 0.7, "color": "red"}', "color: Extra inputs are not permitted"),
    (b'{"rho": 2.0, "xi"', "malformed JSON"),
    (b'', "empty payload"),
]


def test_circle_commands_over_zenoh(procs, new_instance):
    vid = str(new_instance())
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", vid)
    procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "40", "--instance", vid)
    gs = GroundStation(vehicles=[vid])
    samples, lock = [], threading.Lock()

    def on_sample(_v, payload):
        with lock:
            samples.append(decode(payload))

    sub = gs.subscribe(vid, on_sample)
    try:
        wait_until(lambda: len(samples) >= 20, 20, "telemetry")
        assert gs.alive() == [vid]
        ack = gs.command(vid, "circle", {"rho": 1.5, "xi": 0.7})
        assert ack["rho"] == 1.5 and len(ack["trim_forces_n"]) == 2
        te = ack["effective_from_s"]

        def flown_after():
            with lock:
                return samples[-1]["t_s"] > te + 0.1 and list(samples)

        seen = wait_until(flown_after, 10, "samples of the new circle")
        before = [s for s in seen if s["t_s"] < te - 1e-9]
        after = [s for s in seen if s["t_s"] >= te - 1e-9]
        assert before and after
        assert all(s["circle"]["rho"] == 2.0 for s in before)
        assert all(s["circle"]["rho"] == 1.5 for s in after)
        assert after[0]["t_s"] == pytest.approx(te)  # the very next tick
        # every invalid command: its reason, and the vehicle keeps flying the accepted circle
        for payload, reason in INVALID:
            with pytest.raises(CommandRejected) as exc:
                gs.command(vid, "circle", payload)
            assert reason in str(exc.value), (payload, str(exc.value))
        t_check = samples[-1]["t_s"]
        wait_until(lambda: samples[-1]["t_s"] > t_check + 0.1, 10, "flying on after the refused commands")
        with lock:
            last = samples[-1]
        assert last["circle"]["rho"] == 1.5 and last["armed"]
        assert last["link"]["received"] > 20 and set(last["link"]) >= {"malformed", "stale", "duplicate"}
        with pytest.raises(CommandRejected, match="controller: Input should be 'rhc' or 'lqr'"):
            gs.command(vid, "controller", {"controller": "pid"})
        # the command-line client, as another process
        p = run_script("rhc-ground", "circle", "--rho", "0.5", "--xi", "0.7", "--vehicle", vid, timeout=60)
        assert p.returncode == 1 and "off the floor" in p.stderr
        p = run_script("rhc-ground", "circle", "--rho", "1.8", "--xi", "0.6", "--vehicle", vid, timeout=60)
        assert p.returncode == 0 and json.loads(p.stdout)["rho"] == 1.8
        p = run_script("rhc-ground", "status", "--vehicles", vid, timeout=60)
        st = json.loads(p.stdout.strip().splitlines()[-1])
        assert p.returncode == 0 and st["alive"] and st["circle"]["rho"] == 1.8 and st["telemetry_age_s"] < 1.0
        assert ap.poll() is None  # nothing took the autopilot down
    finally:
        sub.undeclare()
        gs.close()


def test_telemetry_at_a_lower_rate(procs, new_instance):
    """``--telemetry-hz 10`` at the 50 Hz tick: every fifth tick's sample, by simulated time."""
    vid = str(new_instance())
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--duration", "6", "--instance", vid,
                     "--telemetry-hz", "10")
    ap.wait_for("autopilot up")
    gs = GroundStation(vehicles=[vid])
    times, lock = [], threading.Lock()
    sub = gs.subscribe(vid, lambda _v, p: (lock.acquire(), times.append(decode(p)["t_s"]), lock.release()))
    try:
        deadline = time.monotonic() + 20
        while vid not in gs.alive():  # our subscription is declared at the vehicle
            assert time.monotonic() < deadline
        time.sleep(0.3)  # the condition: our subscription reaches the vehicle's session (no event says so)
        sitl = procs.start("rhc-sitl", "--scenario", "example1", "--duration", "6", "--instance", vid)
        assert procs.finish(sitl)[0] == 0 and procs.finish(ap)[0] == 0
        wait_until(lambda: len(times) >= 60, 10, "the last samples")
    finally:
        sub.undeclare()
        gs.close()
    assert len(times) == 60
    assert times == pytest.approx([0.1 * k for k in range(60)], abs=1e-9)


def test_no_vehicle_means_no_answer():
    p = run_script("rhc-ground", "circle", "--rho", "2", "--xi", "0.7", "--vehicle", "42", "--timeout", "1",
                   timeout=60)
    assert p.returncode == 3 and "no vehicle '42' answered" in p.stderr


def test_demo_flies_records_and_plots(tmp_path, new_instance):
    vid = str(new_instance())
    out = tmp_path / "flight.rrd"
    p = run_script("rhc-ground", "demo", "--out", str(out), "--instance", vid, "--json", timeout=600)
    assert p.returncode == 0, p.stderr
    s = last_json(p.stdout)
    assert s["scenario"] == "example2" and s["ticks"] == 2500
    assert s["radius_violation_m"] <= 1e-3 and s["force_violation_n"] <= 1e-6
    assert s["commands"] == {"accepted": 1, "rejected": 1}
    assert any("rejected as it must be" in e for e in s["events"])
    # the recording: one telemetry row per tick flown, the blueprint, rerun's own check
    rows = entity_rows(out)
    for entity in (f"/data/{vid}/X", f"/series/{vid}/radius", f"/floor/{vid}/vehicle", f"/floor/{vid}/plan"):
        assert rows[entity] == s["ticks"], entity
    views = [e for e in blueprint_entities(out) if e.startswith("/view/")]
    assert len(views) >= 5
    verify = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(out)], capture_output=True, text=True,
                            timeout=120, env={"CI": "1", "PATH": "/usr/bin:/bin"})
    assert verify.returncode == 0, verify.stderr
    tr = trace_from_recording(out)
    assert len(tr.t) == s["ticks"] and abs(min((tr.X[:, 0] ** 2 + tr.X[:, 1] ** 2) ** 0.5) - s["r_min"]) < 1e-3
    p = run_script("rhc-ground", "plot", str(out), "--out", str(tmp_path / "figs"), timeout=120)
    assert p.returncode == 0, p.stderr
    for name in ("flight_state.png", "flight_floor.png"):
        assert (tmp_path / "figs" / name).stat().st_size > 20_000


def test_a_keepout_added_over_zenoh_in_flight_is_kept_from_the_next_plan(procs, new_instance):
    """Issue 26: a keep-out given at t = 10 s over Zenoh (cmd/fence), centred where Example 2's
    RHC flies at t = 12 s: acknowledged, planned around (the SITL, told of the disc as an
    obstacle from the start, records the clearance), the circle still reached; one across the
    circle refused with the reason; then cmd/mission over the same layer (a leg across the keep-out
    refused, one beside it held and reached)."""
    vid = str(new_instance())
    disc = [-1.3765, 1.6883, 0.1]
    ap = procs.start("rhc-autopilot", "--scenario", "example2", "--realtime", "--instance", vid, "--json")
    sitl = procs.start("rhc-sitl", "--scenario", "example2", "--realtime", "--duration", "20", "--instance", vid,
                       "--json", "--keepout=" + ",".join(map(str, disc)))
    gs = GroundStation(vehicles=[vid])

    def flown_s() -> float:  # the flight's time now (0 while the autopilot is not answering yet)
        try:
            return gs.command(vid, "status", timeout=1.0)["t_s"] or 0.0
        except NoReply:
            return 0.0

    try:
        wait_until(lambda: flown_s() >= 10.0, 30, "t = 10 s", every=0.1)
        with pytest.raises(CommandRejected, match=r"cmd/fence: rho=2 m: the circle runs .* into it"):
            gs.command(vid, "fence", {"keepouts": [[0.0, 2.0, 0.3]]})
        ack = gs.command(vid, "fence", {"keepouts": [disc]})
        assert ack["keepouts"] == [disc] and ack["inclusion"] is None
        assert gs.command(vid, "status")["t_s"] < 11.5  # before the vehicle got there
        # cmd/mission through the same layer: a leg across the new keep-out refused, one beside it flown
        with pytest.raises(CommandRejected, match=r"cmd/mission: legs.0: rho=2.2 m: the circle runs .* \(keepout 0"):
            gs.command(vid, "mission", {"legs": [{"rho": 2.2, "xi": 0.6}]})
        ack = gs.command(vid, "mission", {"legs": [{"rho": 2.0, "turns": 20}]})
        assert [(g["item"], g["rho"], g["xi"]) for g in ack["legs"]] == [(1, 2.0, 0.7)]
        assert gs.command(vid, "status")["mission"] == {"state": "active", "item": 1, "items": 2, "reached": []}
    finally:
        gs.close()
    rc, out, err = procs.finish(sitl)
    assert rc == 0, err
    s = last_json(out)
    assert s["fence_violation_m"] <= 1e-3 and s["fence_clearance_m"][0] >= -1e-3, s["fence_clearance_m"]
    assert s["radius_violation_m"] <= 1e-3
    ap.send_signal(15)
    rc, out, err = procs.finish(ap)
    assert rc == 0, err
    a = last_json(out)
    assert a["converged_s"] is not None and a["converged_s"] <= 20.0
    assert [g["item"] for g in a["legs"]] == [1] and a["legs"][0]["reached_s"] is not None
