"""The RHC's QP on a structured solver: Riccati recursions instead of a sparse LDL'.

Pure (numpy and the compiled loops; no clock). :class:`RiccatiQp` holds the QP's rows in the
stage-wise form of :mod:`rhcflight.autopilot.riccati_loops` and solves it there; it is what
:class:`~rhcflight.autopilot.rhc_qp.RhcQp` calls each tick when ``RhcTuning.qp_solver`` is
``riccati`` (OSQP stays selectable, ``osqp``, and is the reference the tests hold it to).

Notes
-----
The QP (:mod:`rhcflight.autopilot.rhc`) is

.. math::
    \\min \\tfrac12 \\sum_{k<N} (x_k' Q x_k + u_k' R u_k) + \\tfrac12 x_N' P_T x_N
    + \\sum_{k=1}^{N} (w s_k + \\tfrac12 q_s s_k^2)

over ``x_{k+1} = A_k x_k + B_k u_k + c_k``, ``x_0 = e``, with the fans' box on every ``u_k``
(``u_0`` fixed under force continuity) and at each node ``k >= 1`` the rows ``x_k[0] + s_k >=
r_lo``, ``-x_k[0] + s_k >= -r_hi``, ``s_k >= 0`` and one per fence ``g . (x_k[0], x_k[1]) + s_k
>= lo``. Two methods share one Riccati recursion. First an active set (the common case, exact): the
LQ problem for the working set (forces held at a bound, node rows binding at zero slack) is one
recursion, factorized in the preparation phase for the last QP's working set, so the feedback
is a forward pass; a node row enters by its response to a unit multiplier on that factorization
and the rows' Schur complement, a force change by one more recursion. Where a slack must be
positive or the set does not settle, Mehrotra's predictor-corrector interior point: each
iteration's Newton system is the KKT system of an equality-constrained LQ problem whose stage
Hessians carry the rows' ``C' diag(lambda / t) C`` (the slack eliminated node by node), so one
Riccati recursion factorizes it (Rao, Wright and Rawlings; HPIPM's method): ``O(N (n_x^3 +
n_x^2 n_u))`` a factorization, against OSQP's ADMM iterations each a sparse solve with its ``A``
of ``(12 + F) N`` rows. Both have caps (``max_passes``, ``ipm_max_iter``), so a tick's time is
bounded by them.

Not in this form: the force-rate limit between intervals couples consecutive ``u_k`` (the
``auto`` solver flies such QPs on OSQP).

References
----------
C. V. Rao, S. J. Wright, J. B. Rawlings, "Application of interior-point methods to model
predictive control", JOTA 99 (1998); G. Frison, M. Diehl, "HPIPM: a high-performance quadratic
programming framework for model predictive control", IFAC 2020; S. Mehrotra, "On the
implementation of a primal-dual interior point method", SIAM J. Optim. 2 (1992).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["RiccatiQp", "FLOOR_ROWS"]

#: The node rows before the fences': the floor from below, from above, the slack's sign.
FLOOR_ROWS = 3


class RiccatiQp:
    """The QP's rows in the structured solver's form, and its solve.

    Parameters
    ----------
    N : int
        Intervals.
    n_fence : int
        Fences: a row each at every node.
    Qd, Rd, P_T : ndarray
        The stage weights and the terminal cost (``1/2 x' Q x`` convention, as OSQP's ``P``).
    slack_weight, slack_quadratic : float
        ``w`` and ``q_s``.
    tol : float
        The interior point's tolerance on every KKT residual and on the mean complementarity.
    max_iter : int
        Its iteration cap.
    kernels : module
        The compiled loops (:mod:`rhcflight.autopilot.kernels`: ``lq_factor``, ``lq_feedback``,
        ``ipm_solve``).
    mu0 : float
        The interior point's starting complementarity (its rows' ``t`` at least ``sqrt(mu0)``,
        ``lambda = mu0 / t``). 10: on the 31 interior-point QPs of Example 2 (with none, one and
        three fences) and of sweep flights #96, #6, #90 and #127, 13 iterations at the median and
        15 at most, where 1 took 17 and 30 (sweep #96's hardest tick, 1.06 ms of CPU), with no
        QP lost and the first moves as close to a tight solve (5e-7 N at most); 100 lost three.
        (Measured by replaying those QPs, as the controller passed them, through
        ``kernels.ipm_solve`` with 40 iterations.)
    max_passes : int
        The active set's cap on its passes.
    """

    def __init__(self, N: int, n_fence: int, Qd, Rd, P_T, slack_weight: float, slack_quadratic: float,
                 tol: float, max_iter: int, kernels, mu0: float = 10.0, max_passes: int = 16):
        self.N, self.M = N, FLOOR_ROWS + n_fence
        self.Q, self.R = np.ascontiguousarray(Qd, dtype=float), np.ascontiguousarray(Rd, dtype=float)
        self._version = 0  # counts the changes of the rows and costs a factorization depends on
        self.set_terminal(P_T)
        self.w, self.qs = float(slack_weight), float(slack_quadratic)
        self.tol, self.max_iter, self.mu0 = float(tol), int(max_iter), float(mu0)
        self._ipm, self._factor, self._feedback = kernels.ipm_solve, kernels.lq_factor, kernels.lq_feedback
        self.max_passes = int(max_passes)
        self.FIX = np.zeros((N, 2))  # the forces' working set, kept from QP to QP (the guess)
        self.WN = np.zeros((N, self.M))  # the node rows' (at zero slack), kept likewise
        self.UH = np.zeros((N, 2))  # the held forces' values where FIX is 2 (the fixed first move)
        # the factorization (factor): value functions, their gradients, the policy's gains
        self.P, self.PV = np.empty((N + 1, 6, 6)), np.empty((N + 1, 6))
        self.KG, self.KF = np.empty((N, 2, 6)), np.empty((N, 2))
        self._factored = None  # (Ad, Bd, c, version) of the factorization held
        self.passes = 0
        M = self.M
        self.NC = np.zeros((N, M, 2))
        self.NC[:, 0, 0], self.NC[:, 1, 0] = 1.0, -1.0  # the floor's rows on x[0]; s >= 0 on nothing
        self.NB, self.NA = np.zeros((N, M)), np.zeros((N, M))
        self.NA[:, 2] = 1.0
        self._floor_on = (False, False)  # the floor's rows in NA (set_floor writes them when this changes)
        self.UB, self.UA = np.zeros((N, 4)), np.ones((N, 4))
        self._ub0 = np.zeros(4)  # the first interval's fan rows (set_tick may fix or narrow them)
        self._v0 = None  # the first move's force error when it is fixed
        self.iterations = 0

    def set_terminal(self, P_T) -> None:
        self.PT = np.ascontiguousarray(P_T, dtype=float)
        self._version += 1

    def set_floor(self, r_lo: float, r_hi: float) -> None:
        """The floor as radius-error bounds: ``r_lo <= x_k[0] + s_k``, ``x_k[0] - s_k <= r_hi``
        (node rows: the factorization does not depend on them)."""
        lo_on, hi_on = math.isfinite(r_lo), math.isfinite(r_hi)  # floats: the estimator moves them every tick
        self.NB[:, 0] = r_lo if lo_on else 0.0
        self.NB[:, 1] = -r_hi if hi_on else 0.0
        if self._floor_on != (lo_on, hi_on):  # which rows there are: rarely changes (1.9 -> 1.1 us a tick)
            self._floor_on = (lo_on, hi_on)
            self.NA[:, 0], self.NA[:, 1] = float(lo_on), float(hi_on)

    def set_trim(self, Ur, f_hi) -> None:
        """The fans' box about the trim: ``-U_r <= u_k <= f_hi - U_r``."""
        self._version += 1
        u0, u1, f0, f1 = float(Ur[0]), float(Ur[1]), float(f_hi[0]), float(f_hi[1])
        ub = np.array([-u0, -(f0 - u0), -u1, -(f1 - u1)])
        self.UB[:] = ub
        self._ub0 = ub

    def set_tick(self, u_fixed, Ur, rate: float | None = None, u_prev=None) -> None:
        """The first interval's rows: fixed (force continuity), or the fans' box narrowed by the
        rate limit about the force flown last (``u_prev``)."""
        self._version += 1
        if u_fixed is not None:
            self.UA[0] = -1.0  # no rows: the move is given (the start holds it)
            self._v0 = np.asarray(u_fixed, dtype=float) - Ur
            return
        self.UA[0], self._v0 = 1.0, None
        ub = self._ub0.copy()
        if rate is not None and u_prev is not None:
            dv = np.asarray(u_prev, dtype=float) - Ur
            ub[0], ub[2] = max(ub[0], dv[0] - rate), max(ub[2], dv[1] - rate)
            ub[1], ub[3] = max(ub[1], -(dv[0] + rate)), max(ub[3], -(dv[1] + rate))
        self.UB[0] = ub

    def set_fences(self, grad, lo) -> None:
        """The fences' rows ``grad . (x_k[0], x_k[1]) + s_k >= lo`` at nodes 1..N (``lo = -inf``:
        no row there this tick)."""
        F = FLOOR_ROWS
        self.NC[:, F:, :] = np.swapaxes(grad, 0, 1)
        on = np.isfinite(lo.T)
        self.NA[:, F:] = on
        self.NB[:, F:] = np.where(on, lo.T, 0.0)

    def factor(self, Ad, Bd, c) -> None:
        """The preparation phase: the Riccati recursion of the model ``(Ad, Bd, c)`` (every node's,
        C order) for the working set guessed (the last QP's), everything of the solve but the
        initial state. :meth:`solve` uses it when it is for the same model and rows."""
        fix = self.FIX
        if self._v0 is not None:
            self.UH[0] = self._v0
            fix[0] = 2.0
        elif fix[0, 0] == 2.0:
            fix[0] = 0.0
        self._factor(Ad, Bd, c, self.Q, self.R, self.PT, self.UB, self.UH, fix, self.P, self.PV, self.KG, self.KF)
        self._factored = (Ad, Bd, c, self._version)

    def solve(self, Ad, Bd, c, e0, X, U, warm=None):
        """The QP for the model ``(Ad, Bd, c)`` from ``d_0 = e0`` into ``(X, U)`` (errors and
        force errors): ``(X, U, S)``, or None (not converged within the caps, or not finite).
        The interior point starts from ``(X, U)`` as given, or as ``warm(X, U)`` fills them
        (the nominal: only when it runs).

        First the forces' active set from the factorization :meth:`factor` left (made now if it
        is for another model or rows): exact when no node row binds, a forward pass when the
        guess holds, a Riccati recursion more a change; else (or unsettled) the interior point
        from the same start."""
        f = self._factored
        if f is None or f[0] is not Ad or f[1] is not Bd or f[2] is not c or f[3] != self._version:
            self.factor(Ad, Bd, c)
        self._factored = None  # the passes below move it to their working set
        S = np.empty(self.N)
        start = None if warm is not None else (X.copy(), U.copy())
        passes = self._feedback(Ad, Bd, c, e0, self.Q, self.R, self.PT, self.NC, self.NB, self.NA, self.UB, self.UH,
                                self.FIX, self.WN, self.w, self.P, self.PV, self.KG, self.KF, X, U, S,
                                self.max_passes)
        if passes > 0:
            self.passes, self.iterations = passes, 0
            return X, U, S
        self.passes = self.max_passes if passes == -1 else -passes
        if warm is not None:
            warm(X, U)
        else:
            X[:], U[:] = start
        X[0] = e0
        if self._v0 is not None:
            U[0] = self._v0
        it = self._ipm(Ad, Bd, c, e0, self.Q, self.R, self.PT, self.qs, self.w, self.NC, self.NB, self.NA,
                       self.UB, self.UA, X, U, S, self.tol, self.max_iter, self.mu0)
        self.iterations = it if it >= 0 else self.max_iter
        if it < 0:
            self.FIX[:], self.WN[:] = 0.0, 0.0
            return None
        self._guess_from(X, U, S)
        return X, U, S

    def _guess_from(self, X, U, S) -> None:
        """The next QP's working sets from the interior point's solution: the forces on a bound,
        the node rows met with (near) zero slack."""
        tol = 1e-6
        lo, hi = self.UB[:, 0::2], -self.UB[:, 1::2]
        self.FIX[:] = np.where(U <= lo + tol, -1.0, np.where(U >= hi - tol, 1.0, 0.0))
        val = self.NC[..., 0] * X[1:, 0:1] + self.NC[..., 1] * X[1:, 1:2]
        self.WN[:] = (self.NA > 0) & (np.abs(val - self.NB) < tol) & (S[:, None] < tol)
        self.WN[:, 2] = 0.0  # the slack's own row
