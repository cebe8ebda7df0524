"""``rhc-sim``: fly a scenario in one process (plant + controller, no IPC) and summarize it.

Examples::

    rhc-sim --scenario example2 --json                 # the RHC (LTV) on the paper's Example 2
    rhc-sim --scenario example2 --controller lqr       # the clipped LQR that cuts the obstacle
    rhc-sim --scenario my.toml --model lti --plot out/ # a scenario file, the paper's LTI model
    rhc-sim --sweep 200 --seed 1                       # random initial states, all cores
    rhc-sim --sweep 200 --seed 1 --mismatch            # ... each with its own mismatched plant
    rhc-sim --sweep 100 --seed 5 --faults              # ... each with a fan fault in flight (issue 27)
    rhc-sim --mass-scale 1.2 --pos-noise 0.01 --latency 0.03   # a real vehicle and its camera
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from rhcflight.autopilot.factory import make_controller
from rhcflight.autopilot.compensator import load_compensator
from rhcflight.common.options import add_flight_options, limit_blas_threads, positive_int, resolve_spec

from .cluster import check_cluster
from rhcflight.common.scenario import PAPER_RHC

from .harness import run_spec
from .sweep import DRAWS

__all__ = ["main", "build_parser", "print_summary", "plot_flight", "write_trace", "TRACE_COLUMNS"]

#: Columns of ``--trace``: time (s), Cartesian pose (m, m, rad), polar r (m) and beta (rad, continuous),
#: the fan forces applied (N) and the tracking error norm |e| (the summary's, angles wrapped).
TRACE_COLUMNS = ("t", "x", "y", "theta", "r", "beta", "Fs", "Fp", "error")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-sim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_options(ap)
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON line (last line)")
    ap.add_argument("--plot", metavar="DIR", help="write the paper's figures for the run into DIR")
    ap.add_argument("--trace", metavar="FILE.csv",
                    help="write one row per tick: t, x, y, theta, r, beta, Fs, Fp, error (SI units, header row)")
    ap.add_argument("--sweep", type=positive_int, metavar="N", help="fly N random initial states instead")
    ap.add_argument("--seed", type=int,
                    help="seed: of the sweep (default 1), or of one flight's sensor noise and disturbances as "
                         "rhc-sitl's --seed (default 0)")
    ap.add_argument("--mismatch", action="store_true",
                    help="sweep: each flight draws its own plant (mass, inertia, fan gains, a constant force)")
    ap.add_argument("--faults", action="store_true",
                    help="sweep: each flight draws a fan fault (one fan's gain to [0.5, 1] at a time in [5, 25] s)")
    ap.add_argument("--jobs", type=positive_int, help="sweep worker processes (default: all cores)")
    ap.add_argument("--cluster", metavar="ADDRESS",
                    help="sweep on a Dask cluster: a scheduler's tcp://HOST:PORT, or local (a LocalCluster of "
                         "--jobs processes); docs/scaling.md")
    ap.add_argument("--per-flight", metavar="FILE.jsonl",
                    help="sweep: every flight's index, start and summary, one JSON line each as it lands")
    ap.add_argument("--fences", type=positive_int, metavar="K",
                    help="sweep: 1 to K random keep-outs per flight that leave its circle feasible (beside --keepout's)")
    ap.add_argument("--draw", choices=DRAWS, default="starts",
                    help="sweep: starts (random starts, zero velocity, the scenario's circle; default) or wide (a "
                         "random circle each, xi of either sign, a start anywhere with any heading and velocity; "
                         "rhc-optimum --sweep's draw)")
    return ap


def print_summary(summary: dict, *, as_json: bool) -> None:
    """The flight summary on stdout: one JSON line (the last), or one aligned field a line."""
    if as_json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:>20}: {v}")


def plot_flight(log, out: Path, stem: str, title: str, settings=None) -> None:
    """The paper's figures of a one-process flight (state and floor views, with the ``settings``'
    fences) into ``out``."""
    from .figures import FlightTrace, write_figures

    fences = {} if settings is None else {"keepouts": settings.keepouts, "inclusion": settings.inclusion}
    trace = FlightTrace.from_arrays(log.t, log.X, log.forces_applied, log.circles, title, **fences)
    for path in write_figures(trace, out, stem):
        print(f"wrote {path}", file=sys.stderr)
    if log.bias is not None:  # the estimator against the truth, which only one process knows
        import numpy as np

        from rhcflight.autopilot.telemetry import bias_forces

        from .figures import estimation_figure

        p = log.circles[0].params
        D = np.array([bias_forces(b, z[0], p) for b, z in zip(log.bias, log.Z)])
        path = estimation_figure(log.t, log.Z_true, log.Z, log.Z_meas, D, out / f"{stem}_estimation.png",
                                 f"{title}: estimator")
        print(f"wrote {path}", file=sys.stderr)


def write_trace(log, path: Path) -> Path:
    """One CSV row per tick of ``log`` (:data:`TRACE_COLUMNS`), for pandas and spreadsheets."""
    import numpy as np

    from rhcflight.common.summary import tracking_errors

    err = np.linalg.norm(tracking_errors(log.Z, log.circles, log.t)[0], axis=1)  # the summary's |e|
    rows = np.column_stack([log.t, log.X[:, 0], log.X[:, 1], log.X[:, 2], log.Z[:, 0], log.Z[:, 1],
                            log.forces_applied, err])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, delimiter=",", header=",".join(TRACE_COLUMNS), comments="", fmt="%.10g")
    return path


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    limit_blas_threads()
    try:
        spec = resolve_spec(args)
        if args.mismatch and args.sweep is None:
            raise ValueError("--mismatch is a sweep option: give --sweep N too")
        if args.faults and args.sweep is None:
            raise ValueError("--faults is a sweep option: give --sweep N too (one flight: --fan-fault T,GS,GP)")
        if args.fences is not None and args.sweep is None:
            raise ValueError("--fences is a sweep option: give --sweep N too (one flight: --keepout X,Y,R)")
        if (args.cluster is not None or args.per_flight is not None) and args.sweep is None:
            raise ValueError(f"{'--cluster' if args.cluster is not None else '--per-flight'} is a sweep option: "
                             "give --sweep N too")
        check_cluster(args.cluster, args.jobs)
        compensator = spec.settings.compensator  # --compensator, or the scenario file's
        if compensator is not None and args.sweep is not None:
            raise ValueError("--compensator flies one flight: --sweep does not take it")
        if args.sweep is not None:
            from .sweep import run_sweep, sweep_report_text

            if args.duration is None and not args.scenario.endswith(".toml"):
                spec = dataclasses.replace(spec, scenario=dataclasses.replace(spec.scenario, duration_s=40.0))
        elif compensator is not None:  # resolve_spec made it the RHC with no filter
            controller = make_controller(spec.scenario.circle, spec.settings, load_compensator(compensator))
        else:
            controller = make_controller(spec.scenario.circle, spec.settings)
    except ValueError as exc:  # CompensatorError included: the condition it fails named
        ap.error(str(exc))
    if args.sweep is not None:
        report = run_sweep(spec, args.sweep, 1 if args.seed is None else args.seed, jobs=args.jobs,
                           progress=not args.json, mismatch=args.mismatch, draw=args.draw, fences=args.fences or 0,
                           faults=args.faults, cluster=args.cluster,
                           per_flight=None if args.per_flight is None else Path(args.per_flight))
        print(json.dumps(report) if args.json else sweep_report_text(report))
        return 0
    summary, log, _ = run_spec(spec, controller=controller, seed=0 if args.seed is None else args.seed)
    if compensator is not None:  # what specified the flight (the summary's controller part)
        summary["compensator"] = controller.summary_part()
    if args.trace:
        path = write_trace(log, Path(args.trace))
        print(f"wrote {path}", file=sys.stderr)
    if args.plot:
        st = spec.settings
        rhc = st.controller == "rhc"
        paper = rhc and (st.angle_cost, st.update_s, st.force_continuity) == (
            PAPER_RHC["angle_cost"], PAPER_RHC["update_s"], PAPER_RHC["force_continuity"])
        label = st.controller + (f"_{st.model}" if rhc else "") + ("_paper" if paper else "")
        title = f"{spec.scenario.name}: {st.controller}" + (f" ({st.model}{', paper' if paper else ''})" if rhc else "")
        plot_flight(log, Path(args.plot), f"{spec.scenario.name}_{label}", title, spec.settings)
    print_summary(summary, as_json=args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
