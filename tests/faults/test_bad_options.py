"""10,000 generated command lines and 10,000 generated scenario files: a flight spec or a clear
error (exit code 2 on the command line, ValueError naming the key for files), never a crash; and
every refused command line of every program, one table (:data:`EXIT_2`)."""

import contextlib
import io
import random
from typing import NamedTuple

import pytest

from rhcflight.common.options import resolve_spec
from rhcflight.common.scenario_schema import parse_scenario_dict
from rhcflight.ground.sim import build_parser

from ..conftest import last_json, run_script

OPTIONS = ["--scenario", "--controller", "--model", "--rho", "--xi", "--beta0", "--z0", "--duration", "--tick",
           "--horizon", "--dt-pred", "--mass-scale", "--sweep", "--seed", "--jobs", "--bogus"]
VALUES = ["example1", "example2", "x.toml", "rhc", "lqr", "ltv", "lti", "0", "-1", "2", "0.7", "1e9", "nan", "inf",
          "1,2,3", "1,0,0,0,0,0", "", "abc", "0.02", "3", "0.1", "-0.0"]


def _argv(rng):
    argv = []
    for _ in range(rng.randrange(0, 6)):
        argv.append(rng.choice(OPTIONS))
        if rng.random() < 0.9:
            argv.append(rng.choice(VALUES))
    return argv


def test_ten_thousand_command_lines():
    rng = random.Random(21)
    ap = build_parser()
    outcomes = {"spec": 0, "exit2": 0, "rejected": 0}
    for _ in range(10_000):
        argv = _argv(rng)
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                args = ap.parse_args(argv)
        except SystemExit as exc:
            assert exc.code == 2 and "error:" in err.getvalue(), argv
            outcomes["exit2"] += 1
            continue
        try:
            resolve_spec(args)
            outcomes["spec"] += 1
        except ValueError as exc:
            assert str(exc), argv  # rhc-sim turns this into exit code 2 with the message
            outcomes["rejected"] += 1
    assert all(v > 100 for v in outcomes.values()), outcomes


def _value(rng, depth=0):
    makers = [lambda: None, lambda: True, lambda: rng.randrange(-5, 5), lambda: rng.uniform(-10, 10),
              lambda: float("nan"), lambda: "text", lambda: rng.choice(["example1", "example2", "rhc", "ltv"])]
    if depth < 2:
        makers += [lambda: [_value(rng, depth + 1) for _ in range(rng.randrange(0, 7))],
                   lambda: {rng.choice(["rho", "xi", "z0", "m", "tick_s", "x"]): _value(rng, depth + 1)}]
    return rng.choice(makers)()


def test_ten_thousand_scenario_files():
    rng = random.Random(22)
    sections = ["vehicle", "circle", "initial", "controller", "plant", "extra"]
    keys = ["rho", "xi", "beta0", "preset", "z0", "m", "f_max", "controller", "model", "tick_s", "horizon_s",
            "dt_pred_s", "mass_scale", "dt_int_s", "gain", "q_diag", "unknown"]
    ok = bad = 0
    for _ in range(10_000):
        data = {}
        for _ in range(rng.randrange(0, 4)):
            sec = rng.choice(sections)
            data[sec] = {rng.choice(keys): _value(rng) for _ in range(rng.randrange(0, 3))} \
                if rng.random() < 0.9 else _value(rng)
        if rng.random() < 0.3:
            data["duration_s"] = _value(rng)
        try:
            spec = parse_scenario_dict(data, name="fuzz")
            assert spec.scenario.duration_s > 0
            ok += 1
        except ValueError as exc:
            assert str(exc).startswith("fuzz: "), (data, exc)
            bad += 1
    assert ok > 100 and bad > 1000, (ok, bad)


