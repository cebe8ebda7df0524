"""``rhc-sim``: fly a scenario in one process (plant + controller, no IPC) and summarize it.

Examples::

    rhc-sim --scenario example2 --json                 # the RHC (LTV) on the paper's Example 2
    rhc-sim --scenario example2 --controller lqr       # the clipped LQR that cuts the obstacle
    rhc-sim --scenario my.toml --model lti --plot out/ # a scenario file, the paper's LTI model
    rhc-sim --sweep 200 --seed 1                       # random initial states, all cores
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

from autopilot.control import make_controller
from autopilot.scenario import (
    BUILTIN_SCENARIOS,
    PlantSettings,
    Scenario,
    ScenarioSpec,
    builtin_scenario,
    load_scenario_file,
)
from autopilot.reference import reference_circle
from sitl.closedloop import fly, summarize

__all__ = ["main", "build_parser", "resolve_spec", "run_spec"]


def _floats(n: int):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {n} comma-separated numbers") from None
        if len(values) != n:
            raise argparse.ArgumentTypeError(f"{text!r} has {len(values)} numbers; {n} are needed")
        if not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"{text!r} has a non-finite number")
        return values

    return parse


def _finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be >= 1")
    return v


def add_flight_options(ap: argparse.ArgumentParser) -> None:
    """The options every flight process shares (rhc-sim, rhc-sitl, rhc-autopilot)."""
    ap.add_argument("--scenario", default="example2",
                    help=f"{' | '.join(BUILTIN_SCENARIOS)} | FILE.toml (default example2)")
    ap.add_argument("--controller", choices=("rhc", "lqr"), help="default rhc")
    ap.add_argument("--model", choices=("ltv", "lti"), help="RHC prediction model (default ltv)")
    ap.add_argument("--rho", type=_finite_float, help="circle radius, m (default 2.0)")
    ap.add_argument("--xi", type=_finite_float, help="circle angular rate, rad/s (default 0.7)")
    ap.add_argument("--beta0", type=_finite_float, help="circle phase at t = 0, rad (default 0)")
    ap.add_argument("--z0", type=_floats(6), help="initial polar state r,beta,theta,rdot,betadot,thetadot")
    ap.add_argument("--duration", type=_finite_float, help="flight length, s (default 30)")
    ap.add_argument("--tick", type=_finite_float, help="control period, s (default 0.02)")
    ap.add_argument("--horizon", type=_finite_float, help="RHC horizon T, s (default 3)")
    ap.add_argument("--dt-pred", type=_finite_float, help="RHC prediction step, s (default 0.1)")
    ap.add_argument("--mass-scale", type=_finite_float, help="true plant mass / nominal (default 1)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-sim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flight_options(ap)
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON line (last line)")
    ap.add_argument("--plot", metavar="DIR", help="write the paper's figures for the run into DIR")
    ap.add_argument("--sweep", type=_positive_int, metavar="N", help="fly N random initial states instead")
    ap.add_argument("--seed", type=int, default=1, help="sweep seed (default 1)")
    ap.add_argument("--jobs", type=_positive_int, help="sweep worker processes (default: all cores)")
    return ap


def resolve_spec(args) -> ScenarioSpec:
    """The scenario (built-in or file) with every explicitly given option applied on top.

    Raises ValueError (naming the value and the rule) for anything the settings reject.
    """
    circle_kw = {k: getattr(args, k) for k in ("rho", "xi", "beta0") if getattr(args, k) is not None}
    if args.scenario in BUILTIN_SCENARIOS:
        spec = ScenarioSpec(builtin_scenario(args.scenario, **circle_kw))
    elif args.scenario.endswith(".toml"):
        spec = load_scenario_file(args.scenario)
        if circle_kw:
            c = spec.scenario.circle
            kw = {"rho": c.rho, "xi": c.xi, "beta0": c.beta0, **circle_kw}
            spec = dataclasses.replace(
                spec, scenario=dataclasses.replace(spec.scenario, circle=reference_circle(params=c.params, **kw)))
    else:
        raise ValueError(f"--scenario {args.scenario!r}: unknown; use {sorted(BUILTIN_SCENARIOS)} or a .toml file")
    sc = spec.scenario
    if args.z0 is not None or args.duration is not None:
        sc = Scenario(sc.name, sc.circle, args.z0 if args.z0 is not None else sc.z0,
                      args.duration if args.duration is not None else sc.duration_s)
    st = spec.settings
    overrides = {k: v for k, v in (("controller", args.controller), ("model", args.model), ("tick_s", args.tick),
                                   ("horizon_s", args.horizon), ("dt_pred_s", args.dt_pred)) if v is not None}
    if overrides:
        st = dataclasses.replace(st, **overrides)
    plant = spec.plant
    if args.mass_scale is not None:
        plant = dataclasses.replace(plant, mass_scale=args.mass_scale)
    return ScenarioSpec(sc, st, plant)


def run_spec(spec: ScenarioSpec, *, keep_plans: bool = False, controller=None):
    """Fly a spec in one process; return ``(summary, log, controller)``."""
    ctrl = controller or make_controller(spec.scenario.circle, spec.settings)
    true_params = spec.plant.true_params(spec.scenario.params)
    log = fly(spec.scenario, spec.settings, plant_params=true_params, dt_int=spec.plant.dt_int_s,
              keep_plans=keep_plans, controller=ctrl)
    return summarize(log, spec.scenario, spec.settings, ctrl.Q, ctrl.R, true_params), log, ctrl


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        spec = resolve_spec(args)
        if args.sweep is not None:
            from .sweep import run_sweep, sweep_report_text

            if args.duration is None and not args.scenario.endswith(".toml"):
                spec = dataclasses.replace(spec, scenario=dataclasses.replace(spec.scenario, duration_s=40.0))
        else:
            controller = make_controller(spec.scenario.circle, spec.settings)
    except ValueError as exc:
        ap.error(str(exc))
    if args.sweep is not None:
        report = run_sweep(spec, args.sweep, args.seed, jobs=args.jobs, progress=not args.json)
        print(json.dumps(report) if args.json else sweep_report_text(report))
        return 0
    summary, log, _ = run_spec(spec, controller=controller)
    if args.plot:
        from .figures import FlightTrace, write_figures

        title = f"{spec.scenario.name}: {spec.settings.controller}" + (
            f" ({spec.settings.model})" if spec.settings.controller == "rhc" else "")
        stem = f"{spec.scenario.name}_{spec.settings.controller}" + (
            f"_{spec.settings.model}" if spec.settings.controller == "rhc" else "")
        trace = FlightTrace.from_arrays(log.t, log.X, log.forces_applied, log.circles, title)
        for path in write_figures(trace, Path(args.plot), stem):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:>20}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
