"""10,000 generated command lines and 10,000 generated scenario files: a flight spec or a clear
error (exit code 2 on the command line, ValueError naming the key for files), never a crash."""

import argparse
import contextlib
import io
import random

from autopilot.options import resolve_spec
from autopilot.scenario_schema import parse_scenario_dict
from ground.sim import build_parser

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


def test_parser_is_argparse():  # the fuzz above relies on argparse's exit code 2 for usage errors
    assert isinstance(build_parser(), argparse.ArgumentParser)
