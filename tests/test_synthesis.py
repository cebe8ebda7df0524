"""LQR (CARE/DARE) against python-control, and inverse optimality (eq. 4) on known answers."""

import control
import numpy as np
import pytest
import scipy.signal

from rhcflight.common.reference import linearize_polar, reference_circle
from rhcflight.common.scenario import PAPER_Q, PAPER_R
from rhcflight.autopilot.synthesis import NotOptimalError, dlqr, lqr, synthesize_cost, zoh

K_PAPER = np.array([
    [1.684993, 1.335985, -2.742581, 1.598279, 2.455045, -0.951682],
    [-0.982310, -3.020712, 3.167301, -0.438200, -4.080276, 1.059736],
])


@pytest.fixture(scope="module")
def AB():
    return linearize_polar(reference_circle(2.0, 0.7, 0.0))


Q = np.diag(PAPER_Q)
R = np.diag(PAPER_R)


def test_lqr_gain_matches_test_vector(AB):
    K, P = lqr(*AB, Q, R)
    np.testing.assert_allclose(K, K_PAPER, atol=1e-6)
    assert np.all(np.linalg.eigvals(AB[0] + AB[1] @ K).real < 0)


@pytest.mark.parametrize("rho,xi", [(2.0, 0.7), (1.3, -0.8), (2.5, 0.4)])
def test_care_equals_python_control(rho, xi):
    A, B = linearize_polar(reference_circle(rho, xi))
    K, P = lqr(A, B, Q, R)
    Kc, Pc, _ = control.lqr(A, B, Q, R)
    np.testing.assert_allclose(K, -Kc, atol=1e-8)  # python-control: u = -K x
    np.testing.assert_allclose(P, Pc, atol=1e-8)


@pytest.mark.parametrize("dt", [0.02, 0.1])
def test_dare_equals_python_control(AB, dt):
    Ad, Bd = zoh(*AB, dt)
    K, P = dlqr(Ad, Bd, Q * dt, R * dt)
    Kc, Pc, _ = control.dlqr(Ad, Bd, Q * dt, R * dt)
    np.testing.assert_allclose(K, -Kc, atol=1e-8)
    np.testing.assert_allclose(P, Pc, atol=1e-8)


def test_zoh_matches_python_control(AB):
    sysd = control.c2d(control.ss(AB[0], AB[1], np.eye(6), 0), 0.1, method="zoh")
    Ad, Bd = zoh(*AB, 0.1)
    np.testing.assert_allclose(Ad, sysd.A, atol=1e-12)
    np.testing.assert_allclose(Bd, sysd.B, atol=1e-12)


def test_zoh_batches(AB):
    A2 = np.stack([AB[0], 2 * AB[0]])
    B2 = np.stack([AB[1], AB[1]])
    Ad, Bd = zoh(A2, B2, 0.1)
    for k in range(2):
        a, b = zoh(A2[k], B2[k], 0.1)
        np.testing.assert_allclose(Ad[k], a, atol=1e-14)
        np.testing.assert_allclose(Bd[k], b, atol=1e-14)


def _assert_pd(M):
    assert np.allclose(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0


def test_inverse_optimality_recovers_the_lqr_gain(AB):
    K, _ = lqr(*AB, Q, R)
    syn = synthesize_cost(*AB, K)
    for M in (syn.Q, syn.R, syn.P_T):
        _assert_pd(M)
    K2, P2 = lqr(*AB, syn.Q, syn.R)
    np.testing.assert_allclose(K2, K, atol=1e-8)
    np.testing.assert_allclose(P2, syn.P_T, rtol=1e-6, atol=1e-8)
    # eq. 4 holds: B'P_T = -R K
    np.testing.assert_allclose(AB[1].T @ syn.P_T, -syn.R @ K, atol=1e-10)


def test_inverse_optimality_of_a_pole_placement_gain(AB):
    K = -scipy.signal.place_poles(*AB, (-1, -1.5, -2, -2.5, -3, -3.5)).gain_matrix
    syn = synthesize_cost(*AB, K)
    K2, _ = lqr(*AB, syn.Q, syn.R)
    np.testing.assert_allclose(K2, K, atol=1e-8)


def test_slow_poles_are_not_optimal_for_any_cost(AB):
    K = -scipy.signal.place_poles(*AB, (-0.5, -0.6, -0.7, -0.8, -0.9, -1.0)).gain_matrix
    with pytest.raises(NotOptimalError, match="K is not optimal for any quadratic cost"):
        synthesize_cost(*AB, K)


def test_destabilizing_gain_is_not_optimal(AB):
    with pytest.raises(NotOptimalError, match="A \\+ B K is not stable"):
        synthesize_cost(*AB, np.zeros((2, 6)))


def test_bad_shapes_and_weights(AB):
    with pytest.raises(ValueError, match=r"shapes A \(6, 6\), B \(6, 2\), K \(2, 5\)"):
        synthesize_cost(*AB, np.zeros((2, 5)))
    with pytest.raises(ValueError, match="R must be positive definite"):
        lqr(*AB, Q, -R)
    with pytest.raises(ValueError, match=r"dt=0 s must be finite and > 0"):
        zoh(*AB, 0)
