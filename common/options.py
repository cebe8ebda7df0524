"""The command-line options every flight process shares (``rhc-sim``, ``rhc-sitl``, ``rhc-autopilot``).

One place parses them, so a scenario means the same thing to every process: a built-in example or
a TOML file, with the explicitly given options layered on top.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

from .defaults import DEFAULT_SPIN_S
from .reference import reference_circle
from .scenario import (BUILTIN_SCENARIOS, PAPER_RHC, Scenario, ScenarioSpec, builtin_scenario, check_flight,
                       kf_for_sensor)

__all__ = ["FLIGHT_OPTIONS", "add_flight_options", "add_process_options", "check_process_options", "peak_rss_mb", "resolve_spec", "finite_float",
           "positive_int", "floats"]


def floats(n: int):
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


def finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return v


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be >= 1")
    return v


#: Which processes use which flight option. A process refuses an option it does not use,
#: naming the one that takes it (``rhc-sitl --controller lqr`` would otherwise be ignored).
#: Scenario files are not split: each process reads its own sections of the same file.
_CONTROL = ("rhc-sim", "rhc-autopilot", "rhc-optimum")
_PLANT = ("rhc-sim", "rhc-sitl", "rhc-optimum")
_BOTH = ("rhc-sim", "rhc-sitl", "rhc-autopilot", "rhc-optimum")
FLIGHT_OPTIONS = {
    # the scenario and the circle: the SITL needs them too (the examples' z0 follows the circle)
    "--scenario": _BOTH, "--rho": _BOTH, "--xi": _BOTH, "--beta0": _BOTH, "--z0": _BOTH,
    "--duration": _BOTH, "--tick": _BOTH,
    "--controller": _CONTROL, "--model": _CONTROL, "--horizon": _CONTROL, "--dt-pred": _CONTROL,
    "--angle-cost": _CONTROL, "--update": _CONTROL, "--force-continuity": _CONTROL, "--paper": _CONTROL,
    "--mass-scale": _PLANT, "--inertia-scale": _PLANT, "--fan-gain": _PLANT, "--disturbance-force": _PLANT,
    "--disturbance-torque": _PLANT, "--meas-rate": _PLANT,
    # the sensor's noise and latency: the SITL simulates them, the autopilot's filter assumes them
    "--pos-noise": _BOTH, "--angle-noise": _BOTH, "--vel-noise": _BOTH, "--latency": _BOTH,
    "--estimator": _CONTROL,
}


class _NotHere(argparse.Action):
    """An option of another process: a clear error (exit 2) naming the processes that take it."""

    def __call__(self, parser, namespace, values, option_string=None):
        takers = [p for p in FLIGHT_OPTIONS[self.option_strings[0]] if p != "rhc-optimum"]
        parser.error(f"{option_string} is an option of {' and '.join(takers)}, not of {parser.prog}")


def add_flight_options(ap: argparse.ArgumentParser) -> None:
    """The flight options of ``ap.prog`` (rhc-sim, rhc-sitl, rhc-autopilot, rhc-optimum).

    Every process knows every flight option, so that one it does not use is refused by name
    (:data:`FLIGHT_OPTIONS`) instead of being silently ignored.
    """
    def add(flag, **kw):
        if ap.prog in FLIGHT_OPTIONS[flag]:
            ap.add_argument(flag, **kw)
        else:
            nargs = 0 if kw.get("action") == "store_true" else None
            ap.add_argument(flag, action=_NotHere, nargs=nargs, default=None, help=argparse.SUPPRESS)

    add("--scenario", default="example2", help=f"{' | '.join(BUILTIN_SCENARIOS)} | FILE.toml (default example2)")
    add("--controller", choices=("rhc", "lqr"), help="default rhc")
    add("--model", choices=("ltv", "lti"), help="RHC prediction model (default ltv)")
    add("--rho", type=finite_float, help="circle radius, m (default 2.0)")
    add("--xi", type=finite_float, help="circle angular rate, rad/s (default 0.7)")
    add("--beta0", type=finite_float, help="circle phase at t = 0, rad (default 0)")
    add("--z0", type=floats(6), help="initial polar state r,beta,theta,rdot,betadot,thetadot")
    add("--duration", type=finite_float, help="flight length, s (default 30)")
    add("--tick", type=finite_float, help="control period, s (default 0.02)")
    add("--horizon", type=finite_float, help="RHC horizon T, s (default 3)")
    add("--dt-pred", type=finite_float, help="RHC prediction step, s (default 0.1)")
    add("--mass-scale", type=finite_float, help="true plant mass / nominal (default 1)")
    add("--inertia-scale", type=finite_float, help="true inertia / nominal (default 1)")
    add("--fan-gain", type=floats(2), metavar="GS,GP",
        help="true force / command of the starboard and port fans (default 1,1)")
    add("--disturbance-force", type=floats(2), metavar="FX,FY", help="constant force on the body, N, floor frame")
    add("--disturbance-torque", type=finite_float, metavar="NM", help="constant torque on the body, N m")
    add("--pos-noise", type=finite_float, metavar="M", help="sensor: std of the x, y noise, m (default 0)")
    add("--angle-noise", type=finite_float, metavar="RAD", help="sensor: std of the heading noise, rad (default 0)")
    add("--vel-noise", type=finite_float, metavar="M_S",
        help="sensor: std of the noise on xdot, ydot (m/s) and thetadot (rad/s) (default 0)")
    add("--meas-rate", type=finite_float, metavar="HZ", help="sensor: measurements per s (default: one per tick)")
    add("--latency", type=finite_float, metavar="S", help="sensor: age of each measurement when it arrives, s")
    add("--estimator", choices=("kf", "none"),
        help="kf (default): Kalman filter + offset-free tracking; none: fly the measured state")
    add("--angle-cost", choices=("wrapped", "continuous"),
        help="RHC: score each plan node's angle error wrapped (default) or unwrapped as the paper")
    add("--update", type=finite_float, metavar="S",
        help="RHC: re-plan every S s, flying the plan's forces in between (default: every tick)")
    add("--force-continuity", action="store_true", default=None,
        help="RHC: each new plan starts with the force applied at the update")
    add("--paper", action="store_true",
        help="RHC: the paper's scheme = --angle-cost continuous --update 1.0 --force-continuity")


def add_process_options(ap: argparse.ArgumentParser) -> None:
    """The options rhc-sitl and rhc-autopilot share: time mode, speed, instance."""
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="realtime", action="store_false", help="(default)")
    mode.add_argument("--realtime", dest="realtime", action="store_true")
    ap.set_defaults(realtime=False)
    ap.add_argument("--speed", type=finite_float, default=1.0, help="real-time factor, the same on both (default 1)")
    ap.add_argument("--instance", type=int, default=0,
                    help="vehicle instance i: ports 4560+i, 14550+i, 7447+i, system id i+1 (default 0)")
    ap.add_argument("--signing-key", metavar="FILE",
                    help="MAVLink 2 signing on the sim link with this 32-byte key (raw or 64 hex characters): "
                         "unsigned or wrongly signed packets are dropped and counted")
    ap.add_argument("--spin", type=finite_float, default=DEFAULT_SPIN_S, metavar="S",
                    help="busy-wait up to S s for the peer before sleeping, adaptively: only while the peer "
                         "answers within the window and the spin is not preempted (faster lockstep on idle "
                         f"cores, no collapse on busy ones; default {DEFAULT_SPIN_S:g}; 0: never)")


def limit_blas_threads() -> None:
    """One BLAS thread for this process (threadpoolctl: the one portable switch for OpenBLAS,
    MKL and BLIS at run time, after numpy is loaded).

    The controller's matrices are small; the largest products, the condensed QP of a hard tick
    (60 x 180 by 180 x 60), are just big enough for OpenBLAS to wake its threads, which took
    3-4 ms of a tick now and then on this 2-core VM (0.5 ms single-threaded), and in a sweep, two
    workers' threads fought for the same two cores."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1, user_api="blas")


