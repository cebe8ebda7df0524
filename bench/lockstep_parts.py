"""Where a lockstep tick's wall time goes: the autopilot's parts, timed inside the process.

A lockstep flight is a ping-pong: the SITL sends a state, the autopilot answers, then prepares the
next tick and publishes while the SITL integrates. Whichever of the two has more work a tick sets
the pace. This flies Example 2 with ``rhc-sitl`` as a process and the autopilot in a child process
whose :class:`~rhcflight.autopilot.app.AutopilotProcess` and
:class:`~rhcflight.autopilot.tick.ControllerTick` methods are wrapped in ``perf_counter`` timers
(~1 us each), and prints each part's mean per call, in wall time and in the control loop's CPU time
(``time.thread_time``), beside the flight's wall time per tick. When
``_admit`` (everything the autopilot does for one state) is close to the wall time per tick, the
autopilot is the bottleneck.

Run: ``python bench/lockstep_parts.py [--controller rhc|lqr] [--instance 46]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent

#: The child: the autopilot's main with its parts wrapped; the figures on stderr at exit as JSON.
_CHILD = r"""
import atexit, collections, json, sys, time
from rhcflight.autopilot import app, tick as tickmod
from rhcflight.common import transport
acc, cpu, cnt = collections.defaultdict(float), collections.defaultdict(float), collections.Counter()
def wrap(cls, name):
    f, label = getattr(cls, name), f"{cls.__name__}.{name}"
    def timed(*a, **k):
        t, c = time.perf_counter(), time.thread_time()
        try:
            return f(*a, **k)
        finally:
            acc[label] += time.perf_counter() - t
            cpu[label] += time.thread_time() - c
            cnt[label] += 1
    setattr(cls, name, timed)
for n in ("_admit", "_between_ticks", "_publish"):
    wrap(app.AutopilotProcess, n)
for n in ("receive", "prepare", "record"):
    wrap(tickmod.ControllerTick, n)
wrap(transport.Endpoint, "send_fields")
atexit.register(lambda: print("PARTS " + json.dumps({k: [cnt[k], acc[k], cpu[k]] for k in acc}), file=sys.stderr))
sys.argv = ["rhc-autopilot"] + sys.argv[1:]
sys.exit(app.main())
"""


def fly_lockstep(autopilot: list, sitl: list, *, env: dict | None = None, cwd: str | None = None) -> tuple[dict, str]:
    """One lockstep flight: the ``autopilot`` command started, the ``sitl`` command run once the
    autopilot says it is up (the line the launcher waits for); the SITL's summary (its last JSON
    line) and the autopilot's stderr. The autopilot must be given ``--duration`` (it ends after
    the flight, not 30 s of silence later); either process left over is killed."""
    ap = subprocess.Popen(autopilot, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, cwd=cwd)
    try:
        for line in ap.stderr:
            if "autopilot up" in line:
                break
        s = subprocess.run(sitl, capture_output=True, text=True, env=env, cwd=cwd, timeout=600)
        _, err = ap.communicate(timeout=60)
    finally:
        if ap.poll() is None:
            ap.kill()
            ap.wait(timeout=10)
    if s.returncode != 0:
        raise RuntimeError(f"rhc-sitl exited with {s.returncode}: {s.stderr[-500:]}")
    return json.loads(s.stdout.strip().splitlines()[-1]), err


def measure(controller: str = "rhc", instance: int = 46) -> dict:
    common = ["--scenario", "example2", "--instance", str(instance)]
    s, err = fly_lockstep([sys.executable, "-c", _CHILD, *common, "--controller", controller, "--duration", "30"],
                          [str(BIN / "rhc-sitl"), *common, "--json", "--peer-timeout", "10"])
    parts = json.loads(next(line for line in err.splitlines() if line.startswith("PARTS "))[6:])
    return {"controller": controller, "ticks": s["ticks"], "wall_us_per_tick": 1e6 * s["wall_s"] / s["ticks"],
            "speed": s["ticks"] * s["tick_s"] / s["wall_s"],
            "parts_us": {k: 1e6 * total / n for k, (n, total, _) in parts.items()},
            "parts_cpu_us": {k: 1e6 * c / n for k, (n, _, c) in parts.items()},
            "calls": {k: n for k, (n, _, _) in parts.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", choices=("rhc", "lqr"), default="rhc")
    ap.add_argument("--instance", type=int, default=46)
    args = ap.parse_args(argv)
    r = measure(args.controller, args.instance)
    print(f"lockstep {r['controller']}: {r['speed']:.1f}x real time, {r['wall_us_per_tick']:.0f} us of wall time a tick")
    for k, us in sorted(r["parts_us"].items(), key=lambda kv: -kv[1] * r["calls"][kv[0]]):
        print(f"  {k:34s} {r['calls'][k]:6d} calls {us:8.1f} us each, {r['parts_cpu_us'][k]:8.1f} us of CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
