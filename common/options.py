"""The command-line options every flight process shares (``rhc-sim``, ``rhc-sitl``, ``rhc-autopilot``).

One place parses them, so a scenario means the same thing to every process: a built-in example or
a TOML file, with the explicitly given options layered on top.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

from .defaults import DEFAULT_SPIN_S
from .mission import legs_from_data
from .reference import reference_circle
from .scenario import BUILTIN_SCENARIOS, PAPER_RHC, Scenario, ScenarioSpec, builtin_scenario, check_flight, kf_for_sensor
from .settings import SECTIONS

__all__ = ["FLIGHT_OPTIONS", "add_flight_options", "add_process_options", "check_process_options", "peak_rss_mb",
           "enter_rt_priority", "rt_priority_allowed",
           "resolve_spec", "given_knobs", "finite_float", "whole_int", "positive_int", "floats"]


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


def whole_int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def ipv4(text: str) -> str:
    """argparse type: an IPv4 address (a host of the sim link)."""
    import ipaddress

    try:
        if ipaddress.ip_address(text).version == 4:
            return text
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"{text!r} is not an IPv4 address (e.g. 10.0.0.2)")


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be >= 1")
    return v


#: Which processes take a knob's flag (:attr:`~rhcflight.common.knobs.Knob.cli_for`, else its
#: section's). A process refuses a flag it does not use, naming the one that takes it
#: (``rhc-sitl --controller lqr`` would otherwise be ignored). Scenario files are not split: each
#: process reads its own sections of the same file.
_PROCESSES = {"control": ("rhc-sim", "rhc-autopilot", "rhc-optimum"), "plant": ("rhc-sim", "rhc-sitl", "rhc-optimum"),
              "both": ("rhc-sim", "rhc-sitl", "rhc-autopilot", "rhc-optimum"), "mission": ("rhc-sim", "rhc-autopilot"),
              "sim": ("rhc-sim",), "autopilot": ("rhc-autopilot",), "flown": ("rhc-sim", "rhc-autopilot")}


def _mission_json(text: str) -> list:
    """``--mission``'s JSON legs (their rules: common.mission.legs_from_data, in resolve_spec)."""
    import json

    try:
        data = json.loads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not JSON: {exc}") from None
    if not isinstance(data, list):
        raise argparse.ArgumentTypeError(f"expected a JSON list of legs, got {type(data).__name__}")
    return data


def _knob_flags():
    """``(flag, section, field, knob, default)`` of every knob with a flag."""
    return [(spec.cli, sec, name, spec, default) for sec in SECTIONS for name, spec, default in sec.knobs()
            if spec.cli is not None]


#: The flags of the scenario itself (not settings), then every knob's: flag -> the processes taking it.
FLIGHT_OPTIONS = {"--scenario": _PROCESSES["both"], "--z0": _PROCESSES["both"], "--duration": _PROCESSES["both"],
                  "--paper": _PROCESSES["control"], "--mission": _PROCESSES["mission"],
                  **{flag: _PROCESSES[sec.where_of(spec)] for flag, sec, _, spec, _ in _knob_flags()}}
if len(FLIGHT_OPTIONS) != 5 + len(_knob_flags()):  # a declaration invariant, checked at import
    raise RuntimeError("two knobs declare the same command-line flag")


class _NotHere(argparse.Action):
    """An option of another process: a clear error (exit 2) naming the processes that take it."""

    def __call__(self, parser, namespace, values, option_string=None):
        takers = [p for p in FLIGHT_OPTIONS[self.option_strings[0]] if p != "rhc-optimum"]
        parser.error(f"{option_string} is an option of {' and '.join(takers)}, not of {parser.prog}")


def _dest(section, name: str) -> str:
    return f"knob_{section.name}_{name}"


