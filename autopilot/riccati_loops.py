"""The structured QP solver's compiled loops, for numba; built with :mod:`rhcflight.autopilot.kernel_loops`.

The QP is the RHC's (:mod:`rhcflight.autopilot.riccati_qp` states it): states ``x_k`` (6) at the
nodes, forces ``u_k`` (2) on the intervals, a floor slack ``s_k`` at each node after the first.
Its rows are stage-wise: the input box of each interval, and at each node ``M`` rows ``c_r .
(x_k[0], x_k[1]) + s_k >= b_r`` (the floor from below and above, ``s_k >= 0``, the fences).

Two methods, one recursion. ``_lq_factor`` and ``_lq_feedback``: a primal-dual active set whose
equality-constrained problems are LQ problems, one Riccati recursion each (``_lq_backward``),
the binding node rows added by their responses (``_lq_response``) and a Schur complement.
``_ipm_solve``: Mehrotra's interior point; the slack enters no dynamics, so each Newton step
eliminates it node by node (a scalar Schur complement on the node's 2 x 2 radius-angle block)
and the step is one Riccati recursion over ``(x, u)`` (HPIPM's method), factorized once per
iteration and solved twice (predictor and corrector).

Arrays are C-contiguous float64 (the entry points' signatures, ``SIGNATURES``); the other
functions are helpers compiled into them. No fast-math: the ahead-of-time build and the JIT give
the same bits (``tests/test_kernels.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_A1, _A2, _A3 = "f8[::1]", "f8[:, ::1]", "f8[:, :, ::1]"
SIGNATURES = {
    # Ad, Bd, c, e0, Q, R, PT, qs, w, NC, NB, NA, UB, UA, X, U, S, tol, max_it, mu0 -> iterations
    "_ipm_solve": f"i8({_A3},{_A3},{_A2},{_A1},{_A2},{_A2},{_A2},f8,f8,{_A3},{_A2},{_A2},{_A2},{_A2},"
                  f"{_A2},{_A2},{_A1},f8,i8,f8)",
    # Ad, Bd, c, Q, R, PT, UB, UH, FIX, P, PV, KG, KF
    "_lq_factor": f"void({_A3},{_A3},{_A2},{_A2},{_A2},{_A2},{_A2},{_A2},{_A2},{_A3},{_A2},{_A3},{_A2})",
    # Ad, Bd, c, e0, Q, R, PT, NC, NB, NA, UB, UH, FIX, WN, w, P, PV, KG, KF, X, U, S, max_it -> passes
    "_lq_feedback": f"i8({_A3},{_A3},{_A2},{_A1},{_A2},{_A2},{_A2},{_A3},{_A2},{_A2},{_A2},{_A2},{_A2},{_A2},f8,"
                    f"{_A3},{_A2},{_A3},{_A2},{_A2},{_A2},{_A1},i8)",
}

# input rows of an interval: (force, sign): u_0 >= lo, -u_0 >= -hi, u_1 >= lo, -u_1 >= -hi
_UJ = (0, 0, 1, 1)
_US = (1.0, -1.0, 1.0, -1.0)


@njit(cache=True, error_model="numpy")
def _residuals(Ad, Bd, c, e0, Q, R, PT, qs, w, NC, NB, NA, UB, UA, X, U, S, PI, TN, LN, TU, LU,
               RD, RX, RU, RS, RIN, RIU):
    """Every residual of the KKT conditions at the iterate; returns ``(max |residual|, mu)``.

    ``RD`` dynamics ``A x + B u + c - x'``; ``RX``, ``RU``, ``RS`` stationarity in ``x_1..x_N``,
    ``u``, ``s``; ``RIN``, ``RIU`` the rows' ``C z - b - t``."""
    N, M = Ad.shape[0], NC.shape[1]
    X[0, :] = e0
    big, gap, m = 0.0, 0.0, 0
    for k in range(N):
        for i in range(6):
            a = c[k, i] - X[k + 1, i]
            for j in range(6):
                a += Ad[k, i, j] * X[k, j]
            a += Bd[k, i, 0] * U[k, 0] + Bd[k, i, 1] * U[k, 1]
            RD[k, i] = a
            big = max(big, abs(a))
        for j in range(2):  # forces: R u - C' lambda + B' pi
            a = R[j, 0] * U[k, 0] + R[j, 1] * U[k, 1]
            for i in range(6):
                a += Bd[k, i, j] * PI[k, i]
            RU[k, j] = a
        for r in range(4):
            if UA[k, r] > 0.0:
                RU[k, _UJ[r]] -= _US[r] * LU[k, r]
                a = _US[r] * U[k, _UJ[r]] - UB[k, r] - TU[k, r]
                RIU[k, r] = a
                big = max(big, abs(a))
                gap += LU[k, r] * TU[k, r]
                m += 1
        if k > 0 or UA[0, 0] >= 0.0:  # a fixed first move (UA[0] < 0) has no stationarity
            big = max(big, abs(RU[k, 0]), abs(RU[k, 1]))
    for k in range(1, N + 1):  # node k: x_k, s_k
        W = PT if k == N else Q
        rs = w + qs * S[k - 1]
        for i in range(6):
            a = -PI[k - 1, i]
            for j in range(6):
                a += W[i, j] * X[k, j]
            if k < N:
                for j in range(6):
                    a += Ad[k, j, i] * PI[k, j]
            RX[k - 1, i] = a
        for r in range(M):
            if NA[k - 1, r] > 0.0:
                lam = LN[k - 1, r]
                RX[k - 1, 0] -= NC[k - 1, r, 0] * lam
                RX[k - 1, 1] -= NC[k - 1, r, 1] * lam
                rs -= lam
                a = NC[k - 1, r, 0] * X[k, 0] + NC[k - 1, r, 1] * X[k, 1] + S[k - 1] - NB[k - 1, r] - TN[k - 1, r]
                RIN[k - 1, r] = a
                big = max(big, abs(a))
                gap += lam * TN[k - 1, r]
                m += 1
        RS[k - 1] = rs
        big = max(big, abs(rs))
        for i in range(6):
            big = max(big, abs(RX[k - 1, i]))
    return big, gap / max(m, 1)