def peak_rss_mb() -> float:
    """This process's peak resident memory, MB: Linux's ``VmHWM``. (``ru_maxrss`` is not it: Linux
    carries it over ``execve``, so a child of a large parent reports the parent's peak.)"""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def check_process_options(args) -> None:
    """Raises ValueError naming the value and the limit."""
    from .contract import check_instance  # the instance rule lives with the ports it offsets

    check_instance(args.instance)
    if not (0.01 <= args.speed <= 1000.0):
        raise ValueError(f"--speed {args.speed} must lie in [0.01, 1000]")
    if not (0.0 <= args.spin <= 0.1):
        raise ValueError(f"--spin {args.spin} s must lie in [0, 0.1] s")
    args.signing_key_bytes = None
    if args.signing_key is not None:
        from .contract import read_signing_key

        args.signing_key_bytes = read_signing_key(args.signing_key)


def resolve_spec(args) -> ScenarioSpec:
    """The scenario (built-in or file) with every explicitly given option applied on top.

    Raises ValueError (naming the value and the rule) for anything the settings reject.
    """
    circle_kw = {k: getattr(args, k) for k in ("rho", "xi", "beta0") if getattr(args, k) is not None}
    if args.scenario in BUILTIN_SCENARIOS:
        spec = ScenarioSpec(builtin_scenario(args.scenario, **circle_kw))
    elif args.scenario.endswith(".toml"):
        from .scenario_schema import parse_scenario_file  # pydantic: only for a scenario file (start-up time)

        spec = parse_scenario_file(args.scenario)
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
    overrides = dict(PAPER_RHC) if getattr(args, "paper", False) else {}
    overrides.update({k: v for k, v in (
        ("controller", args.controller), ("model", args.model), ("tick_s", args.tick),
        ("horizon_s", args.horizon), ("dt_pred_s", args.dt_pred), ("angle_cost", args.angle_cost),
        ("update_s", args.update), ("force_continuity", args.force_continuity),
        ("estimator", getattr(args, "estimator", None))) if v is not None})
    if overrides:
        st = dataclasses.replace(st, **overrides)
    plant = dataclasses.replace(spec.plant, **_given(args, (
        ("mass_scale", "mass_scale"), ("inertia_scale", "inertia_scale"), ("fan_gain", "fan_gain"),
        ("disturbance_force", "disturbance_force_n"), ("disturbance_torque", "disturbance_torque_nm"))))
    sensor = dataclasses.replace(spec.sensor, **_given(args, (
        ("pos_noise", "pos_noise_m"), ("angle_noise", "angle_noise_rad"), ("vel_noise", "vel_noise"),
        ("meas_rate", "meas_rate_hz"), ("latency", "latency_s"))))
    st = dataclasses.replace(st, kf=kf_for_sensor(st.kf, sensor))
    return check_flight(ScenarioSpec(sc, st, plant, sensor), realtime=bool(getattr(args, "realtime", False)),
                        speed=getattr(args, "speed", 1.0))


def _given(args, names) -> dict:
    """``{field: value}`` for the options given (``None``: not given, or not this process's)."""
    return {f: getattr(args, a) for a, f in names if getattr(args, a, None) is not None}
