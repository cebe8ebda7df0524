"""``make robustness``: the robustness table of ``docs/results.md``, measured now (not a test).

Example 2 for 40 s, each plant mismatch and sensor case alone, flown by the RHC and the LQR with
the offset-free estimator (``--estimator kf``, the default) and without (``none``). Columns are
the summary's (``r_min``, the radius violation, ``converged_s``, ``final_error``, ``cost``, all
of the state the controller flew against the target it tracked) and, from the true state,
``true |e|`` (final) and ``true rms`` (RMS of the error over the last 10 s). Every row is one
``rhc-sim`` flight; the command line is printed with it.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys

#: (label, rhc-sim options) of each row.
SENSOR = ("--pos-noise", "0.01", "--angle-noise", "0.02", "--vel-noise", "0.02", "--meas-rate", "60", "--latency", "0.03")
CASES = [
    ("nominal", ()),
    ("mass x0.8", ("--mass-scale", "0.8")),
    ("mass x1.2", ("--mass-scale", "1.2")),
    ("inertia x1.3", ("--inertia-scale", "1.3")),
    ("fan gains 0.9, 1.1", ("--fan-gain", "0.9,1.1")),
    ("force (0.3, -0.2) N", ("--disturbance-force", "0.3,-0.2")),
    ("torque 0.02 N m", ("--disturbance-torque", "0.02")),
    ("sensor (camera)", SENSOR),
    ("sensor + mass x1.2", SENSOR + ("--mass-scale", "1.2")),
]
FLIGHTS = [("rhc", "kf"), ("rhc", "none"), ("lqr", "kf"), ("lqr", "none")]


def _fly(job):
    from rhcflight.ground.harness import run_spec, true_tracking
    from rhcflight.ground.sim import build_parser
    from rhcflight.common.options import resolve_spec

    label, opts, controller, estimator = job
    argv = ["--scenario", "example2", "--duration", "40", "--controller", controller, "--estimator", estimator, *opts]
    spec = resolve_spec(build_parser().parse_args(argv))
    s, log, _ = run_spec(spec)
    tt = true_tracking(log)
    return {"case": label, "controller": controller, "estimator": estimator, "command": "rhc-sim " + " ".join(argv),
            "r_min": s["r_min"], "radius_violation_m": s["radius_violation_m"],
            "force_violation_n": s["force_violation_n"], "converged_s": s["converged_s"],
            "final_error": s["final_error"], "cost": s["cost"], "qp_failures": s["qp_failures"],
            "true_final_error": tt["final_error"], "true_rms_last_10s": tt["rms_error_last_10s"],
            "tick_p50_ms": s["compute_ms"]["p50"]}


def table(rows: list[dict]) -> str:
    out = ["| case | flight | r_min m | viol m | converged s | final |e| | cost | true |e| | true rms (last 10 s) | QP fails |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        conv = "never" if r["converged_s"] is None else f"{r['converged_s']:.2f}"
        out.append(f"| {r['case']} | {r['controller']} / {r['estimator']} | {r['r_min']:.3f} | "
                   f"{r['radius_violation_m']:.3f} | {conv} | {r['final_error']:.4f} | {r['cost']:.1f} | "
                   f"{r['true_final_error']:.4f} | {r['true_rms_last_10s']:.4f} | {r['qp_failures']} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    jobs = [(label, opts, c, e) for label, opts in CASES for c, e in FLIGHTS]
    with mp.get_context("spawn").Pool(os.cpu_count() or 1) as pool:
        rows = pool.map(_fly, jobs)
    print("Robustness, Example 2, 40 s  [command: make robustness; each row: its rhc-sim command in --json]")
    print(table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
