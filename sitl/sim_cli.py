"""``rhc-sim``: fly a scenario in one process (plant + controller, no IPC) and summarize it."""

from __future__ import annotations

import argparse
import json
import math
import sys

from autopilot.control import make_controller
from autopilot.scenario import BUILTIN_SCENARIOS, ControllerSettings, Scenario, builtin_scenario

from .closedloop import fly, summarize

__all__ = ["main", "build_parser"]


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


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rhc-sim", description=__doc__)
    ap.add_argument("--scenario", default="example2", help=f"{' | '.join(BUILTIN_SCENARIOS)} (default example2)")
    ap.add_argument("--controller", choices=("rhc", "lqr"), default="rhc")
    ap.add_argument("--model", choices=("ltv", "lti"), default="ltv", help="RHC prediction model")
    ap.add_argument("--rho", type=_finite_float, help="circle radius, m (default 2.0)")
    ap.add_argument("--xi", type=_finite_float, help="circle angular rate, rad/s (default 0.7)")
    ap.add_argument("--beta0", type=_finite_float, help="circle phase at t=0, rad (default 0)")
    ap.add_argument("--z0", type=_floats(6), help="initial polar state r,beta,theta,rdot,betadot,thetadot")
    ap.add_argument("--duration", type=_finite_float, help="flight length, s (default 30)")
    ap.add_argument("--tick", type=_finite_float, default=0.02, help="control period, s (default 0.02)")
    ap.add_argument("--horizon", type=_finite_float, default=3.0, help="RHC horizon T, s (default 3)")
    ap.add_argument("--dt-pred", type=_finite_float, default=0.1, help="RHC prediction step, s (default 0.1)")
    ap.add_argument("--mass-scale", type=_finite_float, default=1.0, help="true plant mass / nominal (default 1)")
    ap.add_argument("--json", action="store_true", help="print the flight summary as one JSON line")
    return ap


def _scenario(args, ap) -> Scenario:
    circle_kw = {k: getattr(args, k) for k in ("rho", "xi", "beta0") if getattr(args, k) is not None}
    sc = builtin_scenario(args.scenario, **circle_kw) if args.scenario in BUILTIN_SCENARIOS else None
    if sc is None:
        ap.error(f"--scenario {args.scenario!r}: unknown; use one of {sorted(BUILTIN_SCENARIOS)}")
    if args.z0 is not None:
        sc = Scenario(sc.name, sc.circle, args.z0, sc.duration_s)
    if args.duration is not None:
        sc = Scenario(sc.name, sc.circle, sc.z0, args.duration)
    return sc


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        scenario = _scenario(args, ap)
        settings = ControllerSettings(
            controller=args.controller, model=args.model, tick_s=args.tick,
            horizon_s=args.horizon, dt_pred_s=args.dt_pred,
        )
        if not (0.1 <= args.mass_scale <= 10.0):
            raise ValueError(f"--mass-scale {args.mass_scale} must lie in [0.1, 10]")
        true_params = scenario.params.scaled(mass=args.mass_scale)
        controller = make_controller(scenario.circle, settings)
    except ValueError as exc:
        ap.error(str(exc))
    log = fly(scenario, settings, plant_params=true_params, controller=controller)
    summary = summarize(log, scenario, settings, controller.Q, controller.R, true_params)
    if args.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:>20}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
