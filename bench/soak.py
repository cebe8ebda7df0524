"""``make soak``: a real-time flight of 10 minutes with a new circle every 30 s (not a test).

Launches rhc-autopilot and rhc-sitl in real time at 50 Hz and the recorder, sends a new circle
every 30 s of flight (cycling through feasible circles of both directions), and prints what held:
constraint violations, failsafes, QP fallbacks, deadline misses, compute p99, commands accepted,
telemetry rows recorded, and the autopilot's memory at the start and the end.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

from rhcflight.ground.launch import Launcher
from rhcflight.ground.station import GroundStation

CIRCLES = [{"rho": 1.5, "xi": 0.7}, {"rho": 2.0, "xi": -0.6}, {"rho": 1.2, "xi": 0.9}, {"rho": 2.0, "xi": 0.7}]


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--every", type=float, default=30.0)
    ap.add_argument("--instance", type=int, default=60)
    args = ap.parse_args(argv)
    vid = str(args.instance)
    out = os.path.join(tempfile.mkdtemp(prefix="rhc-soak-"), "soak.rrd")
    common = ["--scenario", "example2", "--realtime", "--instance", vid]
    with Launcher() as launch:
        ap = launch.start("rhc-autopilot", *common, "--json", name="autopilot")
        recorder = launch.start("rhc-ground", "record", "--out", out, "--vehicle", vid, name="recorder")
        recorder.wait_for("recording")
        ap.wait_for("autopilot up")
        rss0 = _rss_mb(ap.pid)
        sitl = launch.start("rhc-sitl", *common, "--duration", f"{args.duration:g}", "--json", name="sitl")
        gs = GroundStation(vehicles=[vid])
        accepted, k, t0 = 0, 0, time.monotonic()
        while sitl.poll() is None:
            if time.monotonic() - t0 >= (k + 1) * args.every and time.monotonic() - t0 < args.duration - 1:
                gs.command(vid, "circle", CIRCLES[k % len(CIRCLES)])
                accepted += 1
                k += 1
            time.sleep(0.1)
        rss1 = _rss_mb(ap.pid)
        gs.close()
        sitl.finish(timeout=60)
        ap.stop(timeout=60)
        recorder.stop(timeout=120)
        plant, track, rec = sitl.summary(), ap.summary(), recorder.summary()
    report = {
        "duration_s": args.duration, "ticks": plant["ticks"], "circles_accepted": accepted,
        "radius_violation_m": plant["radius_violation_m"], "force_violation_n": plant["force_violation_n"],
        "fan_failsafes": len(plant["failsafes"]), "qp_failures": track["qp_failures"],
        "deadline_misses": track["deadline_misses"], "compute_ms": track["compute_ms"],
        "jitter_ms": track.get("jitter_ms"), "recorded_rows": rec["rows"].get(vid), "autopilot_ticks": track["ticks"],
        "autopilot_rss_mb": [round(rss0, 1), round(rss1, 1)], "final_error": track["final_error"],
    }
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