@pytest.mark.parametrize("argv, message", [
    (["--tick", "nan"], "argument --tick: 'nan' is not finite"),
    (["--controller", "pid"], "argument --controller: invalid choice: 'pid'"),
    (["--z0", "1,2"], "argument --z0: '1,2' has 2 numbers; 6 are needed"),
    (["--sweep", "0"], "argument --sweep: 0 must be >= 1"),
    (["--angle-cost", "both"], "argument --angle-cost: invalid choice: 'both'"),
    (["--fan-gain", "1.1"], "argument --fan-gain: '1.1' has 1 numbers; 2 are needed"),
    (["--estimator", "ukf"], "argument --estimator: invalid choice: 'ukf'"),
])
def test_usage_errors_exit_2_naming_the_option_and_the_value(argv, message):
    """What the fuzz above relies on: a usage error is exit code 2 with the option and value named."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 2 and message in err.getvalue(), err.getvalue()



class File(NamedTuple):
    """A file the command line names, written under the test's tmp_path first."""

    name: str
    content: str | bytes | None  # None: the file does not exist


#: Every way a command line is refused at start: exit 2, the option or key and the value and the
#: limit named, nothing on stdout, no traceback. One table for every program.
EXIT_2 = [
    # an option of another process, refused by name
    ("rhc-sitl", ["--controller", "lqr"], "--controller is an option of rhc-sim and rhc-autopilot, not of rhc-sitl"),
    ("rhc-sitl", ["--horizon", "6"], "--horizon is an option of rhc-sim and rhc-autopilot, not of rhc-sitl"),
    ("rhc-sitl", ["--paper"], "--paper is an option of rhc-sim and rhc-autopilot, not of rhc-sitl"),
    ("rhc-sitl", ["--slack-weight", "50"], "--slack-weight is an option of rhc-sim and rhc-autopilot, not of rhc-sitl"),
    ("rhc-autopilot", ["--mass-scale", "1.2"], "--mass-scale is an option of rhc-sim and rhc-sitl, not of rhc-autopilot"),
    ("rhc-autopilot", ["--meas-rate", "60"], "--meas-rate is an option of rhc-sim and rhc-sitl, not of rhc-autopilot"),
    ("rhc-autopilot", ["--dt-int", "0.002"], "--dt-int is an option of rhc-sim and rhc-sitl, not of rhc-autopilot"),
    ("rhc-sitl", ["--estimator", "none"], "--estimator is an option of rhc-sim and rhc-autopilot, not of rhc-sitl"),
    # a value outside its knob's range, or not a value
    ("rhc-sim", ["--fan-gain", "2,1"], "fan_gain=2 must lie in [0.5, 1.5]"),
    ("rhc-sim", ["--latency", "2"], "latency_s=2 s must lie in [0, 1] s"),
    ("rhc-sim", ["--osqp-max-iter", "0"], "max_iter=0 must lie in [1, 1e+06]"),
    ("rhc-sim", ["--controller", "lqr", "--rho", "nan"], "argument --rho: 'nan' is not finite"),
    ("rhc-sim", ["--controller", "lqr", "--z0", "1,2,3"], "has 3 numbers; 6 are needed"),
    ("rhc-sim", ["--controller", "lqr", "--xi", "0"], "xi=0 rad/s"),
    ("rhc-sim", ["--controller", "lqr", "--scenario", "example9"], "example9"),
    ("rhc-sim", ["--mismatch"], "--mismatch is a sweep option: give --sweep N too"),
    # the process's own options
    ("rhc-sitl", ["--instance", "200"], "instance=200 must be a whole number in [0, 99]"),
    ("rhc-sitl", ["--loss", "1.5"], "--loss 1.5 must lie in [0, 1)"),
    ("rhc-autopilot", ["--speed", "0"], "--speed 0.0 must lie in [0.01, 1000]"),
    ("rhc-sitl", ["--rt-priority", "100"], "--rt-priority 100 must lie in [0, 99] (0: the normal scheduler)"),
    ("rhc-autopilot", ["--xi", "0"], "xi=0 rad/s"),
    ("rhc-autopilot", ["--telemetry-hz", "100"], "--telemetry-hz 100 must lie in (0, 50] Hz (the tick rate)"),
    ("rhc-autopilot", ["--telemetry-hz", "5", "--no-zenoh"], "--telemetry-hz sets the Zenoh telemetry rate"),
    ("rhc-optimum", ["--scenario", "example2", "--window", "10", "--json"],
     "--window 10.0 s must be at least the flight's duration 30.0 s"),
    ("rhc-ground", ["circle", "--rho", "1.5", "--xi", "0.7", "--vehicle", "alpha"],
     "vehicle id 'alpha' is not an instance number"),
    ("rhc-ground", ["fleet", "--n", "3", "--radii", "1.2,1.8,2.8", "--gain", "0.5", "--duration", "5", "--out",
                    File("f.rrd", None)],
     "alignment gain 0.5: with 2 neighbours the reference of radius 1.2 m may turn at 1.4 rad/s"),
    # signing keys
    ("rhc-sitl", ["--signing-key", File("short", b"x" * 10)], "must hold 32 bytes or 64 hex characters, it holds 10 bytes"),
    ("rhc-autopilot", ["--signing-key", File("none", None)], "No such file"),
    # infeasible flights (the one check of every entry point: common.scenario.check_flight)
    ("rhc-sim", ["--controller", "lqr", "--rho", "3.0", "--xi", "1.0"], "trim force F_sr=10.43 N"),
    ("rhc-sitl", ["--duration", "1e6"], "exceeds the limit of 604800 s"),
    ("rhc-autopilot", ["--realtime", "--horizon", "50"], "needs ~10.3 ms a tick, over half a wall-clock tick"),
    # scenario files
    ("rhc-sim", ["--scenario", File("unknown.toml", '[circle]\nrho = 2.0\nspeed = 3\n')],
     "circle.speed: Extra inputs are not permitted"),
    ("rhc-sim", ["--scenario", File("type.toml", '[circle]\nrho = "2.0"\n')], "circle.rho: Input should be a valid number"),
    ("rhc-sim", ["--scenario", File("both.toml", '[initial]\npreset = "example1"\nz0 = [1, 0, 0, 0, 0, 0]\n')],
     "exactly one of 'preset' and 'z0'"),
    ("rhc-sim", ["--scenario", File("short.toml", '[initial]\nz0 = [1, 0, 0]\n')],
     "initial.z0: List should have at least 6 items"),
    ("rhc-sim", ["--scenario", File("floor.toml", '[circle]\nrho = -2.0\n')], "rho=-2.0 m must be > 0"),
    # the preset's start follows the circle: refused as the circle, not as a start at r = -0.5 m
    ("rhc-sim", ["--scenario", File("obstacle.toml", '[circle]\nrho = 0.5\n[initial]\npreset = "example2"\n')],
     "rho=0.5 m is off the floor"),
    ("rhc-sim", ["--scenario", File("tick.toml", '[controller]\ntick_s = 5.0\n')], "tick_s=5 s must lie in [0.001, 1] s"),
    ("rhc-sim", ["--scenario", File("tuning.toml", '[tuning]\nhard_solver = "osqp"\n')],
     "tuning.hard_solver: Input should be 'daqp' or 'none'"),
    ("rhc-sim", ["--scenario", File("syntax.toml", '[circle\n')], "is not valid TOML"),
    ("rhc-sim", ["--scenario", File("nan.toml", '[circle]\nxi = nan\n')], "is not finite"),
    ("rhc-sim", ["--scenario", File("continuity.toml", 'duration_s = 8.0\n[controller]\nforce_continuity = true\n')],
     "force_continuity needs update_s"),
    ("rhc-sim", ["--scenario", File("missing.toml", None)], "No such file"),
]


