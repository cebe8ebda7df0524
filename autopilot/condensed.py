"""The RHC's QP condensed onto the forces and slacks, for an active-set solve of the hard ticks.

OSQP (ADMM) solves the sparse QP of :mod:`rhcflight.autopilot.rhc` in ~10 iterations on a typical
tick, but a few ticks of a hard flight (a floor constraint coming active while the plan turns)
take hundreds to thousands of iterations: 30-90 ms. An active-set method on the condensed QP
(the states eliminated through the prediction model) solves those exactly in a bounded handful
of active-set changes, so the RHC caps OSQP's iterations and hands the ticks it does not finish
to DAQP.

Notes
-----
With ``d_0 = e``, ``d_{k+1} = A_k d_k + B_k v_k + c_k`` the predicted errors are affine in the
force errors, ``d_{1..N} = G v + h`` (``h`` the free response of ``e`` and the defects ``c``).
The sparse QP's objective ``1/2 x'Px + q'x`` becomes

.. math::
    \\tfrac12 v'(G'\\bar P G + \\bar R)v + h'\\bar P G v + \\tfrac12 \\epsilon s's + w 1's

with ``Pbar = blockdiag(Q_d, ..., Q_d, P_T)`` over ``d_1 .. d_N`` and ``Rbar = blockdiag(R_d)``;
its floor rows ``r_lo <= rho + d_k[0] + s_k`` and ``rho + d_k[0] - s_k <= r_hi`` become rows
of ``G[:, 0]``, and the fan limits, the fixed first force and ``s >= 0`` stay simple bounds.
The same minimizer as the sparse QP (tested to solver tolerance).

References
----------
D. Arnstrom, A. Bemporad, D. Axehill, "A dual active-set solver for embedded quadratic
programming using recursive LDL' updates", IEEE TAC 67(8), 2022 (DAQP). J. M. Maciejowski,
"Predictive Control with Constraints", 2002, section 3.2 (condensing).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["condense", "costates", "CondensedQp"]

_INF = 1e30  # DAQP's infinity


def condense(Ad: np.ndarray, Bd: np.ndarray, c: np.ndarray, e0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(G, h)`` with ``d_{1..N} = G v + h``: ``G`` shape ``(N, 6, N, 2)``, ``h`` shape ``(N, 6)``.

    Block ``G[k, :, j]`` is ``A_k ... A_{j+1} B_j`` for ``j <= k`` (zero above the diagonal).
    """
    N = Ad.shape[0]
    G = np.zeros((N, 6, 2 * N))
    h = np.empty((N, 6))
    prev = e0
    for k in range(N):
        h[k] = Ad[k] @ prev + c[k]
        prev = h[k]
        if k:
            np.matmul(Ad[k], G[k - 1], out=G[k])  # the columns of v_k and later are zero
        G[k, :, 2 * k: 2 * k + 2] = Bd[k]
    G = G.reshape(N, 6, N, 2)
    return G, h


def costates(Ad: np.ndarray, d: np.ndarray, Qd: np.ndarray, P_T: np.ndarray, phi: np.ndarray):
    """The multipliers of the sparse QP's equality rows at a solution, backwards from ``d_N``.

    Parameters
    ----------
    Ad : (N, 6, 6)
        The prediction model's state matrices.
    d : (N + 1, 6)
        The solution's errors ``d_0 .. d_N``.
    Qd : (6, 6)
        The stage weight.
    P_T : (6, 6)
    phi : (N, 6)
        The inequality rows' multipliers acting on ``d_1 .. d_N`` (the floor's, lower plus upper,
        on ``d_k[0]``; a fence's times its gradient on ``d_k[0], d_k[1]``).

    Returns
    -------
    mu : (N, 6)
        Of the dynamics rows ``d_{k+1} - A_k d_k - B_k v_k = c_k``.
    y0 : (6,)
        Of the initial rows ``d_0 = e``.

    Notes
    -----
    Stationarity of the sparse QP in the states (its linear term is zero there):
    ``mu_{N-1} = -(P_T d_N + phi_N)``, ``mu_{j-1} = A_j' mu_j - Q_d d_j - phi_j``,
    ``y0 = A_0' mu_0 - Q_d d_0``. ``rhcflight.autopilot.kernels.costates`` is the compiled twin.
    """
    N = Ad.shape[0]
    mu = np.empty((N, 6))
    m = -(P_T @ d[N])
    m -= phi[N - 1]
    mu[N - 1] = m
    for j in range(N - 1, 0, -1):
        m = Ad[j].T @ mu[j] - Qd @ d[j]
        m -= phi[j - 1]
        mu[j - 1] = m
    return mu, Ad[0].T @ mu[0] - Qd @ d[0]