@njit(cache=True, error_model="numpy")
def _node_hessian(k, NC, NA, LN, TN, qs, H2, hxs):
    """Node ``k``'s rows' Hessian on ``(x[0], x[1])`` with the slack eliminated into ``H2``
    (``sum sigma c c' - h h' / h_ss``), their coupling ``h = sum sigma c`` to the slack into
    ``hxs``; returns the slack's ``h_ss = q_s + sum sigma``.

    The Schur complement by Lagrange's identity, ``(q_s sum sigma c c' + sum_{r < r'} sigma_r
    sigma_r' (c_r - c_r') (c_r - c_r')') / h_ss``: a sum of positive terms, where the direct
    difference cancels once two rows bind at a node (the floor at zero slack: ``sigma`` ~ 1e12)."""
    M = NC.shape[1]
    a00 = a01 = a11 = 0.0
    hxs[0] = hxs[1] = 0.0
    hss = qs
    for r in range(M):
        if NA[k - 1, r] > 0.0:
            sg = LN[k - 1, r] / TN[k - 1, r]
            c0, c1 = NC[k - 1, r, 0], NC[k - 1, r, 1]
            a00 += qs * sg * c0 * c0
            a01 += qs * sg * c0 * c1
            a11 += qs * sg * c1 * c1
            hxs[0] += sg * c0
            hxs[1] += sg * c1
            hss += sg
            for q in range(r):
                if NA[k - 1, q] > 0.0:
                    sq = sg * LN[k - 1, q] / TN[k - 1, q]
                    d0, d1 = c0 - NC[k - 1, q, 0], c1 - NC[k - 1, q, 1]
                    a00 += sq * d0 * d0
                    a01 += sq * d0 * d1
                    a11 += sq * d1 * d1
    H2[0, 0], H2[0, 1], H2[1, 0], H2[1, 1] = a00 / hss, a01 / hss, a01 / hss, a11 / hss
    return hss


@njit(cache=True, error_model="numpy")
def _factor(Ad, Bd, Q, R, PT, qs, NC, NA, UA, LN, TN, LU, TU, P, KG, RI, HXS, HSS, PB, PA, ST):
    """The Riccati recursion of the Newton step's Hessian: ``P`` (value function of each node),
    ``KG`` the feedback gains, ``RI`` the 2 x 2 input Hessians' inverses, ``HXS``, ``HSS`` the
    eliminated slacks'. A fixed first move (``UA[0] < 0``: no rows) gets ``RI = 0``, ``KG =
    0``: its step is zero."""
    N = Ad.shape[0]
    H2, hxs = np.empty((2, 2)), np.empty(2)
    for k in range(N, 0, -1):  # node k's own Hessian, the slack eliminated (its Schur complement)
        hss = _node_hessian(k, NC, NA, LN, TN, qs, H2, hxs)
        HSS[k - 1], HXS[k - 1, 0], HXS[k - 1, 1] = hss, hxs[0], hxs[1]
        W = PT if k == N else Q
        if k == N:
            for i in range(6):
                for j in range(6):
                    P[N, i, j] = W[i, j]
            for i in range(2):
                for j in range(2):
                    P[N, i, j] += H2[i, j]
        else:
            _stage(k, Ad, Bd, W, R, UA, LU, TU, P, KG, RI, PB, PA, ST)
            for i in range(2):
                for j in range(2):
                    P[k, i, j] += H2[i, j]
    _stage(0, Ad, Bd, Q, R, UA, LU, TU, P, KG, RI, PB, PA, ST)


@njit(cache=True, error_model="numpy")
def _stage(k, Ad, Bd, W, R, UA, LU, TU, P, KG, RI, PB, PA, ST):
    """One backward Riccati step: ``P[k] = W + A' P A - S' Rbar^-1 S`` from ``P[k + 1]``, with
    ``S = B' P A``, ``Rbar = R + diag(sigma) + B' P B``; ``KG[k] = -Rbar^-1 S`` (no ``P[0]``:
    the initial state is fixed)."""
    Pn = P[k + 1]
    A, B = Ad[k], Bd[k]
    for i in range(6):
        for j in range(2):
            a = 0.0
            for l in range(6):
                a += Pn[i, l] * B[l, j]
            PB[i, j] = a
        for j in range(6):
            a = 0.0
            for l in range(6):
                a += Pn[i, l] * A[l, j]
            PA[i, j] = a
    r00, r01, r11 = R[0, 0], R[0, 1], R[1, 1]
    fixed = k == 0 and UA[0, 0] < 0.0
    for r in range(4):
        if UA[k, r] > 0.0:
            sg = LU[k, r] / TU[k, r]
            if _UJ[r] == 0:
                r00 += sg
            else:
                r11 += sg
    for i in range(6):
        r00 += B[i, 0] * PB[i, 0]
        r01 += B[i, 0] * PB[i, 1]
        r11 += B[i, 1] * PB[i, 1]
    det = r00 * r11 - r01 * r01
    i00, i01, i11 = r11 / det, -r01 / det, r00 / det
    if fixed:
        i00 = i01 = i11 = 0.0
    RI[k, 0, 0], RI[k, 0, 1], RI[k, 1, 0], RI[k, 1, 1] = i00, i01, i01, i11
    for j in range(6):  # S = B' P A (2 x 6), K = -Rbar^-1 S
        s0, s1 = 0.0, 0.0
        for l in range(6):
            s0 += PB[l, 0] * A[l, j]
            s1 += PB[l, 1] * A[l, j]
        KG[k, 0, j] = -(i00 * s0 + i01 * s1)
        KG[k, 1, j] = -(i01 * s0 + i11 * s1)
        ST[j, 0], ST[j, 1] = s0, s1
    if k == 0:
        return
    for i in range(6):  # P[k] = W + A' (P A) + S' K
        for j in range(i, 6):
            a = W[i, j] + ST[i, 0] * KG[k, 0, j] + ST[i, 1] * KG[k, 1, j]
            for l in range(6):
                a += A[l, i] * PA[l, j]
            P[k, i, j] = a
            P[k, j, i] = a


