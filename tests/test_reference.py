"""Every reference-feasibility rule rejects with its own message naming the value and the limit."""

import math

import pytest

from rhcflight.common.reference import InfeasibleReference, check_reference, reference_circle


def test_feasible_circle_passes_unchanged():
    c = reference_circle(2.0, 0.7)
    assert check_reference(c) is c


def test_rho_below_the_obstacle():
    with pytest.raises(InfeasibleReference, match=r"rho=0.5 m is off the floor: it must lie in \[r_min=0.8, r_max=3\] m"):
        check_reference(reference_circle(0.5, 0.7))


def test_rho_beyond_the_wall():
    with pytest.raises(InfeasibleReference, match=r"rho=3.5 m is off the floor.*r_max=3"):
        check_reference(reference_circle(3.5, 0.3))


def test_rho_not_positive():
    with pytest.raises(InfeasibleReference, match=r"rho=-1.0 m must be > 0"):
        reference_circle(-1.0, 0.7)


def test_xi_zero():
    with pytest.raises(InfeasibleReference, match=r"xi=0 rad/s: a circle needs a non-zero angular rate"):
        reference_circle(2.0, 0.0)


@pytest.mark.parametrize("name,args", [("rho", (math.nan, 0.7, 0.0)), ("xi", (2.0, math.inf, 0.0)), ("beta0", (2.0, 0.7, -math.inf))])
def test_non_finite_numbers(name, args):
    with pytest.raises(InfeasibleReference, match=rf"{name}=.* must be finite"):
        reference_circle(*args)


def test_wrong_type():
    with pytest.raises(InfeasibleReference, match=r"xi='fast' must be a number"):
        reference_circle(2.0, "fast")


def test_trim_force_above_the_fan_limit_with_margin():
    # rho = 2.9 m at 0.7 rad/s needs F_sr ~ 6.0 N > 0.9 * 5 N.
    with pytest.raises(InfeasibleReference, match=r"trim force F_sr=.* N for rho=2.9 m, xi=0.7 rad/s is outside \[0.5, 4.5\] N"):
        check_reference(reference_circle(2.9, 0.7))


def test_trim_force_below_the_margin():
    # A slow clockwise circle: tiny thrust, and the torque pulls F_sr down.
    with pytest.raises(InfeasibleReference, match=r"trim force F_sr=.* is outside \[0.5, 4.5\] N"):
        check_reference(reference_circle(1.0, -0.1))


def test_margin_is_configurable():
    c = reference_circle(2.4, 0.7)  # F_sr ~ 5.0 N
    with pytest.raises(InfeasibleReference, match=r"\[0.5, 4.5\] N"):
        check_reference(c)
    with pytest.raises(InfeasibleReference, match=r"\[0, 5\] N"):
        check_reference(reference_circle(2.6, 0.7), margin=0.0)
    assert check_reference(reference_circle(2.2, 0.7), margin=0.05)


def test_bad_margin():
    with pytest.raises(ValueError, match=r"trim margin=0.7 must be a fraction of f_max in \[0, 0.5\)"):
        check_reference(reference_circle(2.0, 0.7), margin=0.7)