class CondensedQp:
    """The condensed QP of one RHC tick, solved by DAQP (``solve`` returns ``(v, s)`` or None).

    Parameters
    ----------
    Qd, Rd, P_T : arrays
        The sparse QP's weights (``Qd`` whole: a cost from a gain K has off-diagonal entries).
    slack_weight, slack_quadratic : float
        ``w`` and ``epsilon`` of the slack's penalty.
    """

    def __init__(self, Qd, Rd, P_T, slack_weight: float, slack_quadratic: float, N: int):
        import daqp  # imported by the first controller that may need it (not at a hard tick: ~50 ms)

        self._daqp = daqp
        self.N = N
        nv = 2 * N
        Qd = np.asarray(Qd, dtype=float)
        self._Qd = None if np.all(Qd == np.diag(np.diag(Qd))) else Qd  # None: diagonal (the multiply below)
        self._qd_rows = np.tile(np.diag(Qd), N)[:, None]  # Q_d's diagonal down the rows of d_1 .. d_N
        self._P_T = np.asarray(P_T, dtype=float)
        self._Rbar = np.kron(np.eye(N), Rd)
        # Buffers of the QP handed to DAQP, built once: every hard tick writes only what changes
        # (the force block of H, f, the radius rows of A and the bounds), where building the
        # matrices and vectors anew took ~0.2 ms of a ~0.75 ms hard solve (tick 50 of sweep #92).
        self._H = np.zeros((nv + N, nv + N))
        self._H[nv:, nv:] = np.eye(N) * float(slack_quadratic)
        self._f = np.empty(nv + N)
        self._f[nv:] = float(slack_weight)
        self._W = np.empty((6 * N, nv))
        self._A = {}  # by whether the force-rate rows are there: the rows, the bounds and the senses
        self._lam = None  # the multipliers of the last solve, DAQP's warm start

    def _rows(self, rate: bool, n_fence: int = 0):
        """``(A, bupper, blower, sense)`` buffers: the floor rows ``[G_r, I]``, ``[G_r, -I]`` (their
        ``G_r`` written per solve), with ``rate`` the rate rows, and ``n_fence`` fences' rows
        ``[grad . G, I]`` (written per solve); their static bounds set."""
        key = (rate, n_fence)
        if key not in self._A:
            N, nv = self.N, 2 * self.N
            eye = np.eye(N)
            nr = 2 * N + (nv if rate else 0)
            A = np.zeros((nr + n_fence * N, nv + N))
            A[:N, nv:], A[N:2 * N, nv:] = eye, -eye
            for j in range(n_fence):
                A[nr + j * N:nr + (j + 1) * N, nv:] = eye
            if rate:
                k = np.arange(2, nv)
                D = A[2 * N:]
                D[0, 0] = D[1, 1] = 1.0
                D[k, k] = 1.0
                D[k, k - 2] = -1.0
            m = nv + N + len(A)
            bupper, blower = np.empty(m), np.empty(m)
            bupper[nv:nv + N], blower[nv:nv + N] = _INF, 0.0  # s >= 0
            r = nv + N
            bupper[r:r + N] = _INF  # lower floor rows
            blower[r + N:r + 2 * N] = -_INF  # upper floor rows
            bupper[nv + N + nr:] = _INF  # the fences' rows: lower bounds only
            self._A[key] = A, bupper, blower, np.zeros(m, dtype=np.int32)
        return self._A[key]

    def solve(self, G, h, v_lo, v_hi, r_lo, r_hi, rate=None, fences=None):
        """Minimize over ``v`` (``2N``) and ``s`` (``N``); ``None`` when DAQP does not solve.

        Parameters
        ----------
        G, h : from :func:`condense`
        v_lo, v_hi : arrays (2N,)
            Bounds on the force errors (equal where a force is fixed).
        r_lo, r_hi : float
            The floor on ``d_k[0]`` (the radius minus ``rho``), softened by ``s_k``.
        rate : tuple (lo, hi, d) or None
            ``lo <= v_0 <= hi`` and ``|v_{k+1} - v_k| <= d`` (the force-rate limit).
        fences : tuple (grad, lo) or None
            The fences' rows (:meth:`rhcflight.autopilot.qp_layout.QpLayout.set_fences`).

        Notes
        -----
        DAQP starts from the active set of the last solve (``dual_start``: the signs of its
        multipliers), the previous hard tick's: 1-2 active-set changes on the sweep's hard
        flights (#132, #189, #33) where a cold start took 32-42 (and a primal warm start from the
        nominal plan 4 on most but 180, 4.6 ms, on the worst). Its set-up (the factorization,
        ~0.3 ms) is then most of the solve.
        """
        N = self.N
        nv = 2 * N
        Gm = G.reshape(6 * N, nv)
        if self._Qd is None:
            W = np.multiply(Gm, self._qd_rows, out=self._W)  # Pbar G, Q_d diagonal on d_1 .. d_{N-1}
        else:  # Q_d whole on each node's six rows
            W = self._W
            np.matmul(self._Qd, G.reshape(N, 6, nv), out=W.reshape(N, 6, nv))
        W[-6:] = self._P_T @ Gm[-6:]  # P_T on d_N
        H, f = self._H, self._f
        H[:nv, :nv] = Gm.T @ W
        H[:nv, :nv] += self._Rbar
        f[:nv] = W.T @ h.ravel()
        A, bupper, blower, sense = self._rows(rate is not None, 0 if fences is None else len(fences[0]))
        A[:N, :nv] = A[N:2 * N, :nv] = G[:, 0, :, :].reshape(N, nv)  # radius rows
        if fences is not None and len(fences[0]):
            self._fence_rows(A, blower, G, h, *fences)
        hr = h[:, 0]
        bupper[:nv], blower[:nv] = v_hi, v_lo
        r = nv + N
        np.subtract(r_lo, hr, out=blower[r:r + N])
        np.subtract(r_hi, hr, out=bupper[r + N:r + 2 * N])
        if rate is not None:
            r_first_lo, r_first_hi, d = rate
            q = r + 2 * N
            bupper[q:q + 2], blower[q:q + 2] = r_first_hi, r_first_lo
            bupper[q + 2:q + nv], blower[q + 2:q + nv] = d, -d  # (the fences' rows follow)
        sense[:nv] = np.where(v_lo == v_hi, 5, 0)  # a fixed force: an equality
        warm = {}
        if self._lam is not None and len(self._lam) == len(bupper):
            warm["dual_start"] = self._lam  # the last hard tick's active set (its multipliers' signs)
        x, _, exitflag, info = self._daqp.solve(H, f, A, bupper, blower, sense, **warm)
        if exitflag != 1 or not math.isfinite(np.add.reduce(x)):  # a sum: NaN or inf if any is
            self._lam = None
            return None
        self._lam = np.array(info["lam"], dtype=float)
        return x[:nv], x[nv:]

    def _fence_rows(self, A, blower, G, h, grad, lo) -> None:
        """The fences' rows of ``A`` and their lower bounds: ``d_{k+1}[0:2] = G_k v + h_k`` put in
        ``grad . d + s >= lo``."""
        N, nv = self.N, 2 * self.N
        n_fence = len(grad)
        q = len(A) - n_fence * N
        Gr, Gb = G[:, 0, :, :].reshape(N, nv), G[:, 1, :, :].reshape(N, nv)
        A[q:, :nv] = (grad[..., 0:1] * Gr + grad[..., 1:2] * Gb).reshape(n_fence * N, nv)
        np.maximum((lo - grad[..., 0] * h[:, 0] - grad[..., 1] * h[:, 1]).ravel(), -_INF, out=blower[nv + N + q:])

    @property
    def multipliers(self) -> np.ndarray | None:
        """The last solve's multipliers: the bounds on ``v`` (2N) and ``s`` (N), then the floor's
        lower rows (N), upper rows (N), the rate rows (2N, when given) and the fences' (F N, when
        given); < 0 where a lower bound is active."""
        return self._lam