def _knob_argument(name: str, spec, default) -> dict:
    """argparse keywords of a knob: its type (a range is the settings' to check, with their
    message), its help with unit and default."""
    unit = f", {spec.unit}" if spec.unit else ""
    shown = "unset" if default is None else (",".join(f"{v:g}" for v in default) if isinstance(default, tuple)
                                             else str(default).lower() if isinstance(default, bool) else f"{default:g}"
                                             if isinstance(default, float) else str(default))
    kw = {"help": f"{spec.meaning}{unit} (default {shown})", "default": None}
    if spec.choices:
        kw["choices"] = spec.choices
    elif spec.kind is bool:
        kw["action"] = "store_true"
    elif spec.kind is str:  # a file
        kw["metavar"] = "FILE"
    elif isinstance(spec.size, int):
        kw["type"] = floats(spec.size)
        kw["metavar"] = ",".join(e.upper() for e in spec.elements) if spec.elements else name.upper()
    elif isinstance(spec.size, tuple) and spec.size[0] is None:  # a list of rows: the flag once per row
        kw["type"], kw["action"] = floats(spec.size[1]), "append"
        kw["metavar"] = ",".join(e.upper() for e in spec.elements) if spec.elements else name.upper()
        kw["help"] += " (repeat the flag for each)"
    else:
        kw["type"], kw["metavar"] = (whole_int if spec.kind is int else finite_float), _metavar(spec)
    return kw


def _metavar(spec) -> str:
    """The value's placeholder in ``--help``: its unit when it is a plain one (``--tick S``)."""
    if spec.kind is int:
        return "K"
    unit = spec.unit.replace(" ", "").replace("/", "_").upper()
    return unit if unit and unit.replace("_", "").isalnum() else "X"


def add_flight_options(ap: argparse.ArgumentParser) -> None:
    """The flight options of ``ap.prog`` (rhc-sim, rhc-sitl, rhc-autopilot, rhc-optimum): the
    scenario's, and one flag per knob that declares one (:data:`~rhcflight.common.settings.SECTIONS`),
    grouped by section.

    Every process knows every flight option, so that one it does not use is refused by name
    (:data:`FLIGHT_OPTIONS`) instead of being silently ignored.
    """
    def add(group, flag, dest=None, **kw):
        if dest is not None:
            kw["dest"] = dest
        if ap.prog in FLIGHT_OPTIONS[flag]:
            group.add_argument(flag, **kw)
        else:
            nargs = 0 if kw.get("action") == "store_true" else None
            group.add_argument(flag, action=_NotHere, nargs=nargs, default=None, help=argparse.SUPPRESS,
                               **({"dest": dest} if dest else {}))

    add(ap, "--scenario", default="example2", help=f"{' | '.join(BUILTIN_SCENARIOS)} | FILE.toml (default example2)")
    add(ap, "--z0", type=floats(6), help="initial polar state r,beta,theta,rdot,betadot,thetadot")
    add(ap, "--duration", type=finite_float, help="flight length, s (default 30)")
    add(ap, "--paper", action="store_true",
        help="RHC: the paper's scheme = --angle-cost continuous --update 1.0 --force-continuity")
    add(ap, "--mission", type=_mission_json, metavar="JSON",
        help='a mission of circles flown from the start (docs/missions.md): legs as JSON, '
             '\'[{"rho": 2, "turns": 1}, {"rho": 1.8, "xi": -0.6, "time_s": 10}]\'')
    groups = {}
    for flag, sec, name, spec, default in _knob_flags():
        if sec.name not in groups:
            groups[sec.name] = ap.add_argument_group(f"[{sec.name}]: {sec.title}")
        add(groups[sec.name], flag, dest=_dest(sec, name), **_knob_argument(name, spec, default))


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
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="run every thread of the process under SCHED_FIFO at priority N (1-99), as PX4 runs its "
                         "tasks on Linux: busy processes then cannot preempt the loop. Needs root, CAP_SYS_NICE or "
                         "`ulimit -r N`; refused, naming that, otherwise (default 0: the normal scheduler)")


#: SCHED_FIFO's highest priority on Linux (``sched_get_priority_max``; the lowest is 1).
RT_PRIORITY_MAX = 99


def rt_priority_allowed(n: int = 1) -> bool:
    """Whether the kernel lets this process enter SCHED_FIFO at priority ``n`` (tried, then left):
    what the benches and tests of ``--rt-priority`` skip on, saying so."""
    import os

    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(n))
    except PermissionError:
        return False
    os.sched_setscheduler(0, policy, param)
    return True