@pytest.mark.parametrize("script, argv, message", EXIT_2,
                         ids=[f"{s}-{'-'.join(str(a.name if isinstance(a, File) else a) for a in v)[:40]}"
                              for s, v, _ in EXIT_2])
def test_a_refused_command_line_exits_2_naming_it(script, argv, message, tmp_path):
    args = []
    for a in argv:
        if isinstance(a, File):
            f = tmp_path / a.name
            if isinstance(a.content, bytes):
                f.write_bytes(a.content)
            elif a.content is not None:
                f.write_text(a.content)
            a = str(f)
        args.append(a)
    p = run_script(script, *args, timeout=60)
    assert p.returncode == 2 and message in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and p.stdout == ""


@pytest.mark.parametrize("realtime", [False, True])
def test_a_tick_mismatch_is_refused_naming_both_ticks(procs, realtime, new_instance):
    """An autopilot at 0.04 s against a SITL at 0.02 s (lockstep), or the other way (real time)."""
    mode = ["--realtime"] if realtime else []
    i = str(new_instance())
    ap_tick, sitl_tick = ("0.02", "0.04") if realtime else ("0.04", "0.02")
    ap = procs.start("rhc-autopilot", "--instance", i, "--no-zenoh", "--tick", ap_tick, "--json", *mode)
    ap.wait_for("autopilot up")
    sitl = procs.start("rhc-sitl", "--instance", i, "--tick", sitl_tick, "--duration", "2", "--peer-timeout", "6",
                       "--json", *mode)
    rc, out, err = procs.finish(ap, timeout=60)
    assert rc == 2, err
    assert f"the SITL ticks every {float(sitl_tick):g} s" in err and f"--tick is {float(ap_tick):g} s" in err, err
    rc, out, err = procs.finish(sitl, timeout=60)
    if not realtime:  # left waiting in lockstep, it says so every 5 s, gives up after its --peer-timeout
        assert rc == 3 and "waiting for the autopilot: no controls for 5 s" in err and "giving up" in err, err
        assert last_json(out)["ticks"] == 1  # and prints its summary (the one tick it was answered)