@njit(cache=True, error_model="numpy")
def _gradients(NC, NA, UA, LN, TN, LU, TU, RX, RU, RS, RIN, RIU, RCN, RCU, HXS, HSS, PV, GU, GS, qs):
    """The Newton step's linear terms ``r_d + C' ((r_c + lambda r_i) / t)``: the nodes' in ``PV``
    (the slack eliminated; the slack's own in ``GS``), the forces' in ``GU``."""
    N, M = NC.shape[0], NC.shape[1]
    for k in range(1, N + 1):
        for i in range(6):
            PV[k, i] = RX[k - 1, i]
        # with v_r = sigma_r rho_r, rho_r = (r_c + lambda r_i) / lambda: the eliminated slack's
        # term by Lagrange's identity (as _node_hessian's), no difference of large numbers
        gs, rs = RS[k - 1], RS[k - 1]
        a0 = a1 = 0.0
        for r in range(M):
            if NA[k - 1, r] > 0.0:
                sg = LN[k - 1, r] / TN[k - 1, r]
                rho = (RCN[k - 1, r] + LN[k - 1, r] * RIN[k - 1, r]) / LN[k - 1, r]
                c0, c1 = NC[k - 1, r, 0], NC[k - 1, r, 1]
                gs += sg * rho
                a0 += sg * c0 * (qs * rho - rs)
                a1 += sg * c1 * (qs * rho - rs)
                for q in range(r):
                    if NA[k - 1, q] > 0.0:
                        sq = sg * LN[k - 1, q] / TN[k - 1, q]
                        dr = rho - (RCN[k - 1, q] + LN[k - 1, q] * RIN[k - 1, q]) / LN[k - 1, q]
                        a0 += sq * (c0 - NC[k - 1, q, 0]) * dr
                        a1 += sq * (c1 - NC[k - 1, q, 1]) * dr
        GS[k - 1] = gs
        PV[k, 0] += a0 / HSS[k - 1]
        PV[k, 1] += a1 / HSS[k - 1]
    for k in range(N):
        GU[k, 0], GU[k, 1] = RU[k, 0], RU[k, 1]
        for r in range(4):
            if UA[k, r] > 0.0:
                GU[k, _UJ[r]] += _US[r] * (RCU[k, r] + LU[k, r] * RIU[k, r]) / TU[k, r]


@njit(cache=True, error_model="numpy")
def _direction(Ad, Bd, RD, P, KG, RI, HXS, HSS, PV, GU, GS, KF, DX, DU, DS, DPI):
    """The Newton step from the factorized recursion and the linear terms: a backward pass for
    the value functions' gradients ``PV``, a forward pass for ``DX``, ``DU``, ``DPI``, ``DS``."""
    N = Ad.shape[0]
    b = np.empty(6)
    for k in range(N - 1, -1, -1):
        Pn = P[k + 1]
        for i in range(6):
            a = PV[k + 1, i]
            for j in range(6):
                a += Pn[i, j] * RD[k, j]
            b[i] = a
        g0, g1 = GU[k, 0], GU[k, 1]
        for i in range(6):
            g0 += Bd[k, i, 0] * b[i]
            g1 += Bd[k, i, 1] * b[i]
        KF[k, 0] = -(RI[k, 0, 0] * g0 + RI[k, 0, 1] * g1)
        KF[k, 1] = -(RI[k, 1, 0] * g0 + RI[k, 1, 1] * g1)
        if k > 0:
            for i in range(6):
                a = PV[k, i] + KG[k, 0, i] * g0 + KG[k, 1, i] * g1
                for j in range(6):
                    a += Ad[k, j, i] * b[j]
                PV[k, i] = a
    _lq_roll(Ad, Bd, RD, np.zeros(6), KG, KF, DX, DU)  # the step's policy flown from dx_0 = 0
    for k in range(N):
        for i in range(6):
            a = PV[k + 1, i]
            for j in range(6):
                a += P[k + 1, i, j] * DX[k + 1, j]
            DPI[k, i] = a
        DS[k] = -(HXS[k, 0] * DX[k + 1, 0] + HXS[k, 1] * DX[k + 1, 1] + GS[k]) / HSS[k]


@njit(cache=True, error_model="numpy")
def _row_steps(NC, NA, UA, LN, TN, LU, TU, RIN, RIU, RCN, RCU, DX, DU, DS, DTN, DLN, DTU, DLU):
    """The rows' steps ``dt = C dz + r_i``, ``dlambda = -(r_c + lambda dt) / t``; returns the
    longest step in ``(0, 1]`` that keeps every ``t`` and ``lambda`` non-negative."""
    N, M = NC.shape[0], NC.shape[1]
    alpha = 1.0
    for k in range(N):
        for r in range(M):
            if NA[k, r] > 0.0:
                dt = NC[k, r, 0] * DX[k + 1, 0] + NC[k, r, 1] * DX[k + 1, 1] + DS[k] + RIN[k, r]
                dl = -(RCN[k, r] + LN[k, r] * dt) / TN[k, r]
                DTN[k, r], DLN[k, r] = dt, dl
                if dt < 0.0:
                    alpha = min(alpha, -TN[k, r] / dt)
                if dl < 0.0:
                    alpha = min(alpha, -LN[k, r] / dl)
        for r in range(4):
            if UA[k, r] > 0.0:
                dt = _US[r] * DU[k, _UJ[r]] + RIU[k, r]
                dl = -(RCU[k, r] + LU[k, r] * dt) / TU[k, r]
                DTU[k, r], DLU[k, r] = dt, dl
                if dt < 0.0:
                    alpha = min(alpha, -TU[k, r] / dt)
                if dl < 0.0:
                    alpha = min(alpha, -LU[k, r] / dl)
    return alpha


