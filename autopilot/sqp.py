"""The RHC's plans for the ``update_s`` scheme: an SQP iterated to convergence, line-searched.

Pure. When plans are made only every ``update_s`` seconds (the paper's delta) and flown open-loop
in between, one real-time iteration a plan would not converge; :func:`converge` iterates the QP of
the RHC, globalized for the long open-loop stretch.

Single shooting: the nominal is always the nonlinear rollout of the planned forces, so the plan
flown between updates has no defects; each QP step is taken with a backtracking line search (the
best of steps 1, 1/2, 1/4, 1/8, batched in one rollout) on the objective evaluated on the rollout,
and the iterations stop once no step lowers it or the forces move by less than ``sqp_tol``. Full
steps alone diverge from far-off starts such as Example 2. The problem is not convex: it is solved
from two starts and the better local optimum is kept. Warm, the starts are the previous plan
shifted and the trim forces held; cold, the trim held and the saturated LQR closed loop (the paper
seeds its first optimization with the LQR's forces). From Example 2's start the trim's local
optimum turns the heading the long way round (+3 rad, the short way is -3): with continuous angle
errors that leaves the heading a turn off the reference's, and the flight never converges.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from .plan import NoPlan, Plan
from .prediction import rk4_rollout
from rhcflight.common.fences import fence_excess
from rhcflight.common.vehicle import VehicleParams, wrap_angle

__all__ = ["PlanProblem", "converge", "plan_cost", "floor_excess", "lqr_rollout_forces"]

_LINE_SEARCH = np.array([1.0, 0.5, 0.25, 0.125])


class _Descent(NamedTuple):
    """Where a descent ended: the plan and its objective ``J``."""

    Z: np.ndarray
    U: np.ndarray
    J: float
    ok = True


@dataclass(frozen=True)
class PlanProblem:
    """What the SQP needs of the RHC's problem now (its circle's trim, terminal cost and bias).

    ``solve_qp(Z, e0, Zr0, Zbar, Ubar, u_fixed)`` solves one QP about a nominal: a
    :class:`~rhcflight.autopilot.plan.Plan` or a :class:`~rhcflight.autopilot.plan.NoPlan`;
    ``lqr_law(e)`` is the saturated discrete LQR force of an error.
    """

    N: int
    h: float
    params: VehicleParams
    r_floor: float
    bias: np.ndarray | None
    Qd: np.ndarray
    Rd: np.ndarray
    P_T: np.ndarray
    Ur: np.ndarray
    slack_weight: float
    slack_quadratic: float
    radius_margin: float
    wrapped: bool
    iterations: int
    tol: float
    solve_qp: Callable
    lqr_law: Callable
    keepouts: tuple = ()  # the fences (common/fences.py), kept as the floor is
    inclusion: tuple | None = None
    f_hi: np.ndarray | None = None  # each fan's largest force, N (None: params.f_max for both)
    rollout_fn: Callable = rk4_rollout  # the RK4 rollout: the numpy reference or its compiled twin (kernels.py)

    @property
    def force_limits(self):
        """Each fan's largest force in the plans, N."""
        return self.params.f_max if self.f_hi is None else self.f_hi

    def rollout(self, Z, U):
        return self.rollout_fn(Z, U, self.h, self.params, self.r_floor, self.bias)


def floor_excess(pb: PlanProblem, Z: np.ndarray) -> np.ndarray:
    """How far predicted states ``Z (..., 6)`` lie outside the tightened floor or inside a fence
    grown by the same margin, m (the QP's slack)."""
    p, margin = pb.params, pb.radius_margin
    r = Z[..., 0]
    ex = np.maximum(0.0, np.maximum(p.r_min + margin - r, r - p.r_max + margin))
    if pb.keepouts or pb.inclusion is not None:
        ex = np.maximum(ex, fence_excess(r, Z[..., 1], pb.keepouts, pb.inclusion, margin))
    return ex


def plan_cost(pb: PlanProblem, Zs: np.ndarray, Us: np.ndarray, Zr0: np.ndarray) -> np.ndarray:
    """The QP's objective evaluated on nonlinear rollouts ``Zs (..., N+1, 6)``, ``Us (..., N, 2)``."""
    d = Zs - Zr0
    if pb.wrapped:
        d[..., 1:3] = wrap_angle(d[..., 1:3])
    v = Us - pb.Ur
    s = floor_excess(pb, Zs[..., 1:, :])
    return (np.einsum("...ki,ij,...kj->...", d[..., :-1, :], pb.Qd, d[..., :-1, :])
            + np.einsum("...ki,ij,...kj->...", v, pb.Rd, v)
            + np.einsum("...i,ij,...j->...", d[..., -1, :], pb.P_T, d[..., -1, :])
            + (pb.slack_weight * s + pb.slack_quadratic * s * s).sum(axis=-1))


def lqr_rollout_forces(pb: PlanProblem, Z: np.ndarray, Zr: np.ndarray) -> np.ndarray:
    """The saturated discrete LQR closed loop flown over the horizon from ``Z`` (a cold start for
    :func:`converge`): its forces, shape ``(N, 2)``. Sequential, but only on a cold start."""
    U = np.empty((pb.N, 2))
    z = Z
    for k in range(pb.N):
        d = z - Zr[k]
        if pb.wrapped:
            d[1:3] = wrap_angle(d[1:3])
        U[k] = pb.lqr_law(d)
        z = pb.rollout(z, U[k:k + 1])[1]
    return U


def converge(pb: PlanProblem, Z, e0, Zr0, Ubar, u_fixed, previous_U, lap=None) -> Plan | NoPlan:
    """A new plan (see the module docstring), or the solver's :class:`NoPlan`. ``previous_U`` is
    the stored plan's forces (None: a cold start); ``lap(phase)`` books time."""
    if previous_U is None:
        starts = [Ubar, lqr_rollout_forces(pb, Z, Zr0)]
    else:
        starts = [Ubar, np.tile(pb.Ur, (pb.N, 1))]
    best = None
    for U0 in starts:
        planned = _descend(pb, Z, e0, Zr0, U0, u_fixed, lap)
        if not planned.ok:
            return planned
        if best is None or planned.J < best.J:
            best = planned
    return Plan(best.Z, best.U, float(floor_excess(pb, best.Z[1:]).max()))


def _descend(pb: PlanProblem, Z, e0, Zr0, Ubar, u_fixed, lap) -> _Descent | NoPlan:
    """Line-searched SQP from the forces ``Ubar``."""
    Ubar = np.array(Ubar, dtype=float)
    if u_fixed is not None:
        Ubar[0] = u_fixed
    Zbar = pb.rollout(Z, Ubar)
    J = float(plan_cost(pb, Zbar, Ubar, Zr0))
    steps = _LINE_SEARCH[:, None, None]
    for _ in range(pb.iterations):
        planned = pb.solve_qp(Z, e0, Zr0, Zbar, Ubar, u_fixed)
        if not planned.ok:
            return planned
        Utry = Ubar + steps * (planned.U - Ubar)
        Ztry = pb.rollout(Z, Utry)
        Jtry = plan_cost(pb, Ztry, Utry, Zr0)
        i = int(np.argmin(Jtry))
        if lap is not None:
            lap("linearize")
        if not Jtry[i] < J:
            break  # no step lowers the objective: converged (or stalled) here
        moved = float(np.abs(Utry[i] - Ubar).max())
        Zbar, Ubar, J = Ztry[i], Utry[i], float(Jtry[i])
        if moved <= pb.tol:
            break
    return _Descent(Zbar, Ubar, J)
