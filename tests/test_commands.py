"""Command payload validation (pure): every rule has its own reason; nothing half-applied."""

import json

import pytest

from rhcflight.autopilot.commands import CommandError, parse_circle, parse_controller, parse_empty
from rhcflight.common.reference import reference_circle

CURRENT = reference_circle(2.0, 0.7, 0.0)


def test_circle_without_beta0_keeps_the_reference_phase():
    new = parse_circle(b'{"rho": 1.5, "xi": 0.7}', CURRENT, t_now=12.0)
    assert (new.rho, new.xi) == (1.5, 0.7)
    assert new.state(12.0)[1] == pytest.approx(CURRENT.state(12.0)[1])


def test_circle_with_beta0_is_absolute():
    new = parse_circle(b'{"rho": 1.5, "xi": -0.6, "beta0": 1.0}', CURRENT, t_now=12.0)
    assert new.beta0 == 1.0 and new.xi == -0.6


def test_integers_are_numbers():
    assert parse_circle(b'{"rho": 2, "xi": 0.5}', CURRENT, 0.0).rho == 2.0


@pytest.mark.parametrize("payload,reason", [
    (b'{"rho": 0.5, "xi": 0.7}', "rho=0.5 m is off the floor: it must lie in [r_min=0.8, r_max=3] m"),
    (b'{"rho": 3.5, "xi": 0.7}', "rho=3.5 m is off the floor"),
    (b'{"rho": 2.0, "xi": 0}', "xi=0 rad/s: a circle needs a non-zero angular rate"),
    (b'{"rho": 2.9, "xi": 0.7}', "trim force F_sr=6.025 N for rho=2.9 m, xi=0.7 rad/s is outside [0.5, 4.5] N"),
    (b'{"rho": NaN, "xi": 0.7}', "malformed JSON: NaN is not JSON"),
    (b'{"rho": 1e999, "xi": 0.7}', "rho=inf is not finite"),
    (b'{"rho": "2.0", "xi": 0.7}', "rho: Input should be a valid number"),
    (b'{"rho": true, "xi": 0.7}', "rho: Input should be a valid number"),
    (b'{"rho": 2.0, "xi": 0.7, "speed": 3}', "speed: Extra inputs are not permitted"),
    (b'{"rho": 2.0}', "xi: Field required"),
    (b'{"rho": 2.0, "xi": ', "malformed JSON"),
    (b'[2.0, 0.7]', "expected a JSON object, got list"),
    (b'', "empty payload; expected a JSON object"),
    (b'\xff\xfe', "malformed JSON"),
    (b'{"rho": 2.0, "xi": 0.7, "pad": "' + b'x' * 5000 + b'"}', "exceeds the limit of 4096"),
])
def test_bad_circles_are_rejected_with_their_reason(payload, reason):
    with pytest.raises(CommandError) as exc:
        parse_circle(payload, CURRENT, 1.0)
    assert str(exc.value).startswith("cmd/circle: ")
    assert reason in str(exc.value)


def test_controller_command():
    assert parse_controller(b'{"controller": "lqr"}') == ("lqr", None)
    assert parse_controller(b'{"controller": "rhc", "model": "lti"}') == ("rhc", "lti")
    with pytest.raises(CommandError, match="controller: Input should be 'rhc' or 'lqr'"):
        parse_controller(b'{"controller": "pid"}')


def test_arm_takes_no_fields():
    parse_empty(b"", "cmd/arm")
    parse_empty(b"{}", "cmd/arm")
    with pytest.raises(CommandError, match=r"cmd/arm: takes no fields, got \['force'\]"):
        parse_empty(json.dumps({"force": True}).encode(), "cmd/arm")


def test_the_ground_stations_default_endpoint_is_the_instances_or_none():
    import pytest

    from rhcflight.autopilot.bus import default_endpoints

    assert default_endpoints(["0", "3"]) == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7450"]
    assert default_endpoints([]) == ["tcp/127.0.0.1:7447"]
    with pytest.raises(ValueError, match="vehicle id 'alpha' is not an instance number.*--connect"):
        default_endpoints(["alpha"])
    with pytest.raises(ValueError, match=r"instance=120 must be a whole number in \[0, 99\]"):
        default_endpoints(["120"])


def test_a_named_vehicle_with_an_endpoint_is_tried_and_said_missing():
    """(Without an endpoint: exit 2, tests/faults/test_bad_options.py's table.)"""
    from .conftest import run_script

    p = run_script("rhc-ground", "arm", "--vehicle", "alpha", "--connect", "tcp/127.0.0.1:7499", "--timeout", "0.5",
                   timeout=60)
    assert p.returncode == 3 and "no vehicle 'alpha' answered" in p.stderr, p.stderr  # explicit: tried, no one there