@njit(cache=True, error_model="numpy")
def _complementarity(NA, UA, LN, TN, LU, TU, DTN, DLN, DTU, DLU, alpha, sigma_mu, RCN, RCU, affine):
    """Mehrotra's: with ``affine``, the predictor's ``r_c = lambda t`` (returns 0); else the
    mean of ``(t + alpha dt)(lambda + alpha dlambda)`` after the predictor's step, and then
    (``sigma_mu`` >= 0) the corrector's ``r_c = lambda t + dlambda dt - sigma mu``."""
    N, M = NA.shape[0], NA.shape[1]
    acc, m = 0.0, 0
    for k in range(N):
        for r in range(M):
            if NA[k, r] > 0.0:
                if affine:
                    RCN[k, r] = LN[k, r] * TN[k, r]
                elif sigma_mu < 0.0:
                    acc += (TN[k, r] + alpha * DTN[k, r]) * (LN[k, r] + alpha * DLN[k, r])
                    m += 1
                else:
                    RCN[k, r] = LN[k, r] * TN[k, r] + DLN[k, r] * DTN[k, r] - sigma_mu
        for r in range(4):
            if UA[k, r] > 0.0:
                if affine:
                    RCU[k, r] = LU[k, r] * TU[k, r]
                elif sigma_mu < 0.0:
                    acc += (TU[k, r] + alpha * DTU[k, r]) * (LU[k, r] + alpha * DLU[k, r])
                    m += 1
                else:
                    RCU[k, r] = LU[k, r] * TU[k, r] + DLU[k, r] * DTU[k, r] - sigma_mu
    return acc / max(m, 1)


@njit(cache=True, error_model="numpy")
def _start(NC, NB, NA, UB, UA, X, U, S, TN, LN, TU, LU, mu0):
    """The starting point: the caller's ``X``, ``U`` (the shifted plan), each slack the node's
    largest violation, every row's ``t`` its value (at least ``sqrt(mu0)``), ``lambda = mu0 / t``."""
    N, M = NC.shape[0], NC.shape[1]
    floor = np.sqrt(mu0)
    for k in range(N):
        s = 0.0
        for r in range(M):
            if NA[k, r] > 0.0:
                s = max(s, NB[k, r] - NC[k, r, 0] * X[k + 1, 0] - NC[k, r, 1] * X[k + 1, 1])
        S[k] = s
        for r in range(M):
            if NA[k, r] > 0.0:
                t = max(NC[k, r, 0] * X[k + 1, 0] + NC[k, r, 1] * X[k + 1, 1] + s - NB[k, r], floor)
                TN[k, r], LN[k, r] = t, mu0 / t
        for r in range(4):
            if UA[k, r] > 0.0:
                t = max(_US[r] * U[k, _UJ[r]] - UB[k, r], floor)
                TU[k, r], LU[k, r] = t, mu0 / t


@njit(cache=True, error_model="numpy")
def _ipm_solve(Ad, Bd, c, e0, Q, R, PT, qs, w, NC, NB, NA, UB, UA, X, U, S, tol, max_it, mu0):
    """The QP solved in place (``X``, ``U``, ``S`` hold the start and then the solution): the
    iterations it took, or -1 (not converged within ``max_it``, or not finite)."""
    N, M = NC.shape[0], NC.shape[1]
    PI, RD, RX, DX, DPI, PV = (np.zeros((N, 6)), np.empty((N, 6)), np.empty((N, 6)), np.empty((N + 1, 6)),
                               np.empty((N, 6)), np.empty((N + 1, 6)))
    RU, GU, KF, DU = np.empty((N, 2)), np.empty((N, 2)), np.empty((N, 2)), np.empty((N, 2))
    RS, GS, DS, HSS, HXS = np.empty(N), np.empty(N), np.empty(N), np.empty(N), np.empty((N, 2))
    TN, LN, RIN, RCN, DTN, DLN = (np.ones((N, M)), np.ones((N, M)), np.empty((N, M)), np.empty((N, M)),
                                  np.empty((N, M)), np.empty((N, M)))
    TU, LU, RIU, RCU, DTU, DLU = (np.ones((N, 4)), np.ones((N, 4)), np.empty((N, 4)), np.empty((N, 4)),
                                  np.empty((N, 4)), np.empty((N, 4)))
    P, KG, RI = np.empty((N + 1, 6, 6)), np.empty((N, 2, 6)), np.empty((N, 2, 2))
    PB, PA, ST = np.empty((6, 2)), np.empty((6, 6)), np.empty((6, 2))
    Xb, Ub, Sb = np.empty_like(X), np.empty_like(U), np.empty_like(S)
    best = -1
    _start(NC, NB, NA, UB, UA, X, U, S, TN, LN, TU, LU, mu0)
    for it in range(max_it):
        big, mu = _residuals(Ad, Bd, c, e0, Q, R, PT, qs, w, NC, NB, NA, UB, UA, X, U, S, PI, TN, LN, TU, LU,
                             RD, RX, RU, RS, RIN, RIU)
        if not (big < np.inf and mu < np.inf):
            return -1
        if big <= tol and mu <= tol:
            # converged; on to a hundredth of the gap (the first move's accuracy: the objective
            # is flat to 1e-6 along some plans, and the gap is rows x mu) while the Newton steps
            # keep their accuracy: once the rows' t near 1e-12 their weights swamp the Riccati
            # recursion's precision and the residuals grow, so the last converged iterate stays
            if mu <= 1e-2 * tol:
                return it
            best = it
            Xb[:], Ub[:], Sb[:] = X, U, S
        elif best >= 0:
            X[:], U[:], S[:] = Xb, Ub, Sb
            return best
        _factor(Ad, Bd, Q, R, PT, qs, NC, NA, UA, LN, TN, LU, TU, P, KG, RI, HXS, HSS, PB, PA, ST)
        sigma_mu = 0.0
        for corrector in (False, True):
            _complementarity(NA, UA, LN, TN, LU, TU, DTN, DLN, DTU, DLU, 0.0, sigma_mu, RCN, RCU, not corrector)
            _gradients(NC, NA, UA, LN, TN, LU, TU, RX, RU, RS, RIN, RIU, RCN, RCU, HXS, HSS, PV, GU, GS, qs)
            _direction(Ad, Bd, RD, P, KG, RI, HXS, HSS, PV, GU, GS, KF, DX, DU, DS, DPI)
            alpha = _row_steps(NC, NA, UA, LN, TN, LU, TU, RIN, RIU, RCN, RCU, DX, DU, DS, DTN, DLN, DTU, DLU)
            if not corrector:
                mu_aff = _complementarity(NA, UA, LN, TN, LU, TU, DTN, DLN, DTU, DLU, alpha, -1.0, RCN, RCU, False)
                sigma_mu = min(1.0, (mu_aff / mu) ** 3) * mu if mu > 0.0 else 0.0
        alpha = min(1.0, 0.995 * alpha)
        _advance(alpha, NA, UA, X, U, S, PI, TN, LN, TU, LU, DX, DU, DS, DPI, DTN, DLN, DTU, DLU)
    if best >= 0:
        X[:], U[:], S[:] = Xb, Ub, Sb
    return best


