"""``rhc-optimum``: the whole-window optimum of a scenario (CasADi + IPOPT), flown open-loop.

Examples::

    rhc-optimum --scenario example2 --json            # the optimum's flight summary, one JSON line
    rhc-optimum --scenario example2 --starts 8        # more starts (the NLP is not convex)
    rhc-optimum --scenario my.toml --mass-scale 1.2   # the same scenario options as rhc-sim
    rhc-optimum --sweep 40 --seed 7                   # RHC/optimum over 40 random flights, all cores

It solves :mod:`rhcflight.autopilot.oracle`'s NLP over ``--window`` seconds (default: the flight plus 10 s,
so that the end of the flight is not optimized as if nothing came after it) with the true
vehicle (mass, inertia, friction, fan gains, the external force and torque: the oracle is
clairvoyant), from several starts: 0 the RHC's own closed-loop forces, 1 the LQR law's, 2 the
trim forces held, 3-11 state guesses that close the initial error in 5 s with its angles a full
turn off in each combination of beta and theta (each way round the obstacle, each way of turning
the heading), 12 the RHC's without scouting (``--scout off``), then the RHC's forces plus seeded
Gaussian noise. The best forces are flown open-loop on the true plant (the
same integrator as ``rhc-sim``) and that flight's summary is printed (the same schema as
``rhc-sim``'s, ``controller = "optimum"``) with ``window_s``, ``starts``, ``best_start``, each
start's NLP objective, ``starts_converged`` and ``starts_reached_best`` (how many came within
1e-5 of the best: one alone says the best basin was hard to find), and ``nlp_floor_min_m`` (the
NLP's smallest node radius; the floor holds at the nodes, ``radius_violation_m`` says how far the
true plant dips between them). The sensor options change only the RHC's start flight (an
open-loop flight measures nothing).

Needs the optional extra: ``pip install -e '.[optimum]'``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from rhcflight.common.options import add_flight_options, finite_float, positive_int, resolve_spec
from rhcflight.common.scenario import ScenarioSpec

from .harness import run_spec
from .sim import plot_flight, print_summary, write_trace
from .sweep import DRAWS

__all__ = ["main", "build_parser", "optimum_flight"]

#: Noise on the forces of the perturbed starts, N.
START_NOISE_N = 0.5
#: The RHC's flight, the LQR's, the trim, the 9 turn starts and the RHC's without scouting.
DEFAULT_STARTS = 13


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-optimum", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_options(ap)
    ap.add_argument("--window", type=finite_float, metavar="S",
                    help="length of the optimized window, s (default: the flight's duration + 10 s)")
    ap.add_argument("--starts", type=positive_int, default=DEFAULT_STARTS,
                    help=f"NLP starts: the RHC's flight, the LQR's, the trim, 9 turn starts, the RHC's without "
                         f"scouting, then the RHC's plus noise; the first N (default {DEFAULT_STARTS})")
    ap.add_argument("--seed", type=int, default=1, help="seed of the perturbed starts (default 1)")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON line (last line)")
    ap.add_argument("--sweep", type=positive_int, metavar="N",
                    help="N random flights instead (ground/optimum_sweep.py): RHC/optimum and LQR/optimum per flight")
    ap.add_argument("--draw", choices=DRAWS, default="wide",
                    help="sweep: wide (default: a random circle each, start anywhere with any heading and velocity) "
                         "or starts (rhc-sim --sweep's default draw)")
    ap.add_argument("--jobs", type=positive_int, help="sweep worker processes (default: all cores)")
    ap.add_argument("--cluster", metavar="ADDRESS",
                    help="sweep on a Dask cluster: a scheduler's tcp://HOST:PORT, or local; docs/scaling.md")
    ap.add_argument("--plot", metavar="DIR", help="write the paper's figures of the optimum's flight (with --sweep: "
                                                  "the ratios' distribution) into DIR")
    ap.add_argument("--trace", metavar="FILE.csv", help="one row per tick, as rhc-sim --trace")
    return ap


def _closed_loop_forces(spec: ScenarioSpec, settings, window_s: float, h: float) -> np.ndarray:
    """The forces a closed loop of ``settings`` applies over the window, averaged over each step ``h``."""
    long = dataclasses.replace(spec, scenario=dataclasses.replace(spec.scenario, duration_s=window_s),
                               settings=settings)
    _, log, _ = run_spec(long)
    per_step = int(round(h / settings.tick_s))
    n = int(round(window_s / h))
    return log.forces_applied[: n * per_step].reshape(n, per_step, 2).mean(axis=1)


def _start_forces(spec: ScenarioSpec, problem, n_starts: int, seed: int) -> list:
    """The starts (module docstring), the first ``n_starts`` of them: the RHC's closed loop over
    the window, the LQR law's, the trim, the 9 turn starts
    (:func:`~rhcflight.autopilot.oracle.turn_starts`: state guesses with the angle errors a turn
    off each way), the RHC's without scouting (a local method of its own), then the RHC's plus
    noise. Built only as far as ``n_starts`` needs."""
    from rhcflight.autopilot.oracle import turn_starts

    st, window_s, h = spec.settings, problem.window_s, problem.h
    rhc = dataclasses.replace(st, controller="rhc")
    makers = [lambda: [_closed_loop_forces(spec, rhc, window_s, h)],
              lambda: [_closed_loop_forces(spec, dataclasses.replace(st, controller="lqr"), window_s, h)],
              lambda: [np.tile(spec.scenario.circle.trim_forces, (problem.n, 1))],
              lambda: turn_starts(problem),
              lambda: [_closed_loop_forces(spec, dataclasses.replace(
                  rhc, tuning=dataclasses.replace(rhc.tuning, scout="off")), window_s, h)]]
    starts: list = []
    for make in makers:
        if len(starts) >= n_starts:
            break
        starts += make()
    rng = np.random.default_rng(seed)
    while len(starts) < n_starts:
        starts.append(starts[0] + rng.normal(0.0, START_NOISE_N, starts[0].shape))
    return starts[:n_starts]


def optimum_flight(spec: ScenarioSpec, *, window_s: float | None = None, n_starts: int = DEFAULT_STARTS,
                   seed: int = 1):
    """Solve the window, fly the optimal forces open-loop on the true plant: ``(summary, log)``.

    Raises
    ------
    ValueError
        For a window that is shorter than the flight or not a whole number of steps.
    RuntimeError
        When IPOPT finds no solution from any start.
    """
    from rhcflight.autopilot.control import design_cost
    from rhcflight.autopilot.oracle import OpenLoopForces, OracleProblem, solve_window

    sc, st = spec.scenario, spec.settings
    h = st.dt_pred_s
    window_s = sc.duration_s + 10.0 if window_s is None else window_s
    if window_s < sc.duration_s:
        raise ValueError(f"--window {window_s} s must be at least the flight's duration {sc.duration_s} s")
    per_step = h / st.tick_s
    if abs(per_step - round(per_step)) > 1e-9:
        raise ValueError(f"--dt-pred {h} s (the NLP's step) must be a whole number of ticks of {st.tick_s} s")
    Q, R = design_cost(st, sc.circle)
    true_params = spec.plant.true_params(sc.params)
    pl = spec.plant  # the true plant, every option of it: the oracle is clairvoyant
    problem = OracleProblem(sc.circle, sc.z0, true_params, window_s, h, Q, R, fan_gain=pl.fan_gain,
                            force=pl.disturbance_force_n, torque=pl.disturbance_torque_nm,
                            keepouts=st.keepouts, inclusion=st.inclusion)
    sol = solve_window(problem, _start_forces(spec, problem, n_starts, seed))
    controller = OpenLoopForces(sol.forces, h, Q, R, spec.scenario.circle)
    summary, log, _ = run_spec(spec, controller=controller)
    summary.update(controller="optimum", model=None, window_s=window_s, starts=n_starts, best_start=sol.best_start,
                   start_objectives=sol.objectives, starts_converged=sol.converged,
                   starts_reached_best=sol.reached_best, nlp_objective=sol.objective,
                   nlp_floor_min_m=float(sol.states[1:, 0].min()))
    return summary, log


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        import casadi  # noqa: F401  (the optional extra)
    except ImportError:
        ap.error("CasADi is not installed: pip install -e '.[optimum]'")
    if args.sweep is not None:
        return _sweep(ap, args)
    if args.cluster is not None:
        ap.error("--cluster is a sweep option: give --sweep N too")
    try:
        spec = resolve_spec(args)
        summary, log = optimum_flight(spec, window_s=args.window, n_starts=args.starts, seed=args.seed)
    except ValueError as exc:
        ap.error(str(exc))
    except RuntimeError as exc:
        print(f"rhc-optimum: {exc}", file=sys.stderr)
        return 1
    if args.plot:
        plot_flight(log, Path(args.plot), f"{spec.scenario.name}_optimum", f"{spec.scenario.name}: optimum",
                    spec.settings)
    if args.trace:
        print(f"wrote {write_trace(log, Path(args.trace))}", file=sys.stderr)
    print_summary(summary, as_json=args.json)
    return 0


def _sweep(ap, args) -> int:
    from .optimum_sweep import optimum_sweep_text, plot_ratios, run_optimum_sweep

    if args.trace:
        ap.error("--trace is one flight's: not with --sweep")
    try:
        spec = resolve_spec(args)
        from .cluster import check_cluster

        check_cluster(args.cluster, args.jobs)
        if args.window is not None and args.window < spec.scenario.duration_s:
            raise ValueError(f"--window {args.window} s must be at least the flight's duration "
                             f"{spec.scenario.duration_s} s")
    except ValueError as exc:
        ap.error(str(exc))
    report = run_optimum_sweep(spec, args.sweep, args.seed, optimum_flight, jobs=args.jobs, n_starts=args.starts,
                               window_s=args.window, draw=args.draw, progress=not args.json, cluster=args.cluster)
    if args.plot:
        Path(args.plot).mkdir(parents=True, exist_ok=True)
        print(f"wrote {plot_ratios(report, Path(args.plot) / 'optimum_sweep_ratio.png')}", file=sys.stderr)
    print(json.dumps(report) if args.json else optimum_sweep_text(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