@pytest.mark.parametrize("argv, message", [
    (["--controller", "lqr", "--rho", "3.0", "--xi", "1.0"], "trim force F_sr=10.43 N for rho=3 m, xi=1 rad/s is outside"),
    (["--rho", "0.5"], "rho=0.5 m is off the floor: it must lie in [r_min=0.8, r_max=3] m"),
    (["--z0", "3.5,0,0,0,0,0"], "--z0 radius r=3.5 m is off the floor: it must lie in [r_min=0.8, r_max=3] m"),
    (["--duration", "0.03"], "--duration 0.03 s must be a whole number (>= 1) of ticks of 0.02 s"),
    (["--duration", "1e6"], "--duration 1e+06 s exceeds the limit of 604800 s (a week)"),
    (["--tick", "0.0015"], "--tick 0.0015 s must be a whole number (>= 1) of the plant's integration steps of 0.001 s"),
    (["--horizon", "0.1", "--dt-pred", "0.1"], "--horizon 0.1 s is too short to see the floor: it must be at least"),
    (["--tick", "1.0", "--duration", "30"], "--tick 1 s must not exceed --dt-pred 0.1 s"),
])
def test_every_feasibility_rule_names_the_option_the_value_and_the_limit(argv, message):
    """The one check of every entry point (autopilot.scenario.check_flight), rule by rule."""
    with pytest.raises(ValueError) as exc:
        resolve_spec(build_parser().parse_args(argv))
    assert message in str(exc.value), str(exc.value)


def test_a_zenoh_port_in_use_exits_2(procs, new_instance):
    a, b = str(new_instance()), str(new_instance())
    ap = procs.start("rhc-autopilot", "--instance", a)
    ap.wait_for("autopilot up")
    endpoint = f"tcp/127.0.0.1:{7447 + int(a)}"
    p = run_script("rhc-autopilot", "--instance", b, "--zenoh-listen", endpoint, timeout=60)
    assert p.returncode == 2 and f"zenoh: cannot listen on {endpoint}: the port is in use" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