@njit(cache=True, error_model="numpy")
def _advance(alpha, NA, UA, X, U, S, PI, TN, LN, TU, LU, DX, DU, DS, DPI, DTN, DLN, DTU, DLU):
    """One step of length ``alpha`` along the Newton direction."""
    N, M = NA.shape[0], NA.shape[1]
    for k in range(N):
        for i in range(6):
            X[k + 1, i] += alpha * DX[k + 1, i]
            PI[k, i] += alpha * DPI[k, i]
        U[k, 0] += alpha * DU[k, 0]
        U[k, 1] += alpha * DU[k, 1]
        S[k] += alpha * DS[k]
        for r in range(M):
            if NA[k, r] > 0.0:
                TN[k, r] += alpha * DTN[k, r]
                LN[k, r] += alpha * DLN[k, r]
        for r in range(4):
            if UA[k, r] > 0.0:
                TU[k, r] += alpha * DTU[k, r]
                LU[k, r] += alpha * DLU[k, r]


@njit(cache=True, error_model="numpy")
def _lq_backward(Ad, Bd, c, Q, R, PT, UB, U, FIX, P, PV, KG, KF, Acl, PAc):
    """The LQ problem's Riccati recursion with the forces ``FIX`` holds (-1: at its lower bound,
    +1: at its upper, 2: at ``U``'s value, 0: free): the value functions ``P``, ``PV`` and the
    affine policy ``u_k = KG_k x_k + KF_k``. ``P_k = Q + K'RK + Acl' P Acl``, ``Acl = A + B K``:
    the cost of any affine policy, the optimal one's where the forces are free."""
    N = Ad.shape[0]
    for i in range(6):
        PV[N, i] = 0.0
        for j in range(6):
            P[N, i, j] = PT[i, j]
    PB, e, b = np.empty((6, 2)), np.empty(6), np.empty(6)  # one workspace for every stage
    for k in range(N - 1, -1, -1):
        _lq_stage(k, Ad, Bd, c, Q, R, UB, U, FIX, P, PV, KG, KF, Acl, PAc, PB, e, b)


@njit(cache=True, error_model="numpy")
def _lq_policy(k, Ad, Bd, c, R, UB, U, FIX, P, PV, KG, KF, PB):
    """Interval ``k``'s affine policy from ``P[k + 1]``, ``PV[k + 1]``: the free forces'
    stationarity ``Rbar u + B' P A x + B' (P c + p) = 0`` with the held forces' values in."""
    A, B, Pn = Ad[k], Bd[k], P[k + 1]
    for i in range(6):
        PB[i, 0] = PB[i, 1] = 0.0
        for l in range(6):
            PB[i, 0] += Pn[i, l] * B[l, 0]
            PB[i, 1] += Pn[i, l] * B[l, 1]
    r00, r01, r11 = R[0, 0], R[0, 1], R[1, 1]
    g0, g1 = 0.0, 0.0
    for i in range(6):
        r00 += B[i, 0] * PB[i, 0]
        r01 += B[i, 0] * PB[i, 1]
        r11 += B[i, 1] * PB[i, 1]
        g0 += PB[i, 0] * c[k, i] + B[i, 0] * PV[k + 1, i]  # B' (P c + p)
        g1 += PB[i, 1] * c[k, i] + B[i, 1] * PV[k + 1, i]
    f0, f1 = FIX[k, 0], FIX[k, 1]
    h0 = U[k, 0] if f0 == 2.0 else (UB[k, 0] if f0 < 0.0 else -UB[k, 1])  # the held values
    h1 = U[k, 1] if f1 == 2.0 else (UB[k, 2] if f1 < 0.0 else -UB[k, 3])
    free0, free1 = f0 == 0.0, f1 == 0.0
    both = free0 and free1
    det = r00 * r11 - r01 * r01
    for j in range(6):  # S = B' P A
        s0, s1 = 0.0, 0.0
        for l in range(6):
            s0 += PB[l, 0] * A[l, j]
            s1 += PB[l, 1] * A[l, j]
        if both:
            KG[k, 0, j] = -(r11 * s0 - r01 * s1) / det
            KG[k, 1, j] = -(r00 * s1 - r01 * s0) / det
        else:
            KG[k, 0, j] = -s0 / r00 if free0 else 0.0
            KG[k, 1, j] = -s1 / r11 if free1 else 0.0
    if both:
        KF[k, 0] = -(r11 * g0 - r01 * g1) / det
        KF[k, 1] = -(r00 * g1 - r01 * g0) / det
    else:
        KF[k, 0] = -(g0 + r01 * h1) / r00 if free0 else h0
        KF[k, 1] = -(g1 + r01 * h0) / r11 if free1 else h1


