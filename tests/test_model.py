"""The vehicle model, the reference circle and its linearization: known answers (design notes, section 2)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from rhcflight.common.reference import linearize_polar, reference_circle, tracking_error
from rhcflight.common.vehicle import (
    MVWT,
    cartesian_dynamics,
    cartesian_to_polar,
    polar_dynamics,
    polar_jacobian,
    polar_to_cartesian,
    wrap_angle,
)

A_PAPER = np.array([
    [0, 0, 0, 1, 0, 0],
    [0, 0, 0, 0, 1, 0],
    [0, 0, 0, 0, 0, 1],
    [0.49, 1.26, -1.26, -0.9, 2.8, 0],
    [-0.315, 0.49, -0.49, -0.7, -0.9, 0],
    [0, 0, 0, 0, 0, -1.68],
])
B_PAPER = np.array([[0, 0], [0, 0], [0, 0], [-0.122788, -0.122788], [0.078935, 0.078935], [2.46, -2.46]])


def rk4(f, x, u, h, n):
    for _ in range(n):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def central_differences(z, u, h=1e-6):
    """Central finite differences of eq. 17 in the state and in the input."""
    A = np.column_stack([(polar_dynamics(z + h * e, u) - polar_dynamics(z - h * e, u)) / (2 * h) for e in np.eye(6)])
    B = np.column_stack([(polar_dynamics(z, u + h * e) - polar_dynamics(z, u - h * e)) / (2 * h) for e in np.eye(2)])
    return A, B


def test_trim_matches_test_vectors():
    c = reference_circle(2.0, 0.7, 0.0)
    assert c.alpha0 == pytest.approx(0.6610432, abs=1e-6)
    assert c.theta0 == pytest.approx(2.2318395, abs=1e-6)
    fs, fp = c.trim_forces
    assert fs == pytest.approx(4.2296384, abs=1e-6)
    assert fp == pytest.approx(3.7515896, abs=1e-6)


def test_linearization_matches_test_vectors():
    A, B = linearize_polar(reference_circle(2.0, 0.7, 0.0))
    np.testing.assert_allclose(A, A_PAPER, atol=1e-6)
    # The design notes print B to six decimals.
    np.testing.assert_allclose(B, B_PAPER, atol=5e-7)


@pytest.mark.parametrize("rho,xi,beta0", [(2.0, 0.7, 0.0), (1.2, -0.9, 0.4), (2.8, 0.3, -2.0), (1.0, -0.5, 3.0)])
def test_linearization_matches_central_differences(rho, xi, beta0):
    c = reference_circle(rho, xi, beta0)
    A, B = linearize_polar(c)
    z, u = c.state(1.3), np.array(c.trim_forces)  # any time: eq. 20 is time-invariant
    A_fd, B_fd = central_differences(z, u)
    np.testing.assert_allclose(A, A_fd, atol=1e-6)
    np.testing.assert_allclose(B, B_fd, atol=1e-6)


def test_jacobian_off_the_circle_matches_central_differences():
    rng = np.random.default_rng(7)
    for _ in range(20):
        z = np.array([rng.uniform(0.5, 3), rng.uniform(-3, 3), rng.uniform(-3, 3), *rng.normal(size=3)])
        u = rng.uniform(0, 5, size=2)
        A, B = polar_jacobian(z, u)
        A_fd, B_fd = central_differences(z, u)
        np.testing.assert_allclose(A, A_fd, atol=1e-6)
        np.testing.assert_allclose(B, B_fd, atol=1e-6)


def test_jacobian_batches_agree_with_single_points():
    rng = np.random.default_rng(3)
    Z = np.column_stack([rng.uniform(0.8, 3, 5), rng.normal(size=(5, 5))])
    U = rng.uniform(0, 5, size=(5, 2))
    A, B = polar_jacobian(Z, U)
    for k in range(5):
        a, b = polar_jacobian(Z[k], U[k])
        np.testing.assert_array_equal(A[k], a)
        np.testing.assert_array_equal(B[k], b)


def test_cartesian_and_polar_models_agree_over_10_s():
    """Same inputs (a varying force profile), same initial state: trajectories within 1e-6."""
    z = np.array([1.7, 0.3, 2.0, 0.2, -0.1, 0.5])
    x = polar_to_cartesian(z)
    h, sub = 1e-3, 50
    for k in range(200):  # 10 s, inputs change every 50 ms
        t = k * h * sub
        u = np.array([2.5 + 2.0 * math.sin(0.9 * t), 2.5 + 2.0 * math.cos(1.3 * t)])
        z = rk4(lambda s, v: polar_dynamics(s, v), z, u, h, sub)
        x = rk4(lambda s, v: cartesian_dynamics(s, v), x, u, h, sub)
        np.testing.assert_allclose(polar_to_cartesian(z), x, atol=1e-6)


@pytest.mark.parametrize("xi", [0.7, -0.7, 0.4, -1.1])
def test_trim_forces_hold_the_circle(xi):
    c = reference_circle(2.0, xi, 0.5)
    z = rk4(lambda s, v: polar_dynamics(s, v), c.state(0.0), np.array(c.trim_forces), 1e-3, 10_000)
    assert np.linalg.norm(tracking_error(z, c, 10.0)) < 1e-6
    x = rk4(lambda s, v: cartesian_dynamics(s, v), polar_to_cartesian(c.state(0.0)), np.array(c.trim_forces), 1e-3, 10_000)
    np.testing.assert_allclose(x[:2], polar_to_cartesian(c.state(10.0))[:2], atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(
    r=st.floats(0.05, 10), b=st.floats(-3.1, 3.1), th=st.floats(-20, 20),
    rd=st.floats(-5, 5), bd=st.floats(-5, 5), thd=st.floats(-5, 5),
)
def test_state_conversions_round_trip(r, b, th, rd, bd, thd):
    z = np.array([r, b, th, rd, bd, thd])
    back = cartesian_to_polar(polar_to_cartesian(z))
    np.testing.assert_allclose(back, z, rtol=1e-9, atol=1e-9)


def test_beta_branch_follows_the_hint():
    z = np.array([2.0, 7.0, 0.0, 0.0, 0.0, 0.0])  # beta beyond pi
    back = cartesian_to_polar(polar_to_cartesian(z), beta_near=6.5)
    assert back[1] == pytest.approx(7.0)


def test_wrap_angle_is_half_open():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_params_are_the_papers():
    assert (MVWT.m, MVWT.J, MVWT.eta, MVWT.psi, MVWT.r_J, MVWT.f_max, MVWT.r_min, MVWT.r_max) == (
        5.0, 0.05, 4.5, 0.084, 0.123, 5.0, 0.8, 3.0)


def test_bad_params_are_rejected():
    from rhcflight.common.vehicle import VehicleParams

    with pytest.raises(ValueError, match="m=-1"):
        VehicleParams(m=-1.0)
    with pytest.raises(ValueError, match="r_min=3.0 must be below r_max=2.0"):
        VehicleParams(r_min=3.0, r_max=2.0)
