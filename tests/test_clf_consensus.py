"""Theorem 1 (Sontag's formula, finite-horizon inverse optimality) and consensus (eqs. 12-16)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rhcflight.autopilot import consensus as cs
from rhcflight.autopilot.clf import SontagController
from rhcflight.common.reference import linearize_polar, reference_circle
from rhcflight.autopilot.synthesis import lqr


def _linear_system():
    A, B = linearize_polar(reference_circle(2.0, 0.7))
    _, P = lqr(A, B, np.diag([1, 1, 1, 10, 10, 1.0]), np.eye(2))
    return dict(f=lambda x: A @ x, g=lambda x: B, V=lambda x: x @ P @ x, grad_V=lambda x: 2 * P @ x), \
        np.array([0.3, -0.2, 0.4, 0.0, 0.1, -0.3])


def _nonlinear_system():
    # x1' = -x1 + x1^2 x2, x2' = u; V = (x1^2 + x2^2)/2 is a CLF (L_gV = x2 = 0 => L_fV = -x1^2 < 0)
    return dict(f=lambda x: np.array([-x[0] + x[0] ** 2 * x[1], 0.0]), g=lambda x: np.array([[0.0], [1.0]]),
                V=lambda x: 0.5 * (x @ x), grad_V=lambda x: np.asarray(x, dtype=float)), np.array([1.2, 0.8])


@pytest.mark.parametrize("system", [_linear_system, _nonlinear_system])
@pytest.mark.parametrize("gamma", [1.0, 2.0, 5.0])
def test_theorem1_value_equals_cost_along_the_closed_loop(system, gamma):
    sysd, x0 = system()
    k = SontagController(gamma=gamma, **sysd)
    n = x0.size

    def rhs(t, y):
        x = y[:n]
        u = k.control(x)
        return np.r_[k.closed_loop(x), k.running_cost(x, u)]

    T = 3.0
    sol = solve_ivp(rhs, (0, T), np.r_[x0, 0.0], rtol=1e-11, atol=1e-12, dense_output=True)
    xT, J_int = sol.y[:n, -1], sol.y[n, -1]
    J = J_int + k.V(xT)
    assert J == pytest.approx(k.V(x0), rel=1e-4)
    # V decreases along the trajectory
    for t in np.linspace(0, T, 60):
        x = sol.sol(t)[:n]
        if np.linalg.norm(x) > 1e-6:
            assert k.V_dot(x, k.control(x)) < 0


@pytest.mark.parametrize("gamma", [0.5, 0.75, 1.0, 3.0])
def test_vdot_negative_for_gamma_at_least_one_half(gamma):
    sysd, _ = _nonlinear_system()
    k = SontagController(gamma=gamma, **sysd)
    rng = np.random.default_rng(4)
    for x in rng.normal(scale=2.0, size=(500, 2)):
        assert k.V_dot(x, k.control(x)) < 0


def test_sontag_bad_gamma():
    sysd, _ = _nonlinear_system()
    with pytest.raises(ValueError, match="gamma=0 must be finite and > 0"):
        SontagController(gamma=0, **sysd)


GRAPH_KINDS = ["ring", "path", "complete", "star", "random"]


@pytest.mark.parametrize("kind", GRAPH_KINDS)
def test_linear_consensus_converges_to_the_average_with_cost_theta0_L_theta0(kind):
    A = cs.graph(kind, 6, seed=2)
    assert cs.is_connected(A)
    L = cs.laplacian(A)
    theta0 = np.random.default_rng(1).uniform(-2, 2, 6)
    T = 80.0  # the path graph's algebraic connectivity is only 0.27
    sol = solve_ivp(lambda t, th: cs.linear_alignment(L, th), (0, T), theta0, rtol=1e-11, atol=1e-12,
                    t_eval=np.linspace(0, T, 80001))
    assert np.allclose(sol.y[:, -1], theta0.mean(), atol=1e-6)
    th = sol.y.T
    om = np.array([cs.linear_alignment(L, x) for x in th])
    assert cs.alignment_cost(L, sol.t, th, om) == pytest.approx(theta0 @ L @ theta0, rel=1e-4)


@pytest.mark.parametrize("kind", GRAPH_KINDS)
def test_bounded_consensus_respects_the_degree_bound_and_converges(kind):
    A = cs.graph(kind, 5, seed=3)
    deg = cs.degrees(A)
    theta0 = np.array([3.0, -2.5, 1.0, 0.2, -4.0])
    sol = solve_ivp(lambda t, th: cs.bounded_alignment(A, th), (0, 80.0), theta0, rtol=1e-10, atol=1e-12,
                    t_eval=np.linspace(0, 80.0, 801))
    for th in sol.y.T:
        assert np.all(np.abs(cs.bounded_alignment(A, th)) <= deg + 1e-12)
    assert np.ptp(sol.y[:, -1]) < 1e-3
    assert sol.y[:, -1].mean() == pytest.approx(theta0.mean(), abs=1e-6)  # the sum is invariant
    # omega = -grad V_b
    th = np.array([0.3, -1.0, 2.0, 0.0, 0.7])
    h = 1e-6
    grad = np.array([(cs.V_bounded(A, th + h * e) - cs.V_bounded(A, th - h * e)) / (2 * h) for e in np.eye(5)])
    np.testing.assert_allclose(cs.bounded_alignment(A, th), -grad, atol=1e-7)


def test_graphs_and_laplacians():
    L = cs.laplacian(cs.ring(4))
    np.testing.assert_array_equal(np.diag(L), [2, 2, 2, 2])
    assert np.allclose(L @ np.ones(4), 0)
    assert cs.neighbours(cs.star(4), 0) == [1, 2, 3]
    np.testing.assert_array_equal(cs.random_connected(7, seed=5), cs.random_connected(7, seed=5))
    with pytest.raises(ValueError, match="graph 'tree' must be one of"):
        cs.graph("tree", 3)
    with pytest.raises(ValueError, match="n >= 2"):
        cs.ring(1)
    with pytest.raises(ValueError, match="symmetric"):
        cs.laplacian(np.array([[0, 1], [0, 0]]))
