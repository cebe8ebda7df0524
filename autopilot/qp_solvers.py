"""The RHC's QP solvers: OSQP (every tick) and DAQP on the condensed QP (the hard ticks).

Pure (no I/O, no clock). :class:`OsqpBackend` is the one place that touches OSQP: set up once
(``osqp.OSQP().setup``) with the layout's fixed sparsity, then per tick its matrix values, its
bounds and its warm start are updated and it solves (OSQP's own Python interface for the set-up
and settings; per tick its extension object, whose ``update_data_*``/``warm_start``/``solve`` the
wrapper calls, without the wrapper's clipping, derivative cache and info namespace: issue 15's
profile, 6% of a tick). :class:`HardSolver` condenses the QP onto the forces and slacks and
solves it by DAQP's active-set method (:mod:`rhcflight.autopilot.condensed`), then maps DAQP's
multipliers back to OSQP's rows so that OSQP resumes from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import osqp

from .condensed import CondensedQp
from .qp_layout import QpLayout

__all__ = ["OsqpBackend", "OsqpResult", "HardSolver", "FixedQp", "SOLVED", "HARD_STATUSES"]

SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
#: OSQP statuses the hard solver takes over from: the iteration cap and inaccurate answers (a time
#: limit is the controller's budget, not OSQP's difficulty: that tick falls back at once).
HARD_STATUSES = frozenset(int(s) for s in (osqp.SolverStatus.OSQP_MAX_ITER_REACHED,
                                           osqp.SolverStatus.OSQP_SOLVED_INACCURATE))
_OSQP_INFTY = osqp.constant("OSQP_INFTY")
_INACCURATE = int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
_MAX_ITER = int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED)


@dataclass(frozen=True)
class OsqpResult:
    """One OSQP solve: ``status`` (its text), ``status_val``, ``x`` (its solution vector, OSQP's
    own buffer: read before the next solve), ``iterations``; ``ok``: solved and finite."""

    status: str
    status_val: int
    x: np.ndarray
    iterations: int

    @property
    def ok(self) -> bool:
        return self.status_val == SOLVED and math.isfinite(np.add.reduce(self.x))  # a sum: NaN or inf if any is

    @property
    def usable(self) -> bool:
        """Solved, or solved to a looser accuracy than asked, and finite (a plan to fly)."""
        return (self.status_val == SOLVED or self.status_val == _INACCURATE) and math.isfinite(np.add.reduce(self.x))

    @property
    def hard(self) -> bool:
        """Not finished within its cap (or inaccurate): a QP for the hard solver."""
        return self.status_val in HARD_STATUSES


class OsqpBackend:
    """OSQP on the layout's QP, set up once (see the module docstring).

    Parameters
    ----------
    layout : QpLayout
    P, A : the initial cost and constraint values (block order)
    q : ndarray
        The linear cost (the slacks' weight).
    max_iter, eps_abs, eps_rel, check_termination, scaling : OSQP's settings
    time_limit : float or None
        OSQP's own timer, s (the controller's time budget).
    """

    def __init__(self, layout: QpLayout, P, A, q, *, max_iter: int, eps_abs: float, eps_rel: float,
                 check_termination: int, scaling: int, time_limit: float | None = None):
        self.layout = layout
        kw = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, check_termination=check_termination,
                  scaling=scaling, polishing=False, warm_starting=True, verbose=False)
        if time_limit is not None:
            kw["time_limit"] = time_limit
        self.max_iter = max_iter
        self._solver = osqp.OSQP()
        self._solver.setup(layout.P(P), q, layout.A(A), layout.l, layout.u, **kw)
        # osqp 1.x's layout (pinned <2 in pyproject.toml): the extension object the wrapper drives
        self._ext = self._solver._solver
        self._lb, self._ub = np.empty_like(layout.l), np.empty_like(layout.u)

    def set_limits(self, *, max_iter: int | None = None, time_limit: float | None = None) -> None:
        """OSQP's iteration cap (kept as the one outside retries) or its time limit, from the next
        solve on."""
        kw = {}
        if max_iter is not None:
            kw["max_iter"] = self.max_iter = int(max_iter)
        if time_limit is not None:
            kw["time_limit"] = float(time_limit)
        if kw:
            self._solver.update_settings(**kw)

    def update_cost(self, P_osqp, l, u) -> None:
        """A new circle: the cost's values (OSQP's order) and the bounds (wrapper's path: rare)."""
        self._solver.update(Px=P_osqp, l=l, u=u)

    def update_constraints(self, A_osqp) -> None:
        """New constraint values (OSQP's order) through the wrapper (a new LTI circle: rare)."""
        self._solver.update(Ax=A_osqp)

    def update_model(self, A_x) -> None:
        """This tick's constraint values (OSQP's order; the LTV model), refactorized by OSQP."""
        self._ext.update_data_mat(P_x=None, P_i=None, A_x=A_x, A_i=None)

    def update_bounds(self, x0) -> None:
        """The layout's bounds and the warm start ``x0`` into OSQP (the multipliers stay the last
        solve's, OSQP's or the hard solver's)."""
        # OSQP's infinity is 1e30 (the wrapper's clipping, done here into our own buffers)
        np.maximum(self.layout.l, -_OSQP_INFTY, out=self._lb)
        np.minimum(self.layout.u, _OSQP_INFTY, out=self._ub)
        ext = self._ext
        ext.update_data_vec(q=None, l=self._lb, u=self._ub)
        # after the matrix: a matrix update rescales, and the warm start is scaled by the new scaling
        ext.warm_start(x0, None)

    def solve(self, max_iter: int | None = None) -> OsqpResult:
        """Solve the QP as it stands; ``max_iter`` caps this solve only (a hold's retry)."""
        if max_iter is not None:
            self._solver.update_settings(max_iter=max_iter)
        self._ext.solve()
        if max_iter is not None:
            self._solver.update_settings(max_iter=self.max_iter)
        info = self._ext.info
        return OsqpResult(info.status, info.status_val, self._ext.solution.x, info.iter)

    def warm_start(self, x, y) -> None:
        """Primal ``x`` and dual ``y`` to start the next solve from."""
        self._ext.warm_start(x, y)


class HardSolver:
    """The hard ticks' exact solver: the QP condensed onto the forces and slacks, DAQP.

    Parameters
    ----------
    layout : QpLayout
    Qd, Rd, P_T, slack_weight, slack_quadratic : the cost
    condense, costates : the condensing and the costates (compiled or numpy; they agree)
    """

    def __init__(self, layout: QpLayout, Qd, Rd, P_T, slack_weight: float, slack_quadratic: float, condense,
                 costates):
        self.layout = layout
        self._Qd = np.ascontiguousarray(Qd, dtype=float)
        self.P_T = P_T
        # built here, not at the first hard tick (daqp's import alone took 57 ms of a sweep's tick)
        self._qp = CondensedQp(Qd, Rd, P_T, slack_weight, slack_quadratic, layout.N)
        self._condense, self._costates = condense, costates

    def solve(self, e0, Ad, Bd, c, rate: bool):
        """The layout's QP with the model ``(Ad, Bd, c)`` of every node: ``(x, y)`` (OSQP's layout:
        the solution and the sparse QP's multipliers) or None."""
        lay = self.layout
        N = lay.N
        G, h = self._condense(Ad, Bd, c, e0)
        l, u = lay.l, lay.u
        f = lay.forces
        rate_rows = None
        if rate:
            r = lay.row_rate
            rate_rows = (l[r:r + 2], u[r:r + 2], u[r + 2])
        fences = None
        if lay.n_fence:
            rows = slice(lay.row_fence, lay.row_fence + lay.n_fence * N)
            fences = (lay.fence_grad, l[rows].reshape(lay.n_fence, N))
        vs = self._qp.solve(G, h, l[f], u[f], l[lay.row_rlo], u[lay.row_rhi], rate_rows, fences)
        if vs is None:
            return None
        v, s = vs
        x = np.concatenate([e0, (G.reshape(6 * N, 2 * N) @ v + h.ravel()), v, s])
        return x, self.duals(x, Ad, self._qp.multipliers, rate)

    def duals(self, x, Ad, lam, rate: bool) -> np.ndarray:
        """OSQP's multipliers ``y`` (its rows' order) of the sparse QP at the solution ``x``, from
        the condensed QP's ``lam`` (DAQP's: the force and slack bounds, the floor rows, the rate
        rows; the same multipliers, elimination leaves them as they are).

        Notes
        -----
        The equality rows' multipliers follow from stationarity in the states, backwards from
        ``d_N`` (:func:`rhcflight.autopilot.condensed.costates`). Signs as OSQP's and DAQP's: < 0
        on an active lower bound.
        """
        lay = self.layout
        N = lay.N
        y = np.zeros(lay.m)
        nv = 2 * N
        y[lay.row_force:lay.row_force + nv] = lam[:nv]
        y[lay.row_slack:lay.row_slack + N] = lam[nv:nv + N]
        lo, hi = lam[nv + N:nv + 2 * N], lam[nv + 2 * N:nv + 3 * N]
        y[lay.row_rlo:lay.row_rlo + N] = lo
        y[lay.row_rhi:lay.row_rhi + N] = hi
        q = nv + 3 * N
        if rate:
            y[lay.row_rate:lay.row_rate + nv] = lam[q:q + nv]
            q += nv
        # the floor rows act on d_{k+1}[0], a fence's on d_{k+1}[0], d_{k+1}[1] through its gradient
        phi = np.zeros((N, 6))
        phi[:, 0] = lo + hi
        if lay.n_fence:
            lf = lam[q:q + lay.n_fence * N]
            y[lay.row_fence:lay.row_fence + lay.n_fence * N] = lf
            phi[:, :2] += np.einsum("jk,jki->ki", lf.reshape(lay.n_fence, N), lay.fence_grad)
        mu, y[:6] = self._costates(Ad, x[:lay.nx].reshape(N + 1, 6), self._Qd, self.P_T, phi)
        y[lay.row_dyn:lay.row_dyn + 6 * N] = mu.ravel()
        return y


class FixedQp:
    """OSQP on a QP whose matrices never change, only its bounds (the compensator's LTI RHC,
    :mod:`rhcflight.autopilot.compensated_rhc`): set up once, ``solve(l, u)`` per tick, warm
    started, polished (its first move is compared with a linear law to 1e-6).

    ``time_limit`` (s): OSQP's own timer, the flight's budget; a solve over it is a failed one
    (the controller falls back). ``loose``, given, is a looser tolerance ``(eps_abs, eps_rel)``: a
    solve that reaches the iteration cap short of the set ones goes on from where it stopped to the loose ones (OSQP's
    own test, not ours), and what it finds is reported SOLVED_INACCURATE (usable). A lead-lag
    design's synthesized cost spans five decades: one of its ticks on Example 2 stopped at the cap
    with residuals of 3e-5 and 3e-4 against the tight 1e-6.
    """

    def __init__(self, P, q, A, l, u, *, eps_abs: float, eps_rel: float, max_iter: int,
                 loose: tuple[float, float] | None = None, time_limit: float | None = None):
        self._solver = osqp.OSQP()
        kw = {} if time_limit is None else {"time_limit": float(time_limit)}  # the flight's budget, s (OSQP's timer)
        self._solver.setup(P, q, A, self._finite(l), self._finite(u), eps_abs=eps_abs, eps_rel=eps_rel,
                           max_iter=max_iter, polishing=True, warm_starting=True, verbose=False, **kw)
        self._tight, self._loose = (eps_abs, eps_rel), loose

    @staticmethod
    def _finite(b) -> np.ndarray:
        return np.clip(np.asarray(b, dtype=float), -_OSQP_INFTY, _OSQP_INFTY)  # OSQP's own infinity

    def solve(self, l, u, Ax=None, q=None) -> OsqpResult:
        """Solve with the bounds ``l, u`` (and, given, the constraint matrix's values ``Ax`` in its
        CSC order: the same sparsity; the linear cost ``q``)."""
        extra = {} if Ax is None else {"Ax": Ax}
        if q is not None:
            extra["q"] = q
        self._solver.update(l=self._finite(l), u=self._finite(u), **extra)
        r = self._solver.solve(raise_error=False)  # a failed solve is a status here, not an exception
        if self._loose is not None and int(r.info.status_val) == _MAX_ITER:
            self._solver.update_settings(eps_abs=self._loose[0], eps_rel=self._loose[1])
            r2 = self._solver.solve(raise_error=False)  # warm: from where the first stopped
            self._solver.update_settings(eps_abs=self._tight[0], eps_rel=self._tight[1])
            if int(r2.info.status_val) == SOLVED:
                return OsqpResult("solved to the flight's tolerance", _INACCURATE, r2.x,
                                  int(r.info.iter) + int(r2.info.iter))
        return OsqpResult(r.info.status, int(r.info.status_val), r.x, int(r.info.iter))
