"""``rhc-optimum``: the whole-window optimum of a scenario (CasADi + IPOPT), flown open-loop.

Examples::

    rhc-optimum --scenario example2 --json            # the optimum's flight summary, one JSON line
    rhc-optimum --scenario example2 --starts 8        # more starts (the NLP is not convex)
    rhc-optimum --scenario my.toml --mass-scale 1.2   # the same scenario options as rhc-sim

It solves :mod:`rhcflight.autopilot.oracle`'s NLP over ``--window`` seconds (default: the flight plus 10 s,
so that the end of the flight is not optimized as if nothing came after it) with the true
vehicle, from several starts: 0 the RHC's own closed-loop forces, 1 the trim forces held, then
the RHC's forces plus seeded Gaussian noise. The best forces are flown open-loop on the true
plant (the same integrator as ``rhc-sim``) and that flight's summary is printed (the same schema
as ``rhc-sim``'s, ``controller = "optimum"``) with ``window_s``, ``starts``, ``best_start``, each
start's NLP objective and ``nlp_floor_min_m`` (the NLP's smallest node radius; the floor holds at
the nodes, ``radius_violation_m`` says how far the true plant dips between them).

Needs the optional extra: ``pip install -e '.[optimum]'``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from rhcflight.common.options import add_flight_options, finite_float, positive_int, resolve_spec
from rhcflight.common.scenario import ScenarioSpec

from .harness import run_spec
from .sim import plot_flight, print_summary, write_trace

__all__ = ["main", "build_parser", "optimum_flight"]

#: Noise on the forces of the perturbed starts, N.
START_NOISE_N = 0.5


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-optimum", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_options(ap)
    ap.add_argument("--window", type=finite_float, metavar="S",
                    help="length of the optimized window, s (default: the flight's duration + 10 s)")
    ap.add_argument("--starts", type=positive_int, default=4, help="NLP starts (default 4)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the perturbed starts (default 1)")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON line (last line)")
    ap.add_argument("--plot", metavar="DIR", help="write the paper's figures of the optimum's flight into DIR")
    ap.add_argument("--trace", metavar="FILE.csv", help="one row per tick, as rhc-sim --trace")
    return ap


def _start_forces(spec: ScenarioSpec, window_s: float, h: float, n_starts: int, seed: int) -> list[np.ndarray]:
    """The starts: the RHC's closed loop over the window, the trim, then the RHC's plus noise."""
    st = spec.settings
    rhc = dataclasses.replace(st, controller="rhc")
    long = dataclasses.replace(spec, scenario=dataclasses.replace(spec.scenario, duration_s=window_s), settings=rhc)
    _, log, _ = run_spec(long)
    per_step = int(round(h / st.tick_s))
    n = int(round(window_s / h))
    U_rhc = log.forces_applied[: n * per_step].reshape(n, per_step, 2).mean(axis=1)
    U_trim = np.tile(spec.scenario.circle.trim_forces, (n, 1))
    rng = np.random.default_rng(seed)
    starts = [U_rhc, U_trim]
    while len(starts) < n_starts:
        starts.append(U_rhc + rng.normal(0.0, START_NOISE_N, U_rhc.shape))
    return starts[:n_starts]


def optimum_flight(spec: ScenarioSpec, *, window_s: float | None = None, n_starts: int = 4, seed: int = 1):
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
    problem = OracleProblem(sc.circle, sc.z0, true_params, window_s, h, Q, R)
    sol = solve_window(problem, _start_forces(spec, window_s, h, n_starts, seed))
    controller = OpenLoopForces(sol.forces, h, Q, R, spec.scenario.circle)
    summary, log, _ = run_spec(spec, controller=controller)
    summary.update(controller="optimum", model=None, window_s=window_s, starts=n_starts, best_start=sol.best_start,
                   start_objectives=sol.objectives, nlp_objective=sol.objective,
                   nlp_floor_min_m=float(sol.states[1:, 0].min()))
    return summary, log


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        import casadi  # noqa: F401  (the optional extra)
    except ImportError:
        ap.error("CasADi is not installed: pip install -e '.[optimum]'")
    try:
        spec = resolve_spec(args)
        summary, log = optimum_flight(spec, window_s=args.window, n_starts=args.starts, seed=args.seed)
    except ValueError as exc:
        ap.error(str(exc))
    except RuntimeError as exc:
        print(f"rhc-optimum: {exc}", file=sys.stderr)
        return 1
    if args.plot:
        plot_flight(log, Path(args.plot), f"{spec.scenario.name}_optimum", f"{spec.scenario.name}: optimum")
    if args.trace:
        print(f"wrote {write_trace(log, Path(args.trace))}", file=sys.stderr)
    print_summary(summary, as_json=args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
