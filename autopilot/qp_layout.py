"""The RHC's sparse QP: its variables, its rows, the sparsity of its matrices and its bounds.

Pure (numpy, scipy.sparse; no solver). The variables are ``x = (d_0 .. d_N, v_0 .. v_{N-1},
s_1 .. s_N)``: the polar error at each node, the force error of each interval and the floor slack
of each node after the first. The constraint rows, in order: the initial state ``d_0 = e(t)`` (6),
the dynamics ``d_{k+1} - A_k d_k - B_k v_k = c_k`` (6 N), the fans ``-U_r <= v_k <= f_max - U_r``
(2 N), the floor from below and above (N each, softened by ``s``), ``s >= 0`` (N), with a rate
limit the first move and the moves between intervals (2 N), and with fences (keep-outs, an
inclusion circle) one row per fence and node, ``a d_k[0] + b d_k[1] + s_k >= lo`` (F N: the
fence's clearance linearized about the plan, softened by the node's floor slack).

OSQP keeps the sparsity pattern of ``P`` and ``A`` for the problem's life (its ``update`` takes
values only), so every block entry is stored, zeros too; :class:`QpLayout` keeps the map from
this block order to OSQP's CSC order and the buffers the per-tick values are built in.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["QpLayout"]


class QpLayout:
    """The layout of the RHC's QP with ``N`` intervals (see the module docstring).

    Parameters
    ----------
    N : int
        Prediction steps.
    rate : bool
        A force-rate limit: its 2 N rows are part of the QP.
    full_q : bool
        The stage weight ``Q_d`` has off-diagonal entries (a cost from a gain K): its blocks in
        ``P`` are its whole upper triangle (else its diagonal only, 6 entries a node).
    n_fence : int
        Fences (keep-outs and the inclusion circle): ``n_fence`` rows per node.

    Attributes
    ----------
    n, m : int
        Variables and constraint rows.
    nx, nu, ns : int
        How many of the variables are states, forces, slacks.
    row_dyn, row_force, row_rlo, row_rhi, row_slack, row_rate, row_fence : int
        The first row of each block of constraints.
    l, u : ndarray
        The bounds, changed in place per tick (the initial state, the defects, the first force,
        the rate) and per circle (the trim, the floor).
    """

    def __init__(self, N: int, rate: bool, full_q: bool = False, n_fence: int = 0):
        self.N, self.rate, self.full_q, self.n_fence = N, rate, full_q, n_fence
        self.nx, self.nu, self.ns = 6 * (N + 1), 2 * N, N
        self.n = self.nx + self.nu + self.ns
        self._cost_pattern()
        self._constraint_pattern()
        self.l = np.zeros(self.m)
        self.u = np.zeros(self.m)

    # ------------------------------------------------------------------ patterns (once)
    def _cost_pattern(self) -> None:
        """Qd blocks (diagonal, or with ``full_q`` the upper triangle), the dense upper triangle of
        P_T (stored even where zero), Rd, the slack's."""
        N, nx, nu = self.N, self.nx, self.nu
        iv = nx + 2 * np.arange(N)  # first column of v_k
        is_ = nx + nu + np.arange(N)  # column of s_{k+1}
        iu, ju = np.triu_indices(6)
        self._PT_iu, self._PT_ju = iu, ju
        self._Q_iu, self._Q_ju = (iu, ju) if self.full_q else (np.arange(6), np.arange(6))
        pr, pc = [], []
        for k in range(N):
            pr += list(6 * k + self._Q_iu)
            pc += list(6 * k + self._Q_ju)
        pr += list(6 * N + iu)
        pc += list(6 * N + ju)
        for k in range(N):
            pr += [iv[k], iv[k], iv[k] + 1]
            pc += [iv[k], iv[k] + 1, iv[k] + 1]
        pr += list(is_)
        pc += list(is_)
        self._P_rows, self._P_cols = np.array(pr), np.array(pc)
        self._P_perm = self._csc_perm(self._P_rows, self._P_cols, (self.n, self.n))

    def _constraint_pattern(self) -> None:
        N, nx = self.N, self.nx
        iv = nx + 2 * np.arange(N)
        is_ = nx + self.nu + np.arange(N)
        rows, cols, static = list(range(6)), list(range(6)), [1.0] * 6  # d_0 = e(t)
        r = self.row_dyn = 6
        for k in range(N):  # the dynamics' static +I on d_{k+1}
            rows += list(r + 6 * k + np.arange(6))
            cols += list(6 * (k + 1) + np.arange(6))
            static += [1.0] * 6
        r = self.row_force = r + 6 * N
        rows += list(r + np.arange(2 * N))
        cols += list(nx + np.arange(2 * N))
        static += [1.0] * (2 * N)
        r = self.row_rlo = r + 2 * N
        for k in range(N):
            rows += [r + k, r + k]
            cols += [6 * (k + 1), is_[k]]
            static += [1.0, 1.0]
        r = self.row_rhi = r + N
        for k in range(N):
            rows += [r + k, r + k]
            cols += [6 * (k + 1), is_[k]]
            static += [1.0, -1.0]
        r = self.row_slack = r + N
        rows += list(r + np.arange(N))
        cols += list(is_)
        static += [1.0] * N
        r = self.row_rate = r + N
        if self.rate:
            rows += [r, r + 1]
            cols += [iv[0], iv[0] + 1]
            static += [1.0, 1.0]
            for k in range(N - 1):
                for j in range(2):
                    rows += [r + 2 + 2 * k + j] * 2
                    cols += [iv[k] + j, iv[k + 1] + j]
                    static += [-1.0, 1.0]
            r += 2 * N
        self.row_fence = r
        # fence j at node k+1: its slack's +1 here; d_{k+1}[0], d_{k+1}[1] with the dynamic entries
        rows += list(r + np.arange(self.n_fence * N))
        cols += list(np.tile(is_, self.n_fence))
        static += [1.0] * (self.n_fence * N)
        r += self.n_fence * N
        self.m = r
        self._dynamic_pattern(rows, cols, iv)
        self.fence_grad = np.zeros((self.n_fence, N, 2))
        self._A_static = np.array(static)
        self._A_rows, self._A_cols = np.array(rows), np.array(cols)
        self._A_perm = self._csc_perm(self._A_rows, self._A_cols, (self.m, self.n))
        self._A_buf = self.A_values(np.zeros((6, 6)), np.zeros((6, 2)))
        self._A_out = np.empty_like(self._A_buf)

    def _dynamic_pattern(self, rows: list, cols: list, iv) -> None:
        """The entries whose values change: -A_k on d_k, -B_k on v_k (every entry stored), then the
        fences' gradients on ``(r, beta)`` of d_{k+1} (fence, node, 2)."""
        N = self.N
        kk, ii, jj = np.meshgrid(np.arange(N), np.arange(6), np.arange(6), indexing="ij")
        rows += list((self.row_dyn + 6 * kk + ii).ravel())
        cols += list((6 * kk + jj).ravel())
        kk, ii, jj = np.meshgrid(np.arange(N), np.arange(6), np.arange(2), indexing="ij")
        rows += list((self.row_dyn + 6 * kk + ii).ravel())
        cols += list((iv[kk] + jj).ravel())
        jj, kk, ii = np.meshgrid(np.arange(self.n_fence), np.arange(N), np.arange(2), indexing="ij")
        rows += list((self.row_fence + jj * N + kk).ravel())
        cols += list((6 * (kk + 1) + ii).ravel())

    @staticmethod
    def _csc_perm(rows, cols, shape) -> np.ndarray:
        """Index array ``perm`` with ``csc.data == values[perm]`` for values in COO order."""
        ids = np.arange(1, len(rows) + 1, dtype=float)  # ids from 1: no entry is a zero
        M = sp.coo_matrix((ids, (rows, cols)), shape=shape).tocsc()
        if M.nnz != len(rows):
            raise RuntimeError("duplicate entries in the QP pattern")  # a bug in the patterns above
        M.sort_indices()
        return M.data.astype(np.int64) - 1

    @staticmethod
    def _csc(rows, cols, shape, values, perm) -> sp.csc_matrix:
        M = sp.coo_matrix((np.arange(1, len(rows) + 1, dtype=float), (rows, cols)), shape=shape).tocsc()
        M.sort_indices()
        M.data = values[perm]
        return M

    # ------------------------------------------------------------------ values
    def P_values(self, Qd, Rd, P_T, slack_quadratic: float) -> np.ndarray:
        """The cost matrix's values in block (COO) order."""
        N = self.N
        return np.concatenate([np.tile(Qd[self._Q_iu, self._Q_ju], N), P_T[self._PT_iu, self._PT_ju],
                               np.tile([Rd[0, 0], Rd[0, 1], Rd[1, 1]], N), np.full(N, slack_quadratic)])

    def P_osqp(self, values) -> np.ndarray:
        """:meth:`P_values` in OSQP's (CSC) order."""
        return values[self._P_perm]

    def P(self, values) -> sp.csc_matrix:
        return self._csc(self._P_rows, self._P_cols, (self.n, self.n), values, self._P_perm)

    def A_values(self, Ad, Bd) -> np.ndarray:
        """The constraint matrix's values in block (COO) order for the model ``(Ad, Bd)`` (one
        pair for every node, or ``(N, 6, 6)``, ``(N, 6, 2)``)."""
        return np.concatenate([self._A_static, -np.broadcast_to(Ad, (self.N, 6, 6)).ravel(),
                               -np.broadcast_to(Bd, (self.N, 6, 2)).ravel(), self.fence_grad.ravel()])

    def A_osqp(self, values) -> np.ndarray:
        """:meth:`A_values` in OSQP's (CSC) order."""
        return values[self._A_perm]

    def A(self, values) -> sp.csc_matrix:
        return self._csc(self._A_rows, self._A_cols, (self.m, self.n), values, self._A_perm)

    def A_x(self, Ad, Bd) -> np.ndarray:
        """:meth:`A_values` in OSQP's order for a model of every node, built in buffers kept for
        it (every LTV tick)."""
        v = self._A_buf
        k = len(self._A_static)
        N = self.N
        np.negative(Ad, out=v[k:k + 36 * N].reshape(N, 6, 6))
        np.negative(Bd, out=v[k + 36 * N:k + 48 * N].reshape(N, 6, 2))
        v[k + 48 * N:] = self.fence_grad.ravel()
        return np.take(v, self._A_perm, out=self._A_out)

    # ------------------------------------------------------------------ bounds
    @property
    def forces(self) -> slice:
        return slice(self.row_force, self.row_force + 2 * self.N)

    def set_floor(self, r_lo: float, r_hi: float) -> None:
        """The floor's rows (the radius error's bounds, the slack softening them) and ``s >= 0``."""
        N, l, u = self.N, self.l, self.u
        lo = slice(self.row_rlo, self.row_rlo + N)
        hi = slice(self.row_rhi, self.row_rhi + N)
        l[lo], u[lo] = r_lo, np.inf
        l[hi], u[hi] = -np.inf, r_hi
        s = slice(self.row_slack, self.row_slack + N)
        l[s], u[s] = 0.0, np.inf

    def set_rate_steps(self, d: float) -> None:
        """The rate limit between intervals: each force moves by at most ``d`` N a step."""
        rr = slice(self.row_rate + 2, self.row_rate + 2 * self.N)
        self.l[rr], self.u[rr] = -d, d

    def set_trim(self, Ur, f_max: float) -> None:
        """The fans' bounds about the trim ``Ur``, every node's rows at once (views)."""
        f = self.forces
        self.l[f].reshape(self.N, 2)[:] = -Ur
        self.u[f].reshape(self.N, 2)[:] = f_max - Ur

    def set_tick(self, c, Ur, f_max: float, u_fixed=None, rate: float | None = None, u_prev=None) -> None:
        """A tick's bounds but the initial error's: the defects ``c`` (None: zero), the first force
        (fixed, or the fans' range) and the rate limit on the first move."""
        N, l, u = self.N, self.l, self.u
        dyn = slice(self.row_dyn, self.row_dyn + 6 * N)
        f0 = slice(self.row_force, self.row_force + 2)
        if u_fixed is not None:
            l[f0] = u[f0] = u_fixed - Ur
        else:
            l[f0], u[f0] = -Ur, f_max - Ur
        if rate is not None:
            r = self.row_rate
            if u_prev is None:  # nothing flown yet: no rate to limit
                l[r:r + 2], u[r:r + 2] = -np.inf, np.inf
            else:
                dv = u_prev - Ur
                l[r:r + 2], u[r:r + 2] = dv - rate, dv + rate
        l[dyn] = u[dyn] = 0.0 if c is None else c.ravel()

    def set_fences(self, grad, lo) -> None:
        """The fences' rows this tick: gradients ``grad`` (F, N, 2) on ``(d_k[0], d_k[1])`` of
        nodes 1..N and lower bounds ``lo`` (F, N)."""
        self.fence_grad[:] = grad
        rows = slice(self.row_fence, self.row_fence + self.n_fence * self.N)
        self.l[rows] = lo.ravel()
        self.u[rows] = np.inf

    def set_initial(self, e0) -> None:
        """``d_0 = e0``."""
        self.l[:6] = self.u[:6] = e0

    # ------------------------------------------------------------------ solutions
    def split(self, x):
        """``(d, v, s)`` of a solution: errors ``(N + 1, 6)``, force errors ``(N, 2)``, slacks ``(N,)``."""
        nx, nu = self.nx, self.nu
        return x[:nx].reshape(self.N + 1, 6), x[nx:nx + nu].reshape(self.N, 2), x[nx + nu:]