@njit(cache=True, error_model="numpy")
def _lq_stage(k, Ad, Bd, c, Q, R, UB, U, FIX, P, PV, KG, KF, Acl, PAc, PB, e, b):
    """One backward step: the policy of interval ``k``, then ``P[k]``, ``PV[k]`` (not at
    ``k = 0``: the initial state is given). ``PB``, ``e``, ``b``: workspace."""
    _lq_policy(k, Ad, Bd, c, R, UB, U, FIX, P, PV, KG, KF, PB)
    if k == 0:
        return
    A, B, Pn = Ad[k], Bd[k], P[k + 1]
    for i in range(6):  # Acl = A + B K, e = B kf + c (the closed loop's affine part)
        e[i] = c[k, i] + B[i, 0] * KF[k, 0] + B[i, 1] * KF[k, 1]
        for j in range(6):
            Acl[i, j] = A[i, j] + B[i, 0] * KG[k, 0, j] + B[i, 1] * KG[k, 1, j]
    for i in range(6):  # PAc = P Acl, b = P e + p
        bi = PV[k + 1, i]
        for l in range(6):
            bi += Pn[i, l] * e[l]
        b[i] = bi
        for j in range(6):
            a = 0.0
            for l in range(6):
                a += Pn[i, l] * Acl[l, j]
            PAc[i, j] = a
    rk0 = R[0, 0] * KF[k, 0] + R[0, 1] * KF[k, 1]
    rk1 = R[0, 1] * KF[k, 0] + R[1, 1] * KF[k, 1]
    for i in range(6):
        a = KG[k, 0, i] * rk0 + KG[k, 1, i] * rk1
        for l in range(6):
            a += Acl[l, i] * b[l]
        PV[k, i] = a
        rK0 = R[0, 0] * KG[k, 0, i] + R[0, 1] * KG[k, 1, i]
        rK1 = R[0, 1] * KG[k, 0, i] + R[1, 1] * KG[k, 1, i]
        for j in range(i, 6):
            a = Q[i, j] + KG[k, 0, j] * rK0 + KG[k, 1, j] * rK1
            for l in range(6):
                a += Acl[l, i] * PAc[l, j]
            P[k, i, j] = a
            P[k, j, i] = a


@njit(cache=True, error_model="numpy")
def _lq_factor(Ad, Bd, c, Q, R, PT, UB, UH, FIX, P, PV, KG, KF):
    """The Riccati recursion of the LQ problem for the working set ``FIX`` (the held forces'
    values: their bounds, or ``UH`` where ``FIX`` is 2) into ``P``, ``PV``, ``KG``, ``KF``:
    everything of the solve but the initial state, so the preparation phase runs it."""
    Acl, PAc = np.empty((6, 6)), np.empty((6, 6))
    _lq_backward(Ad, Bd, c, Q, R, PT, UB, UH, FIX, P, PV, KG, KF, Acl, PAc)


@njit(cache=True, error_model="numpy")
def _lq_roll(Ad, Bd, c, e0, KG, KF, X, U):
    """The affine policy flown from ``e0``: ``X``, ``U``."""
    N = Ad.shape[0]
    for i in range(6):
        X[0, i] = e0[i]
    for k in range(N):
        for j in range(2):
            a = KF[k, j]
            for i in range(6):
                a += KG[k, j, i] * X[k, i]
            U[k, j] = a
        for i in range(6):
            a = c[k, i] + Bd[k, i, 0] * U[k, 0] + Bd[k, i, 1] * U[k, 1]
            for j in range(6):
                a += Ad[k, i, j] * X[k, j]
            X[k + 1, i] = a


@njit(cache=True, error_model="numpy")
def _free_forces(R, B, Pn, f0, f1, g0, g1):
    """The free forces' step ``-Rbar_ff^-1 g_f`` of an interval (``Rbar = R + B' P B``; held
    forces, ``f != 0``, stay: 0)."""
    r00, r01, r11 = R[0, 0], R[0, 1], R[1, 1]
    for i in range(6):
        pb0, pb1 = 0.0, 0.0
        for l in range(6):
            pb0 += Pn[i, l] * B[l, 0]
            pb1 += Pn[i, l] * B[l, 1]
        r00 += B[i, 0] * pb0
        r01 += B[i, 0] * pb1
        r11 += B[i, 1] * pb1
    if f0 == 0.0 and f1 == 0.0:
        det = r00 * r11 - r01 * r01
        return -(r11 * g0 - r01 * g1) / det, -(r00 * g1 - r01 * g0) / det
    return (-g0 / r00 if f0 == 0.0 else 0.0), (-g1 / r11 if f1 == 0.0 else 0.0)