def enter_rt_priority(n: int) -> None:
    """This process under SCHED_FIFO at priority ``n`` (0: left as it is), before it starts a
    thread: the threads it starts later (the controller builder, Zenoh's) inherit it, so none of
    them holds the interpreter's lock preempted by a busy process while the loop waits for it.

    Why: a lockstep tick is a ping-pong of wake-ups, and under two CPU hogs on two cores each
    wake-up waits for a hog's time slice (12-18x real time against 26-39x under SCHED_FIFO,
    ``bench/run.py``). PX4 runs its tasks under SCHED_FIFO on Linux for the same reason
    (``px4_platform_common/tasks.h``: ``SCHED_DEFAULT SCHED_FIFO``). What bounds a runaway loop
    is the kernel's real-time throttling, where it is on (``sched_rt_runtime_us`` below
    ``sched_rt_period_us`` in ``/proc/sys/kernel``: Linux's default leaves others 5%; this VM
    has it off, 1000000 of 1000000): hence opt-in.

    Raises ValueError naming what the process lacks when the kernel refuses."""
    if n == 0:
        return
    import os
    import resource

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(n))
    except PermissionError:
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        raise ValueError(f"--rt-priority {n}: the kernel refused SCHED_FIFO: it needs root or CAP_SYS_NICE, or an "
                         f"RLIMIT_RTPRIO of at least {n} (`ulimit -r {n}`; this process has {soft})") from None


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
    if not (0 <= args.rt_priority <= RT_PRIORITY_MAX):
        raise ValueError(f"--rt-priority {args.rt_priority} must lie in [0, {RT_PRIORITY_MAX}] (0: the normal scheduler)")
    args.signing_key_bytes = None
    if args.signing_key is not None:
        from .contract import read_signing_key

        args.signing_key_bytes = read_signing_key(args.signing_key)


def given_knobs(args) -> dict[str, dict]:
    """``{section name: {field: value}}`` of the knob flags given (``None``: not given, or not this
    process's)."""
    out: dict[str, dict] = {}
    for _, sec, name, _, _ in _knob_flags():
        value = getattr(args, _dest(sec, name), None)
        if value is not None:
            out.setdefault(sec.name, {})[name] = value
    return out


def _compensator_settings(st, given: dict):
    """The settings a compensator flies: the RHC with no filter (its own observer);
    ``--estimator kf`` or ``--controller lqr`` given with it is an error."""
    for name, want in (("estimator", "none"), ("controller", "rhc")):
        if given.get(name, want) != want:
            raise ValueError(f"--compensator is flown by its own RHC and observer: --{name} {given[name]} does not apply")
    return dataclasses.replace(st, estimator="none", controller="rhc")


def resolve_spec(args) -> ScenarioSpec:
    """The scenario (built-in or file) with every explicitly given option applied on top.

    Raises ValueError (naming the value and the rule) for anything the settings reject.
    """
    given = given_knobs(args)
    circle_kw = given.pop("circle", {})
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
        sc = dataclasses.replace(sc, z0=args.z0 if args.z0 is not None else sc.z0,
                                 duration_s=args.duration if args.duration is not None else sc.duration_s)
    if getattr(args, "mission", None) is not None:
        try:
            sc = dataclasses.replace(sc, mission=legs_from_data(args.mission, sc.circle.xi))
        except ValueError as exc:
            raise ValueError(f"--mission {exc}") from None
    st = spec.settings
    controller = {**(PAPER_RHC if getattr(args, "paper", False) else {}), **given.get("controller", {})}
    st = dataclasses.replace(st, kf=dataclasses.replace(st.kf, **given.get("filter", {})),
                             tuning=dataclasses.replace(st.tuning, **given.get("tuning", {})), **controller)
    plant = dataclasses.replace(spec.plant, **given.get("plant", {}))
    sensor = dataclasses.replace(spec.sensor, **given.get("sensor", {}))
    st = dataclasses.replace(st, kf=kf_for_sensor(st.kf, sensor))
    if st.compensator is not None:
        st = _compensator_settings(st, given.get("controller", {}))
    return check_flight(ScenarioSpec(sc, st, plant, sensor), realtime=bool(getattr(args, "realtime", False)),
                        speed=getattr(args, "speed", 1.0))
