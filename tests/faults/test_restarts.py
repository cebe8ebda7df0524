"""Restarts: a real-time autopilot SIGKILLed every 5 s for 30 s and restarted at once.

The SITL switches the fans off 0.2 s after the last controls (its actuator failsafe) and on
again at the first controls of the restarted autopilot: each episode it reports is how long the
vehicle drifted with its fans off.
"""

import os
import signal
import time

from ..conftest import last_json

PERIOD_S = 5.0
FLIGHT_S = 30.0


def test_an_autopilot_killed_every_5_s_has_its_fans_back_at_once(procs, new_instance):
    i = str(new_instance())
    common = ("--scenario", "example1", "--realtime", "--instance", i)
    ap = procs.start("rhc-autopilot", *common)
    ap.wait_for("autopilot up", timeout=60)
    sitl = procs.start("rhc-sitl", *common, "--duration", f"{FLIGHT_S + 2 * PERIOD_S:g}", "--json")
    sitl.wait_for("real time starts", timeout=60)
    t0 = time.monotonic()
    kills = 0
    while time.monotonic() - t0 < FLIGHT_S:
        time.sleep(max(0.0, t0 + (kills + 1) * PERIOD_S - time.monotonic()))
        os.kill(ap.pid, signal.SIGKILL)  # and restarted at once, as a supervisor would
        ap.wait()
        kills += 1
        ap = procs.start("rhc-autopilot", *common)
    rc, out, err = procs.finish(sitl, timeout=120)
    assert rc == 0, err[-2000:]
    s = last_json(out)
    episodes = s["failsafes"]
    assert kills >= 5 and len(episodes) == kills, episodes  # every kill noticed (the fans cut), each once
    off = [round(e["until_s"] - e["t_s"], 3) for e in episodes]
    print(f"\nreliability[restart loop]: kills={kills} fans_off_s={off} r_min={s['r_min']} "
          f"violation_m={s['radius_violation_m']}")
    # fans back every time, well before the 3.1-4.6 s of a restart that waits for the old process:
    # a sanity bound (alone 0.46-0.88 s on 2026-12-24, up to 1.96 s with the machine loaded: start-up
    # is mostly importing numpy, scipy and OSQP); the numbers are printed (pytest -s)
    assert max(off) <= 2.5, off
    assert s["radius_violation_m"] <= 1e-3 and s["force_violation_n"] == 0.0, s  # the floor kept throughout
    # each new autopilot process said (its sequence restarts at 0: unseen only if the last one's was 255)
    assert s["peer_changes"] >= kills - 1
    ap.send_signal(signal.SIGTERM)
    assert procs.finish(ap)[0] == 0