@njit(cache=True, error_model="numpy")
def _lq_response(k, c0, c1, Ad, Bd, R, P, KG, FIX, ZX, ZU, ZV):
    """The plan's response to a unit multiplier on a node row ``c . (x_k[0], x_k[1]) >= b``
    (the linear cost ``-c . x_k`` it adds) for the factorization held: states ``ZX``, forces
    ``ZU``, the value functions' gradients ``ZV`` (the costates' part)."""
    N = Ad.shape[0]
    for i in range(N + 1):
        for j in range(6):
            ZV[i, j] = 0.0
    ZV[k, 0], ZV[k, 1] = -c0, -c1
    for i in range(k, N):
        ZU[i, 0] = ZU[i, 1] = 0.0
    w = np.empty(6)
    for i in range(k - 1, -1, -1):  # the linear terms' recursion (no defects, held forces fixed)
        B, A, Pn = Bd[i], Ad[i], P[i + 1]
        g0, g1 = 0.0, 0.0
        for l in range(6):
            g0 += B[l, 0] * ZV[i + 1, l]
            g1 += B[l, 1] * ZV[i + 1, l]
        k0, k1 = _free_forces(R, B, Pn, FIX[i, 0], FIX[i, 1], g0, g1)
        ZU[i, 0], ZU[i, 1] = k0, k1
        if i == 0:
            break
        for l in range(6):  # w = P (B kf) + v'
            a = ZV[i + 1, l]
            for m in range(6):
                a += Pn[l, m] * (B[m, 0] * k0 + B[m, 1] * k1)
            w[l] = a
        rk0, rk1 = R[0, 0] * k0 + R[0, 1] * k1, R[0, 1] * k0 + R[1, 1] * k1
        bw0, bw1 = 0.0, 0.0
        for l in range(6):
            bw0 += B[l, 0] * w[l]
            bw1 += B[l, 1] * w[l]
        for j in range(6):  # v = K' R kf + Acl' w, Acl' w = A' w + K' (B' w)
            a = KG[i, 0, j] * (rk0 + bw0) + KG[i, 1, j] * (rk1 + bw1)
            for l in range(6):
                a += A[l, j] * w[l]
            ZV[i, j] = a
    for j in range(6):
        ZX[0, j] = 0.0
    for i in range(N):
        for j in range(2):
            a = ZU[i, j]
            for l in range(6):
                a += KG[i, j, l] * ZX[i, l]
            ZU[i, j] = a
        for l in range(6):
            a = Bd[i, l, 0] * ZU[i, 0] + Bd[i, l, 1] * ZU[i, 1]
            for m in range(6):
                a += Ad[i, l, m] * ZX[i, m]
            ZX[i + 1, l] = a


#: The most node rows the active set holds at once (more: the interior point's QP).
MAX_NODE_ROWS = 24


@njit(cache=True, error_model="numpy")
def _lq_feedback(Ad, Bd, c, e0, Q, R, PT, NC, NB, NA, UB, UH, FIX, WN, w, P, PV, KG, KF, X, U, S, max_it):
    """The QP from the factorization ``_lq_factor`` left for ``FIX`` (the feedback phase: a
    forward pass when the guess holds): a primal-dual active set over the forces (``FIX``) and
    the node rows at zero slack (``WN``: ``c . x_k = b``, each by its response to a unit
    multiplier on that factorization, and their Schur complement). Forces: every held one
    whose multiplier pushes off its bound let go, every free one past its bound held, then a
    Riccati recursion again. Node rows one at a time (consecutive nodes' rows are nearly
    parallel, so adding all at once swings the multipliers): the most negative multiplier's
    dropped, else the most broken row added. Returns the passes (``X``, ``U`` the optimum,
    ``S = 0``), -1 if unsettled within ``max_it``, -2 where the settled slack would be
    positive (a node's multipliers above ``w``) or the rows too many or dependent: the
    interior point's QP."""
    N, M = NC.shape[0], NC.shape[1]
    X0, U0 = np.empty_like(X), np.empty_like(U)
    # the rows' responses: allocated when the first node row joins (most QPs have none)
    ZX, ZU, ZV = np.empty((1, N + 1, 6)), np.empty((1, N, 2)), np.empty((1, N + 1, 6))
    rk, rr = np.empty(MAX_NODE_ROWS, np.int64), np.empty(MAX_NODE_ROWS, np.int64)
    nu = np.empty(MAX_NODE_ROWS)
    Acl, PAc = np.empty((6, 6)), np.empty((6, 6))
    m = 0
    for k in range(N):
        for r in range(M):
            if WN[k, r] > 0.0 and NA[k, r] > 0.0 and m < MAX_NODE_ROWS:
                rk[m], rr[m] = k, r
                m += 1
            else:
                WN[k, r] = 0.0
    fresh = 0  # the slots whose responses are for the factorization held
    for it in range(max_it):
        if m > 0 and ZX.shape[0] == 1:
            ZX, ZU = np.empty((MAX_NODE_ROWS, N + 1, 6)), np.empty((MAX_NODE_ROWS, N, 2))
            ZV = np.empty((MAX_NODE_ROWS, N + 1, 6))
        for j in range(fresh, m):
            _lq_response(rk[j] + 1, NC[rk[j], rr[j], 0], NC[rk[j], rr[j], 1], Ad, Bd, R, P, KG, FIX, ZX[j], ZU[j],
                         ZV[j])
        fresh = m
        _lq_roll(Ad, Bd, c, e0, KG, KF, X0, U0)
        if not _node_multipliers(m, rk, rr, NC, NB, X0, ZX, nu):
            return -2
        _combine(m, nu, X0, U0, ZX, ZU, X, U)
        if _force_changes(Bd, R, P, PV, UB, FIX, X, U, ZV, nu, m) > 0:
            _lq_backward(Ad, Bd, c, Q, R, PT, UB, UH, FIX, P, PV, KG, KF, Acl, PAc)
            fresh = 0
            continue
        change = _node_change(m, rk, rr, nu, NC, NB, NA, WN, X)
        if change == 0:
            return it + 1 if _slack_zero(m, rk, nu, w, S) else -2
        if change < 0:  # slot -change - 1 dropped: the last slot takes its place
            j = -change - 1
            m -= 1
            rk[j], rr[j] = rk[m], rr[m]
            ZX[j], ZU[j], ZV[j] = ZX[m], ZU[m], ZV[m]
            fresh = m
        elif m == MAX_NODE_ROWS:
            return -2
        else:  # the row (change - 1) // M, (change - 1) % M added in slot m
            rk[m], rr[m] = (change - 1) // M, (change - 1) % M
            m += 1
    return -1


