"""``make robustness``: the robustness table of ``docs/results.md``, measured now (not a test).

Example 2 for 40 s, each plant mismatch and sensor case alone, flown by the RHC and the LQR with
the offset-free estimator (``--estimator kf``, the default) and without (``none``). Columns are
the summary's (``r_min``, the radius violation, ``converged_s``, ``final_error`` and ``cost`` of
the TRUE state against the commanded circle; ``target cost``, what the controller flew against
the target it tracked), with ``--optimum`` the clairvoyant whole-window optimum of the true
plant (``rhc-optimum``, same cost) and the ratio, and ``true |e| vs target`` (final) and ``true
rms`` (RMS over the last 10 s) of the true state against the target. Every row is one ``rhc-sim``
flight; the command line is printed with it.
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
#: (controller, estimator, the flight's label, its extra options): ``kf`` is the default filter (the
#: fans' gains as its states, autopilot/fan_kf.py), ``kf fit`` the additive filter of before
#: (``--kf-fan-model fit``: its gains read off the disturbance).
FLIGHTS = [("rhc", "kf", "kf", ()), ("rhc", "kf", "kf fit", ("--kf-fan-model", "fit")), ("rhc", "none", "none", ()),
           ("lqr", "kf", "kf", ()), ("lqr", "kf", "kf fit", ("--kf-fan-model", "fit")), ("lqr", "none", "none", ())]


def _fly(job):
    from rhcflight.ground.harness import run_spec, true_tracking
    from rhcflight.ground.sim import build_parser
    from rhcflight.common.options import resolve_spec

    label, opts, (controller, estimator, flight, extra), with_optimum = job
    argv = ["--scenario", "example2", "--duration", "40", "--controller", controller, "--estimator", estimator,
            *extra, *opts]
    spec = resolve_spec(build_parser().parse_args(argv))
    s, log, _ = run_spec(spec)
    tt = true_tracking(log)
    optimum = None
    if with_optimum and (controller, flight) == ("rhc", "kf"):
        from rhcflight.ground.optimum import optimum_flight

        optimum = optimum_flight(spec)[0]["cost"]  # the clairvoyant optimum: the oracle knows the true plant
    return {"case": label, "controller": controller, "estimator": flight, "command": "rhc-sim " + " ".join(argv),
            "target_cost": s.get("target_cost"), "optimum": optimum,
            "r_min": s["r_min"], "radius_violation_m": s["radius_violation_m"],
            "force_violation_n": s["force_violation_n"], "converged_s": s["converged_s"],
            "final_error": s["final_error"], "cost": s["cost"], "qp_failures": s["qp_failures"],
            "true_final_error": tt["final_error"], "true_rms_last_10s": tt["rms_error_last_10s"],
            "tick_p50_ms": s["compute_ms"]["p50"]}


def table(rows: list[dict]) -> str:
    out = ["| case | flight | r_min m | viol m | converged s | final |e| | cost | target cost | optimum | ratio "
           "| true |e| vs target | true rms (last 10 s) | QP fails |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        conv = "never" if r["converged_s"] is None else f"{r['converged_s']:.2f}"
        tc = "" if r["target_cost"] is None else f"{r['target_cost']:.1f}"
        opt, ratio = ("", "") if r["optimum"] is None else (f"{r['optimum']:.2f}", f"{r['cost'] / r['optimum']:.3f}")
        out.append(f"| {r['case']} | {r['controller']} / {r['estimator']} | {r['r_min']:.3f} | "
                   f"{r['radius_violation_m']:.3f} | {conv} | {r['final_error']:.4f} | {r['cost']:.2f} | {tc} | "
                   f"{opt} | {ratio} | {r['true_final_error']:.4f} | {r['true_rms_last_10s']:.4f} | {r['qp_failures']} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    ap.add_argument("--optimum", action="store_true",
                    help="the rhc / kf rows also against the clairvoyant whole-window optimum (rhc-optimum on the "
                         "true plant, ~40 s a row)")
    args = ap.parse_args(argv)
    jobs = [(label, opts, flight, args.optimum) for label, opts in CASES for flight in FLIGHTS]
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
