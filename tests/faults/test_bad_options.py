"""10,000 generated command lines and 10,000 generated scenario files: a flight spec or a clear
error (exit code 2 on the command line, ValueError naming the key for files), never a crash."""

import contextlib
import io
import random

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



@pytest.mark.parametrize("script, argv, message", [
    ("rhc-sitl", ["--controller", "lqr"], "--controller is an option of rhc-sim and rhc-autopilot, not of rhc-sitl"),
    ("rhc-sitl", ["--horizon", "6"], "--horizon is an option of rhc-sim and rhc-autopilot, not of rhc-sitl"),
    ("rhc-sitl", ["--paper"], "--paper is an option of rhc-sim and rhc-autopilot, not of rhc-sitl"),
    ("rhc-autopilot", ["--mass-scale", "1.2"], "--mass-scale is an option of rhc-sim and rhc-sitl, not of rhc-autopilot"),
    ("rhc-autopilot", ["--meas-rate", "60"], "--meas-rate is an option of rhc-sim and rhc-sitl, not of rhc-autopilot"),
    ("rhc-sitl", ["--estimator", "none"], "--estimator is an option of rhc-sim and rhc-autopilot, not of rhc-sitl"),
    ("rhc-sim", ["--fan-gain", "2,1"], "fan_gain=2 must lie in [0.5, 1.5]"),
    ("rhc-sim", ["--latency", "2"], "latency_s=2 s must lie in [0, 1] s"),
    ("rhc-sim", ["--mismatch"], "--mismatch is a sweep option: give --sweep N too"),
    ("rhc-autopilot", ["--telemetry-hz", "100"], "--telemetry-hz 100 must lie in (0, 50] Hz (the tick rate)"),
    ("rhc-autopilot", ["--telemetry-hz", "5", "--no-zenoh"], "--telemetry-hz sets the Zenoh telemetry rate"),
])
def test_an_option_of_the_other_process_is_refused_by_name(script, argv, message):
    p = run_script(script, *argv, timeout=60)
    assert p.returncode == 2 and message in p.stderr, p.stderr
    assert p.stdout == ""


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


@pytest.mark.parametrize("script, argv, message", [
    ("rhc-sim", ["--controller", "lqr", "--rho", "3.0", "--xi", "1.0"], "trim force F_sr=10.43 N"),
    ("rhc-sitl", ["--duration", "1e6"], "exceeds the limit of 604800 s"),
    ("rhc-autopilot", ["--realtime", "--horizon", "50"], "needs ~10.3 ms a tick, over half a wall-clock tick"),
])
def test_infeasible_flights_exit_2_without_a_traceback(script, argv, message):
    p = run_script(script, *argv, timeout=60)
    assert p.returncode == 2 and message in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_a_zenoh_port_in_use_exits_2(procs, new_instance):
    a, b = str(new_instance()), str(new_instance())
    ap = procs.start("rhc-autopilot", "--instance", a)
    ap.wait_for("autopilot up")
    endpoint = f"tcp/127.0.0.1:{7447 + int(a)}"
    p = run_script("rhc-autopilot", "--instance", b, "--zenoh-listen", endpoint, timeout=60)
    assert p.returncode == 2 and f"zenoh: cannot listen on {endpoint}: the port is in use" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