@njit(cache=True, error_model="numpy")
def _slack_zero(m, rk, nu, w, S):
    """Zero slacks are optimal where no node's multipliers exceed ``w`` (the slack's weight:
    beyond it the slack pays less than the rows): ``S = 0``, True; else False."""
    for j in range(m):
        total = 0.0
        for q in range(m):
            if rk[q] == rk[j]:
                total += nu[q]
        if total > w:
            return False
    for k in range(S.shape[0]):
        S[k] = 0.0
    return True


@njit(cache=True, error_model="numpy")
def _node_multipliers(m, rk, rr, NC, NB, X0, ZX, nu):
    """The working node rows' multipliers: ``G nu = b - C x0`` with ``G_ij = c_i . z_j`` at row
    i's node (the rows' Schur complement), by Gaussian elimination with partial pivoting; False
    if ``G`` is singular (dependent rows)."""
    if m == 0:
        return True
    G = np.empty((m, m + 1))
    for i in range(m):
        k, r = rk[i] + 1, rr[i]
        c0, c1 = NC[rk[i], r, 0], NC[rk[i], r, 1]
        for j in range(m):
            G[i, j] = c0 * ZX[j, k, 0] + c1 * ZX[j, k, 1]
        G[i, m] = NB[rk[i], r] - (c0 * X0[k, 0] + c1 * X0[k, 1])
    scale = 0.0
    for i in range(m):
        scale = max(scale, abs(G[i, i]))
    for col in range(m):
        piv = col
        for i in range(col + 1, m):
            if abs(G[i, col]) > abs(G[piv, col]):
                piv = i
        if not abs(G[piv, col]) > 1e-12 * scale:
            return False
        if piv != col:
            for j in range(m + 1):
                G[col, j], G[piv, j] = G[piv, j], G[col, j]
        for i in range(col + 1, m):
            f = G[i, col] / G[col, col]
            for j in range(col, m + 1):
                G[i, j] -= f * G[col, j]
    for i in range(m - 1, -1, -1):
        a = G[i, m]
        for j in range(i + 1, m):
            a -= G[i, j] * nu[j]
        nu[i] = a / G[i, i]
    return True


@njit(cache=True, error_model="numpy")
def _combine(m, nu, X0, U0, ZX, ZU, X, U):
    """The plan with the node rows' multipliers: ``x0 + sum nu_j z_j``."""
    for i in range(X.shape[0]):
        for j in range(6):
            a = X0[i, j]
            for q in range(m):
                a += nu[q] * ZX[q, i, j]
            X[i, j] = a
    for i in range(U.shape[0]):
        for j in range(2):
            a = U0[i, j]
            for q in range(m):
                a += nu[q] * ZU[q, i, j]
            U[i, j] = a


@njit(cache=True, error_model="numpy")
def _force_changes(Bd, R, P, PV, UB, FIX, X, U, ZV, nu, m):
    """The forces' working set checked (``FIX`` changed in place): a free force past its bound
    held, a held one whose multiplier ``R u + B' pi`` pushes off its bound let go (``pi`` the
    costate, the node rows' part in). Returns the changes."""
    N = U.shape[0]
    changes = 0
    pi = np.empty(6)
    for k in range(N):
        for j in range(2):
            f = FIX[k, j]
            if f == 2.0:
                continue
            if f == 0.0:
                if U[k, j] < UB[k, 2 * j]:
                    FIX[k, j] = -1.0
                    changes += 1
                elif U[k, j] > -UB[k, 2 * j + 1]:
                    FIX[k, j] = 1.0
                    changes += 1
                continue
            for i in range(6):
                a = PV[k + 1, i]
                for l in range(6):
                    a += P[k + 1, i, l] * X[k + 1, l]
                for q in range(m):
                    a += nu[q] * ZV[q, k + 1, i]
                pi[i] = a
            g = R[j, 0] * U[k, 0] + R[j, 1] * U[k, 1]
            for i in range(6):
                g += Bd[k, i, j] * pi[i]
            if g * f > 0.0:
                FIX[k, j] = 0.0
                changes += 1
    return changes


@njit(cache=True, error_model="numpy")
def _node_change(m, rk, rr, nu, NC, NB, NA, WN, X):
    """One change of the node rows' working set (``WN`` in place): the row of the most negative
    multiplier dropped (returns ``-(slot + 1)``), else the most broken row at zero slack added
    (returns ``k * M + r + 1``), else 0."""
    N, M = NC.shape[0], NC.shape[1]
    worst, j_worst = 0.0, -1
    for j in range(m):
        if nu[j] < worst:
            worst, j_worst = nu[j], j
    if j_worst >= 0:
        WN[rk[j_worst], rr[j_worst]] = 0.0
        return -(j_worst + 1)
    worst, add = 0.0, -1
    for k in range(N):
        for r in range(M):
            if NA[k, r] > 0.0 and WN[k, r] == 0.0:
                gap = NC[k, r, 0] * X[k + 1, 0] + NC[k, r, 1] * X[k + 1, 1] - NB[k, r]
                if gap < -1e-10 * (1.0 + abs(NB[k, r])) and gap < worst:
                    worst, add = gap, k * M + r
    if add < 0:
        return 0
    WN[add // M, add % M] = 1.0
    return add + 1
