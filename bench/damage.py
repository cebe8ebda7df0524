"""``make damage``: the damage-in-flight table of ``docs/results.md`` (issue 27), measured now.

Example 2 with a fault injected in flight by the SITL's own core (``rhc-sim``: a fan's gain
stepping down, a fan stuck, a camera dropout), each flown by the RHC and the LQR with the default
filter (``kf``: the fans' gains as its states, autopilot/fan_kf.py), with the additive filter of
the round before (``kf fit``: the gains read off its disturbance, ``--kf-fan-model fit``), that
filter without the fan watch (``kf fit, off``: the filter before issue 27) and with no filter.
Columns are the summary's: the final error is the true state's against the circle flown (the
degraded one, once degraded); ``fan fault`` when it was declared, the gains then and the rate of
the circle flown instead. Every row is one ``rhc-sim`` flight; its command is in ``--json``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys

#: (label, duration s, rhc-sim options) of each case; 3.7516 N is the port fan's trim on the circle.
CASES = [
    ("port gain 0.6 at 20 s", 60, ("--fan-fault", "20,1,0.6")),
    ("starboard gain 0.5 at 15 s", 60, ("--fan-fault", "15,0.5,1")),
    ("port stuck at 3.7516 N at 20 s", 60, ("--fan-stuck", "20,1,3.7516")),
    ("port stuck at 3.7516 N at 20 s + force (0.3, -0.2) N", 60,
     ("--fan-stuck", "20,1,3.7516", "--disturbance-force", "0.3,-0.2")),
    ("camera dropout 10-10.5 s", 40, ("--sensor-dropout", "10,10.5")),
    ("nominal", 40, ()),
]
#: (controller, label, options) of each flight.
FLIGHTS = [
    ("rhc", "kf", ()),
    ("rhc", "kf fit", ("--kf-fan-model", "fit")),
    ("rhc", "kf fit, off", ("--kf-fan-model", "fit", "--fan-faults", "off")),
    ("rhc", "none", ("--estimator", "none")),
    ("lqr", "kf", ()),
    ("lqr", "kf fit", ("--kf-fan-model", "fit")),
]


def _fly(job):
    from rhcflight.common.options import resolve_spec
    from rhcflight.ground.harness import run_spec
    from rhcflight.ground.sim import build_parser

    (label, duration, opts), (controller, flight, extra) = job
    argv = ["--scenario", "example2", "--duration", str(duration), "--controller", controller, *extra, *opts]
    s, _, _ = run_spec(resolve_spec(build_parser().parse_args(argv)))
    return {"case": label, "flight": f"{controller} + {flight}", "command": "rhc-sim " + " ".join(argv),
            "r_min": s["r_min"], "radius_violation_m": s["radius_violation_m"], "converged_s": s["converged_s"],
            "final_error": s["final_error"], "cost": s["cost"], "qp_failures": s["qp_failures"],
            "fan_fault": s.get("fan_fault")}


def _fault(f) -> str:
    if not f:
        return "-"
    deg = f["degraded"]
    then = f", xi -> {deg['xi']:.3f}" if deg else ""
    again = f" (again {f['updated_s']:.2f} s)" if f["updated_s"] > f["declared_s"] + 1e-9 else ""
    return f"declared {f['declared_s']:.2f} s{again}, gains ({f['gains'][0]:.2f}, {f['gains'][1]:.2f}){then}"


def table(rows: list[dict]) -> str:
    out = ["| case | flight | r_min m | floor violation m | converged s | final error | cost | QP fails | fan fault |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        conv = "never" if r["converged_s"] is None else f"{r['converged_s']:.2f}"
        out.append(f"| {r['case']} | {r['flight']} | {r['r_min']:.3f} | {r['radius_violation_m']:.4f} | {conv} | "
                   f"{r['final_error']:.4f} | {r['cost']:.2f} | {r['qp_failures']} | {_fault(r['fan_fault'])} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    jobs = [(case, flight) for case in CASES for flight in FLIGHTS]
    with mp.get_context("spawn").Pool(os.cpu_count() or 1) as pool:
        rows = pool.map(_fly, jobs)
    print("Damage in flight, Example 2  [command: make damage; each row: its rhc-sim command in --json]")
    print(table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
