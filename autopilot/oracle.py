"""An optimal-control oracle: the whole-window open-loop optimum of a tracking flight (CasADi + IPOPT).

The oracle answers "how good could any controller be on this flight?": it solves one nonlinear
program over the whole window for the forces, with the true vehicle's eq. 17, the fan limits and
the floor as constraints, from several starts, and returns the best. ``rhc-optimum`` flies its
forces open-loop on the true plant and prints the flight summary, so the RHC's cost can be put
against the optimum's on the very same metric.

The NLP (multiple shooting, piecewise-constant forces on steps of ``h``):

.. math::
    \\min_{Z_k, U_k} \\sum_{k=0}^{N-1} \\int_{t_k}^{t_k + h} e'Qe + (U_k - U_r)'R(U_k - U_r)\\,dt
    \\quad \\text{s.t.}\\quad Z_0 = z_0,\\; Z_{k+1} = \\Phi_h(Z_k, U_k),\\;
    0 \\le U_k \\le f_{max},\\; r_{min} \\le r_k \\le r_{max}\\; (k \\ge 1),

with ``Phi_h`` one RK4 step of eq. 17 (the RHC's own discretization,
:func:`rhcflight.autopilot.prediction.rk4_step`), the integral by the same RK4 on the cost as an extra
state, and ``e = Z - Z_r - 2 pi m_k`` where the integers ``m_k`` put node ``k``'s ``beta`` and
``theta`` errors on the branch nearest the iterate (``angle_cost="wrapped"``: the summary's
wrapped metric at every node; the branches are re-chosen from each solution and the NLP solved
again until they stay put) or on the initial error's branch for the whole window
(``"continuous"``). The floor is a constraint at the nodes only: between nodes the true plant
may dip below it (the flight summary measures by how much).

CasADi is an optional dependency (``pip install -e '.[optimum]'``; its wheel ships IPOPT): it is
imported when a problem is built, not with this module.

References
----------
J. A. E. Andersson et al., "CasADi: a software framework for nonlinear optimization and optimal
control", Math. Prog. Comp. 11 (2019). A. Waechter, L. T. Biegler, "On the implementation of an
interior-point filter line-search algorithm for large-scale nonlinear programming", Math. Prog.
106 (2006). H. G. Bock, K. J. Plitt, "A multiple shooting algorithm for direct solution of
optimal control problems", IFAC 1984.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .control import ControlOutput, Mode
from rhcflight.common.reference import ReferenceCircle
from rhcflight.common.vehicle import VehicleParams

__all__ = ["OracleProblem", "OracleSolution", "solve_window", "turn_starts", "OpenLoopForces", "polar_rates_casadi",
           "BEST_TOL"]

_TWO_PI = 2.0 * math.pi
#: Two starts reached the same optimum when their objectives differ by less than this, relative.
BEST_TOL = 1e-5


@dataclass(frozen=True)
class OracleProblem:
    """One whole-window tracking problem.

    Attributes
    ----------
    circle : ReferenceCircle
        The reference (its trim forces are ``U_r``).
    z0 : tuple of 6 floats
        Polar state at ``t = 0``.
    params : VehicleParams
        The vehicle the NLP predicts with (the oracle knows the true plant).
    window_s : float
        Length of the window, s (a whole number of steps ``h``).
    h : float
        Step of the piecewise-constant forces and of the RK4 discretization, s.
    Q, R : array_like
        Stage weights (6 x 6 and 2 x 2).
    angle_cost : {"wrapped", "continuous"}
    floor_margin : float
        Tightening of the floor at the nodes, m.
    terminal : tuple of tuples, optional
        A terminal weight ``P`` (6 x 6): ``+ e_n' P e_n`` (for a receding-horizon check).
    fan_gain : tuple of 2 floats
        The true force over the commanded, starboard and port (the plant's ``fan_gain``).
    force : tuple of 2 floats
        A constant external force on the body, floor frame, N (``disturbance_force_n``).
    torque : float
        A constant external torque, N m (``disturbance_torque_nm``).
    keepouts : tuple of (x, y, radius)
        Keep-out discs (floor frame, m), kept at the nodes as the floor is (common/fences.py).
    inclusion : (x, y, radius) or None
        The inclusion circle, kept at the nodes.
    """

    circle: ReferenceCircle
    z0: tuple
    params: VehicleParams
    window_s: float
    h: float
    Q: np.ndarray
    R: np.ndarray
    angle_cost: str = "wrapped"
    floor_margin: float = 0.0
    terminal: tuple | None = None
    fan_gain: tuple = (1.0, 1.0)
    force: tuple = (0.0, 0.0)
    torque: float = 0.0
    keepouts: tuple = ()
    inclusion: tuple | None = None

    def __post_init__(self) -> None:
        n = self.window_s / self.h
        if not (self.h > 0 and abs(n - round(n)) < 1e-6 and round(n) >= 1):
            raise ValueError(f"window_s={self.window_s} s must be a whole number (>= 1) of steps h={self.h} s")
        if np.shape(self.Q) != (6, 6) or np.shape(self.R) != (2, 2):
            raise ValueError(f"Q must be 6 x 6 and R 2 x 2 (got {np.shape(self.Q)} and {np.shape(self.R)})")
        if self.angle_cost not in ("wrapped", "continuous"):
            raise ValueError(f"angle_cost={self.angle_cost!r} must be 'wrapped' or 'continuous'")

    @property
    def n(self) -> int:
        return int(round(self.window_s / self.h))

    def reference(self) -> np.ndarray:
        """``Z_r`` at the nodes, shape ``(n + 1, 6)``."""
        return self.circle.state(self.h * np.arange(self.n + 1))


@dataclass(frozen=True)
class OracleSolution:
    """The best of the starts.

    Attributes
    ----------
    forces : ndarray, shape (n, 2)
        Optimal piecewise-constant forces, N.
    states : ndarray, shape (n + 1, 6)
        The NLP's polar states at the nodes.
    objective : float
        The NLP's objective (the cost integral over the window).
    best_start : int
        Index of the start that gave it.
    objectives : list of float or None
        Each start's objective (None where IPOPT did not succeed).
    converged : int
        Starts from which IPOPT succeeded.
    reached_best : int
        Starts whose objective came within :data:`BEST_TOL` (relative) of the best: one alone
        says the best basin is hard to find, and another start may find a better one.
    """

    forces: np.ndarray
    states: np.ndarray
    objective: float
    best_start: int
    objectives: list
    converged: int = 0
    reached_best: int = 0


def _branches(problem: OracleProblem, Z: np.ndarray, Zr: np.ndarray) -> np.ndarray:
    """``m_k`` (shape ``(n, 2)``): the 2 pi branch of each node's beta and theta errors."""
    if problem.angle_cost == "continuous":
        m0 = np.round((Z[0, 1:3] - Zr[0, 1:3]) / _TWO_PI)
        return np.tile(m0, (problem.n, 1))
    return np.round((Z[:-1, 1:3] - Zr[:-1, 1:3]) / _TWO_PI)


def polar_rates_casadi(z, u, p: VehicleParams, fan_gain=(1.0, 1.0), force=(0.0, 0.0), torque: float = 0.0):
    """Eq. 17 on CasADi symbols (or numbers), written as
    :func:`rhcflight.common.vehicle.polar_rates_and_jacobian` writes it (tested equal), with the
    true plant's fan gains, a floor-frame force ``(F_x, F_y)`` (N) and a torque (N m) as the SITL
    applies them (:class:`rhcflight.sitl.plant.Plant`; tested equal)."""
    import casadi as ca

    r, b, th, rd, bd, thd = (z[i] for i in range(6))
    us, up = fan_gain[0] * u[0], fan_gain[1] * u[1]
    F = us + up
    # the floor-frame force's radial and tangential parts (per unit mass)
    fr = (force[0] * ca.cos(b) + force[1] * ca.sin(b)) / p.m
    ft = (-force[0] * ca.sin(b) + force[1] * ca.cos(b)) / p.m
    return ca.vertcat(rd, bd, thd,
                      r * bd ** 2 + (-p.eta * rd + F * ca.cos(th - b)) / p.m + fr,
                      (-p.eta * r * bd + F * ca.sin(th - b)) / (p.m * r) - 2.0 * rd * bd / r + ft / r,
                      (-p.psi * thd + (us - up) * p.r_J + torque) / p.J)


def _reference_casadi(c: ReferenceCircle, t, m):
    """``Z_r(t)`` (eq. 19) with ``beta`` and ``theta`` on the branches ``m = (m_beta, m_theta)``."""
    import casadi as ca

    return ca.vertcat(c.rho, c.xi * t + c.beta0 + _TWO_PI * m[0], c.xi * t + c.theta0 + _TWO_PI * m[1],
                      0.0, c.xi, c.xi)


def _build(problem: OracleProblem, with_solver: bool = True):
    """The NLP as a CasADi ``nlpsol`` with the branch integers ``m`` as parameters, its bounds,
    and the plant's RK4 step ``plant(z, u)`` (``(None, None, plant)`` without the solver)."""
    import casadi as ca

    p, n, h = problem.params, problem.n, problem.h
    Q, R = ca.DM(np.asarray(problem.Q, dtype=float)), ca.DM(np.asarray(problem.R, dtype=float))
    Ur = ca.DM(problem.circle.trim_forces)
    c = problem.circle

    z, u, t, m = ca.SX.sym("z", 6), ca.SX.sym("u", 2), ca.SX.sym("t"), ca.SX.sym("m", 2)

    def f(z, u):
        return polar_rates_casadi(z, u, p, problem.fan_gain, problem.force, problem.torque)

    def running(z, u, t):
        e, v = z - _reference_casadi(c, t, m), u - Ur
        return ca.mtimes([e.T, Q, e]) + ca.mtimes([v.T, R, v])

    k1, q1 = f(z, u), running(z, u, t)
    k2, q2 = f(z + 0.5 * h * k1, u), running(z + 0.5 * h * k1, u, t + 0.5 * h)
    k3, q3 = f(z + 0.5 * h * k2, u), running(z + 0.5 * h * k2, u, t + 0.5 * h)
    k4, q4 = f(z + h * k3, u), running(z + h * k3, u, t + h)
    step = ca.Function("step", [z, u, t, m], [z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4),
                                               h / 6 * (q1 + 2 * q2 + 2 * q3 + q4)])
    plant = ca.Function("plant", [z, u], [z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    if not with_solver:
        return None, None, plant
    steps = step.map(n, "serial")

    Zv, Uv = ca.SX.sym("Z", 6, n + 1), ca.SX.sym("U", 2, n)
    M = ca.SX.sym("M", 2, n)
    tk = ca.DM(h * np.arange(n)).T
    Znext, q = steps(Zv[:, :n], Uv, tk, M)
    g = ca.vertcat(ca.vec(Zv[:, 1:] - Znext), ca.vec(Zv[0, 1:]))
    g_fence, fence_lo, fence_hi = _fence_constraints(problem, Zv, n)
    g = ca.vertcat(g, *g_fence)
    J = ca.sum2(q)
    if problem.terminal is not None:
        e_n = Zv[:, n] - _reference_casadi(c, h * n, M[:, n - 1])
        J = J + ca.mtimes([e_n.T, ca.DM(np.asarray(problem.terminal)), e_n])
    x = ca.vertcat(ca.vec(Zv), ca.vec(Uv))
    solver = ca.nlpsol("oracle", "ipopt", {"x": x, "f": J, "g": g, "p": ca.vec(M)},
                       {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.max_iter": 3000,
                        "ipopt.tol": 1e-9, "ipopt.acceptable_tol": 1e-6})
    # bounds: Z_0 fixed, fans [0, f_max], the floor at nodes 1..n
    lbx = np.full((6, n + 1), -np.inf)
    ubx = np.full((6, n + 1), np.inf)
    lbx[:, 0] = ubx[:, 0] = problem.z0
    lbx[0, 1:] = 0.1 * p.r_min  # keeps 1/r away from the origin even while infeasible
    lbu, ubu = np.zeros((2, n)), np.full((2, n), p.f_max)
    bounds = {
        "lbx": np.concatenate([lbx.ravel(order="F"), lbu.ravel(order="F")]),
        "ubx": np.concatenate([ubx.ravel(order="F"), ubu.ravel(order="F")]),
        "lbg": np.concatenate([np.zeros(6 * n), np.full(n, p.r_min + problem.floor_margin), *fence_lo]),
        "ubg": np.concatenate([np.zeros(6 * n), np.full(n, p.r_max - problem.floor_margin), *fence_hi]),
    }
    return solver, bounds, plant


def _fence_constraints(problem: OracleProblem, Zv, n: int):
    """The fences at nodes 1..n: ``(g, lo, hi)`` lists, the squared distance to each centre at
    least ``(R + margin)^2`` (at most ``(R - margin)^2`` for the inclusion circle)."""
    import casadi as ca

    xs, ys = Zv[0, 1:] * ca.cos(Zv[1, 1:]), Zv[0, 1:] * ca.sin(Zv[1, 1:])
    g, lo, hi = [], [], []
    for cx, cy, rad in problem.keepouts:
        g.append(ca.vec((xs - cx) ** 2 + (ys - cy) ** 2))
        lo.append(np.full(n, (rad + problem.floor_margin) ** 2))
        hi.append(np.full(n, np.inf))
    if problem.inclusion is not None:
        cx, cy, rad = problem.inclusion
        g.append(ca.vec((xs - cx) ** 2 + (ys - cy) ** 2))
        lo.append(np.zeros(n))
        hi.append(np.full(n, max(rad - problem.floor_margin, 0.0) ** 2))
    return g, lo, hi


def _rollout(problem: OracleProblem, plant, U: np.ndarray) -> np.ndarray:
    """The states at the nodes of the forces ``U`` flown on the problem's plant (``r`` kept
    above a tenth of the obstacle's radius, as the NLP's bounds keep it)."""
    Z = np.empty((problem.n + 1, 6))
    Z[0] = problem.z0
    r_low = 0.1 * problem.params.r_min
    for k in range(problem.n):
        Z[k + 1] = np.asarray(plant(Z[k], U[k])).ravel()
        Z[k + 1, 0] = max(Z[k + 1, 0], r_low)
    return Z


def turn_starts(problem: OracleProblem, turns=(-1, 0, 1), settle_s: float = 5.0) -> list[tuple]:
    """Starts that wind each way: state trajectories ``Z_k = Z_r(t_k) + (1 - t_k / settle_s)^+ e_0``
    with the initial error ``e_0`` taken ``2 pi a`` off its wrapped value in ``beta`` and ``2 pi
    b`` in ``theta``, one per ``(a, b)`` in ``turns x turns`` (9 by default), the forces the trim:
    ``(Z, U)`` pairs, which IPOPT starts from as they are (multiple shooting: the defects close as
    it iterates).

    A local method from the RHC's own flight finds the RHC's way round; these go round the obstacle
    either way and turn the heading either way (issue 25: the optimum of a start pointing at the
    obstacle was reached only from a start turning the other way). State guesses, not closed
    loops: the saturated LQR flown from far-off starts leaves the floor (Example 2's does), and a
    start through the wall is one IPOPT fails from."""
    Zr = problem.reference()
    z0 = np.asarray(problem.z0, dtype=float)
    e0 = z0 - Zr[0]
    e0[1:3] -= _TWO_PI * np.round(e0[1:3] / _TWO_PI)  # wrapped
    t = problem.h * np.arange(problem.n + 1)
    fade = np.clip(1.0 - t / settle_s, 0.0, None)[:, None]
    U = np.tile(problem.circle.trim_forces, (problem.n, 1))
    starts = []
    for a in turns:
        for b in turns:
            e = e0 + _TWO_PI * np.array([0.0, a, b, 0.0, 0.0, 0.0])
            Z = Zr + fade * e
            Z[:, 3:] = np.gradient(Z[:, :3], problem.h, axis=0)  # the rates the guess moves with
            Z[0] = z0
            starts.append((Z, U.copy()))
    return starts


def _solve_from(problem: OracleProblem, solver, bounds, plant, U0: np.ndarray, max_rounds: int = 6):
    """IPOPT from the forces ``U0`` (their rollout the states) or from a ``(Z, U)`` pair; branches
    re-chosen until they stay put. ``(U, Z, J)`` or None."""
    n, p = problem.n, problem.params
    Zr = problem.reference()
    if isinstance(U0, tuple):
        Z, U = (np.array(v, dtype=float) for v in U0)
        U = np.clip(U, 0.0, p.f_max)
    else:
        U = np.clip(np.asarray(U0, dtype=float), 0.0, p.f_max)
        Z = _rollout(problem, plant, U)
    m = _branches(problem, Z, Zr)
    best = None
    for _ in range(max_rounds):
        x0 = np.concatenate([Z.T.ravel(order="F"), U.T.ravel(order="F")])
        sol = solver(x0=x0, p=m.T.ravel(order="F"), **bounds)
        if not solver.stats()["success"]:
            return best
        x = np.asarray(sol["x"]).ravel()
        Z = x[: 6 * (n + 1)].reshape(n + 1, 6)
        U = x[6 * (n + 1):].reshape(n, 2)
        best = (U, Z, float(sol["f"]))
        m_new = _branches(problem, Z, Zr)
        if np.array_equal(m_new, m):
            break
        m = m_new
    return best


def solve_window(problem: OracleProblem, starts: list[np.ndarray]) -> OracleSolution:
    """Solve the window's NLP from each start (forces, shape ``(n, 2)``, or a ``(Z, U)`` pair of
    states ``(n + 1, 6)`` and forces: :func:`turn_starts`); keep the best.

    Raises
    ------
    RuntimeError
        When no start gives a solution (IPOPT failed from every one).
    """
    solver, bounds, plant = _build(problem)
    results = [_solve_from(problem, solver, bounds, plant, U0) for U0 in starts]
    objectives = [None if r is None else r[2] for r in results]
    ok = [i for i, r in enumerate(results) if r is not None]
    if not ok:
        raise RuntimeError(f"IPOPT found no solution from any of the {len(starts)} starts")
    i = min(ok, key=lambda j: results[j][2])
    U, Z, J = results[i]
    reached = sum(1 for j in ok if results[j][2] <= J + BEST_TOL * max(1.0, abs(J)))
    return OracleSolution(forces=U, states=Z, objective=J, best_start=i, objectives=objectives,
                          converged=len(ok), reached_best=reached)


class OpenLoopForces:
    """A 'controller' that flies precomputed piecewise-constant forces (``step(t, Z)`` shape).

    Parameters
    ----------
    forces : array, shape (n, 2)
        One force pair per step of ``h`` from ``t = 0``; after the last one, the last is held.
    h : float
    Q, R : arrays
        The weights the flight's cost is measured with.
    """

    def __init__(self, forces, h: float, Q, R, circle=None):
        self.forces = np.asarray(forces, dtype=float)
        self.h = h
        self.Q, self.R = np.asarray(Q), np.asarray(R)
        self.reference = circle  # the circle the flight's error is taken against

    def step(self, t: float, Z):
        k = min(int(math.floor(t / self.h + 1e-9)), len(self.forces) - 1)
        return ControlOutput(forces=self.forces[k].copy(), mode=Mode.OPEN_LOOP)

    def set_reference(self, circle) -> None:
        raise ValueError("an open-loop flight of precomputed forces cannot change its reference")

    def applied(self, t: float, forces) -> None:
        """Open loop: the forces flown do not change the next ones."""

    PREPARES = False

    def prepare(self, t: float) -> None:
        """Open loop: nothing to build ahead of a tick."""
