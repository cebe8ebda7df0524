"""The compiled loops of :mod:`rhcflight.autopilot.kernels`: plain Python over floats, for numba.

The one source of the compiled numerics, built two ways: ahead of time into an extension module
(:mod:`rhcflight.autopilot.kernel_build`, ``make`` runs it; loaded without importing numba), or,
when that module is missing or older than this file, by numba's JIT at the first call (its
on-disk cache: ``__pycache__`` beside this file). Both from the same functions, tested equal
(``tests/test_kernels.py``). The entry points write into arrays the caller allocates (C order,
float64: :data:`SIGNATURES`, the types the ahead-of-time build exports); the others are inlined
helpers.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import riccati_loops
from .riccati_loops import _ipm_solve, _lq_factor, _lq_feedback  # noqa: F401 - entry points of this module's build

_A1, _A2, _A3 = "f8[::1]", "f8[:, ::1]", "f8[:, :, ::1]"
#: Each entry point's type, for the ahead-of-time build (what kernels.py passes, nothing else).
SIGNATURES = {
    "_linearize_nodes": f"void({_A2},{_A2},{_A2},{_A1},f8,f8,f8,f8,f8,f8,{_A1},f8,{_A2},{_A2},{_A3},{_A3},{_A2})",
    "_condense": f"void({_A3},{_A3},{_A2},{_A1},{_A3},{_A2})",
    "_costates": f"void({_A3},{_A2},{_A2},{_A2},{_A2},{_A2},{_A1})",
    "_kf_step": f"void({_A1},{_A2},{','.join(['f8'] * 13)},{_A1},{_A2})",
    "_kf_fuse": f"void({_A1},{_A2},{_A1},{_A1},{_A1},{_A2})",
    "_kf_update": f"void({_A1},{_A2},{_A2},{_A1},{','.join(['f8'] * 10)},{_A1},f8,f8,f8,{_A1},{_A2})",
    "_fence_rows": f"void({_A2},{_A2},{_A2},f8,f8,f8,f8,{_A3},{_A2})",
    "_angle_gap": f"f8({_A2},{_A2})",
    "_plan_of": f"f8({_A2},{_A2},{_A1},{_A1},{_A2},{_A1},{_A1},{_A2},{_A2})",
    "_target_offset": f"void({_A1},{','.join(['f8'] * 12)},{_A1})",
    "_rk4_rollout": f"void({_A2},{_A3},f8,f8,f8,f8,f8,f8,{_A1},f8,{_A3})",
    "_sample_numbers": f"void({_A1},{_A1},{_A1},{_A1},{_A1},{','.join(['f8'] * 11)},{_A2},{_A1})",
    "_retarget_numbers": f"void({_A1},{_A1},{','.join(['f8'] * 13)},{_A1})",
    "_shift_states": f"void({_A2},{_A1},{_A1},{_A2})",
    **riccati_loops.SIGNATURES,  # the structured QP solver's (its own source, one build)
}


@njit(cache=True)
def _rates_jac(z, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, f, A, B):
    """Eq. 17 at one state into ``f`` and its Jacobians into ``A``, ``B`` (every entry written);
    the same expressions as :func:`rhcflight.common.vehicle.polar_rates_and_jacobian`."""
    r, b, th, rd, bd, thd = z[0], z[1], z[2], z[3], z[4], z[5]
    fsum = u0 + u1
    c, s = np.cos(th - b), np.sin(th - b)
    inv_m, inv_r = 1.0 / m, 1.0 / r
    fc_m, fs_m = fsum * c * inv_m, fsum * s * inv_m
    f[0], f[1], f[2] = rd, bd, thd
    f[3] = r * bd * bd - eta * inv_m * rd + fc_m + b3
    f[4] = -eta * inv_m * bd + (fs_m - 2.0 * rd * bd) / r + b4
    f[5] = (-psi * thd + (u0 - u1) * rJ) / J + b5
    for i in range(6):
        for j in range(6):
            A[i, j] = 0.0
        B[i, 0] = 0.0
        B[i, 1] = 0.0
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3, 3] = -eta * inv_m
    A[5, 5] = -psi / J
    B[5, 0] = rJ / J
    B[5, 1] = -rJ / J
    fc_mr = fc_m * inv_r
    A[3, 0] = bd * bd
    A[3, 1] = fs_m
    A[3, 2] = -fs_m
    A[3, 4] = 2.0 * r * bd
    B[3, 0] = B[3, 1] = c * inv_m
    A[4, 0] = (2.0 * rd * bd - fs_m) * inv_r * inv_r
    A[4, 1] = -fc_mr
    A[4, 2] = fc_mr
    A[4, 3] = -2.0 * bd * inv_r
    A[4, 4] = -eta * inv_m - 2.0 * rd * inv_r
    B[4, 0] = B[4, 1] = s * inv_m * inv_r


@njit(cache=True)
def _chain(Ai, a, D, E, Dout, Eout):
    """``Dout = Ai + a Ai @ D``, ``Eout = Bi + a Ai @ E`` (``Eout`` holds ``Bi`` on entry).

    ``Ai`` is eq. 17's Jacobian (:func:`_rates_jac`): rows 0-2 pick the rates (``A[i, i + 3] =
    1``, nothing else), row 5 has ``A[5, 5]`` alone; only rows 3 and 4 are dense. The product
    row by row on that pattern: the same sums, the zero terms left out (finite values: the same
    bits), a third of the multiplications (the RK4 chain was most of the linearization)."""
    for j in range(6):
        for i in range(3):
            Dout[i, j] = Ai[i, j] + a * D[i + 3, j]
        for i in range(3, 5):
            acc = 0.0
            for k in range(6):
                acc += Ai[i, k] * D[k, j]
            Dout[i, j] = Ai[i, j] + a * acc
        Dout[5, j] = Ai[5, j] + a * (Ai[5, 5] * D[5, j])
    for j in range(2):
        for i in range(3):
            Eout[i, j] = Eout[i, j] + a * E[i + 3, j]
        for i in range(3, 5):
            acc = 0.0
            for k in range(6):
                acc += Ai[i, k] * E[k, j]
            Eout[i, j] = Eout[i, j] + a * acc
        Eout[5, j] = Eout[5, j] + a * (Ai[5, 5] * E[5, j])


@njit(cache=True)
def _rk4_batch(Z, U, h, m, eta, psi, J, rJ, bias, Zn, Ad, Bd):
    N = Z.shape[0]
    f1, f2, f3, f4 = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    A1, A2, A3, A4 = np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6))
    B1, B2, B3, B4 = np.empty((6, 2)), np.empty((6, 2)), np.empty((6, 2)), np.empty((6, 2))
    d2, d3, d4 = np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6))
    zs = np.empty(6)
    b3, b4, b5 = bias[0], bias[1], bias[2]
    for n in range(N):
        z = Z[n]
        u0, u1 = U[n, 0], U[n, 1]
        _rates_jac(z, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, f1, A1, B1)
        for i in range(6):
            zs[i] = z[i] + 0.5 * h * f1[i]
        _rates_jac(zs, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, f2, A2, B2)
        _chain(A2, 0.5 * h, A1, B1, d2, B2)  # B2 becomes e2
        for i in range(6):
            zs[i] = z[i] + 0.5 * h * f2[i]
        _rates_jac(zs, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, f3, A3, B3)
        _chain(A3, 0.5 * h, d2, B2, d3, B3)  # B3 becomes e3
        for i in range(6):
            zs[i] = z[i] + h * f3[i]
        _rates_jac(zs, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, f4, A4, B4)
        _chain(A4, h, d3, B3, d4, B4)  # B4 becomes e4
        w = h / 6.0
        for i in range(6):
            Zn[n, i] = z[i] + w * (f1[i] + 2.0 * f2[i] + 2.0 * f3[i] + f4[i])
            for j in range(6):
                Ad[n, i, j] = (1.0 if i == j else 0.0) + w * (A1[i, j] + 2.0 * d2[i, j] + 2.0 * d3[i, j] + d4[i, j])
            for j in range(2):
                Bd[n, i, j] = w * (B1[i, j] + 2.0 * B2[i, j] + 2.0 * B3[i, j] + B4[i, j])



@njit(cache=True)
def _rates(z, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, f):
    """Eq. 17 at one state into ``f``: :func:`_rates_jac`'s rates alone, the same expressions."""
    r, b, th, rd, bd, thd = z[0], z[1], z[2], z[3], z[4], z[5]
    fsum = u0 + u1
    c, s = np.cos(th - b), np.sin(th - b)
    inv_m = 1.0 / m
    f[0], f[1], f[2] = rd, bd, thd
    f[3] = r * bd * bd - eta * inv_m * rd + fsum * c * inv_m + b3
    f[4] = -eta * inv_m * bd + (fsum * s * inv_m - 2.0 * rd * bd) / r + b4
    f[5] = (-psi * thd + (u0 - u1) * rJ) / J + b5


@njit(cache=True)
def _rk4_rollout(Z0, U, h, m, eta, psi, J, rJ, bias, r_floor, Z):
    """:func:`rhcflight.autopilot.prediction.rk4_rollout` of ``C`` plans: ``Z0`` (C, 6), ``U``
    (C, N, 2) into ``Z`` (C, N + 1, 6), the same expressions in the same order (``r`` kept at
    least ``r_floor`` after each step; NaN stays NaN, as numpy's ``maximum`` keeps it)."""
    C, N = U.shape[0], U.shape[1]
    k1, k2, k3, k4, zs = np.empty(6), np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    b3, b4, b5 = bias[0], bias[1], bias[2]
    hh, w = 0.5 * h, h / 6.0
    for c in range(C):
        for i in range(6):
            Z[c, 0, i] = Z0[c, i]
        for k in range(N):
            z = Z[c, k]
            u0, u1 = U[c, k, 0], U[c, k, 1]
            _rates(z, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, k1)
            for i in range(6):
                zs[i] = z[i] + hh * k1[i]
            _rates(zs, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, k2)
            for i in range(6):
                zs[i] = z[i] + hh * k2[i]
            _rates(zs, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, k3)
            for i in range(6):
                zs[i] = z[i] + h * k3[i]
            _rates(zs, u0, u1, m, eta, psi, J, rJ, b3, b4, b5, k4)
            for i in range(6):
                Z[c, k + 1, i] = z[i] + w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            r = Z[c, k + 1, 0]
            if r < r_floor:
                Z[c, k + 1, 0] = r_floor


@njit(cache=True)
def _linearize_nodes(Zbar, Ubar, Zr, Ur, h, m, eta, psi, J, rJ, bias, r_floor, Zc, Zn, Ad, Bd, c):
    N = Ubar.shape[0]
    for n in range(N):
        for i in range(6):
            Zc[n, i] = Zbar[n, i]
        if Zc[n, 0] < r_floor:
            Zc[n, 0] = r_floor
    _rk4_batch(Zc, Ubar, h, m, eta, psi, J, rJ, bias, Zn, Ad, Bd)
    for n in range(N):
        for i in range(6):
            a = 0.0
            for j in range(6):
                a += Ad[n, i, j] * (Zc[n, j] - Zr[n, j])
            b = 0.0
            for j in range(2):
                b += Bd[n, i, j] * (Ubar[n, j] - Ur[j])
            c[n, i] = Zn[n, i] - Zr[n + 1, i] - a - b


@njit(cache=True)
def _condense(Ad, Bd, c, e0, G, h):
    N = Ad.shape[0]
    prev = e0.copy()
    for k in range(N):
        for i in range(6):
            a = 0.0
            for j in range(6):
                a += Ad[k, i, j] * prev[j]
            h[k, i] = a + c[k, i]
        for i in range(6):
            prev[i] = h[k, i]
        for i in range(6):  # G[k] = A_k G[k-1]: its columns of v_k and later are zero
            for col in range(2 * k):
                a = 0.0
                for j in range(6):
                    a += Ad[k, i, j] * G[k - 1, j, col]
                G[k, i, col] = a
            G[k, i, 2 * k] = Bd[k, i, 0]
            G[k, i, 2 * k + 1] = Bd[k, i, 1]


@njit(cache=True)
def _costates(Ad, d, Qd, PT, phi, mu, y0):
    N = Ad.shape[0]
    for i in range(6):
        a = 0.0
        for j in range(6):
            a += PT[i, j] * d[N, j]
        mu[N - 1, i] = -a - phi[N - 1, i]
    for jn in range(N - 1, 0, -1):
        for i in range(6):
            a = 0.0
            for r in range(6):
                a += Ad[jn, r, i] * mu[jn, r]
            for j in range(6):
                a -= Qd[i, j] * d[jn, j]
            mu[jn - 1, i] = a - phi[jn - 1, i]
    for i in range(6):
        a = 0.0
        for r in range(6):
            a += Ad[0, r, i] * mu[0, r]
        for j in range(6):
            a -= Qd[i, j] * d[0, j]
        y0[i] = a


@njit(cache=True)
def _kf_rates(z, u0, u1, m, eta, psi, J, rJ, b0, b1, b2, fx, fy, f, A, B):
    """The disturbed eq. 17 of the estimator: the floor-frame force turned into polar accelerations
    at the stage's own ``beta`` and ``r`` (as ``DisturbanceKF._rk4``)."""
    cb, sb = np.cos(z[1]), np.sin(z[1])
    _rates_jac(z, u0, u1, m, eta, psi, J, rJ, b0 + fx * cb + fy * sb, b1 + (fy * cb - fx * sb) / z[0], b2, f, A, B)


@njit(cache=True)
def _kf_step(x, P, u0, u1, h, m, eta, psi, J, rJ, accel_std, bias_rate, force_rate, th_scale, gain_rate, xn, Pn):
    """One step of the filter, 11 states (``DisturbanceKF``) or 13 (``FanGainKF``: the fans'
    gains scale the forces, their Jacobian columns are ``B_i u_i``, no heading bias)."""
    n = x.shape[0]
    b0, b1, b2, fx, fy = x[6], x[7], x[8], x[9], x[10]
    c0, c1 = u0, u1  # the forces commanded (the gains' columns)
    if n == 13:
        u0, u1 = x[11] * u0, x[12] * u1
    f1, f2, f3, f4 = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    A6, As, B6, Bs = np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 2)), np.empty((6, 2))  # A6, B6: at x
    zs = np.empty(6)
    z = x[:6]
    _kf_rates(z, u0, u1, m, eta, psi, J, rJ, b0, b1, b2, fx, fy, f1, A6, B6)
    for i in range(6):
        zs[i] = z[i] + 0.5 * h * f1[i]
    _kf_rates(zs, u0, u1, m, eta, psi, J, rJ, b0, b1, b2, fx, fy, f2, As, Bs)
    for i in range(6):
        zs[i] = z[i] + 0.5 * h * f2[i]
    _kf_rates(zs, u0, u1, m, eta, psi, J, rJ, b0, b1, b2, fx, fy, f3, As, Bs)
    for i in range(6):
        zs[i] = z[i] + h * f3[i]
    _kf_rates(zs, u0, u1, m, eta, psi, J, rJ, b0, b1, b2, fx, fy, f4, As, Bs)
    w = h / 6.0
    for i in range(6):
        xn[i] = z[i] + w * (f1[i] + 2.0 * f2[i] + 2.0 * f3[i] + f4[i])
    for i in range(6, n):
        xn[i] = x[i]
    # the covariance: F = I + hA + (hA)^2 / 2 with A the Jacobian at x (DisturbanceKF._step); the
    # first stage's (the biases are constants of the rates: they do not enter it)
    r = max(z[0], 0.1)
    cb, sb = np.cos(z[1]), np.sin(z[1])
    A = np.zeros((n, n))
    for i in range(6):
        for j in range(6):
            A[i, j] = A6[i, j]
        if n == 13:  # d f / d g_j = B_j u_j
            A[i, 11], A[i, 12] = B6[i, 0] * c0, B6[i, 1] * c1
    A[3, 6] = A[4, 7] = A[5, 8] = 1.0
    ft = fy * cb - fx * sb
    A[3, 1] += ft
    A[4, 1] += -(fx * cb + fy * sb) / r
    A[4, 0] += -ft / (r * r)
    A[3, 9], A[3, 10], A[4, 9], A[4, 10] = cb, sb, -sb / r, cb / r
    F = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += A[i, k] * A[k, j]
            F[i, j] = (1.0 if i == j else 0.0) + h * A[i, j] + 0.5 * h * h * acc
    FP = F @ P
    Pn[:, :] = FP @ F.T
    q = np.zeros(n)
    q[3], q[4], q[5] = accel_std, accel_std / r, accel_std * th_scale
    q[6], q[7], q[8], q[9], q[10] = bias_rate, bias_rate / r, bias_rate * th_scale, force_rate, force_rate
    if n == 13:
        q[8] = 0.0
        q[11] = q[12] = gain_rate
    for i in range(n):
        Pn[i, i] += q[i] * q[i] * h


@njit(cache=True)
def _kf_fuse(x, P, innov, meas_var, xn, Pn):
    """Fuse a measurement of the first 6 states: ``K = P H' S^-1``, ``S = P[:6, :6] + R``,
    through S's Cholesky factor (S is symmetric positive definite)."""
    S = P[:6, :6].copy()
    for i in range(6):
        S[i, i] += meas_var[i]
    L = np.zeros((6, 6))
    for i in range(6):
        for j in range(i + 1):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = np.sqrt(acc) if i == j else acc / L[j, j]
    # Kt = S^-1 P[:6, :] (11 right-hand sides): forward then back substitution
    Kt = P[:6, :].copy()
    n = P.shape[0]
    for c in range(n):
        for i in range(6):
            acc = Kt[i, c]
            for k in range(i):
                acc -= L[i, k] * Kt[k, c]
            Kt[i, c] = acc / L[i, i]
        for i in range(5, -1, -1):
            acc = Kt[i, c]
            for k in range(i + 1, 6):
                acc -= L[k, i] * Kt[k, c]
            Kt[i, c] = acc / L[i, i]
    for i in range(n):
        acc = x[i]
        for k in range(6):
            acc += Kt[k, i] * innov[k]
        xn[i] = acc
    for i in range(n):
        for j in range(n):
            acc = P[i, j]
            for k in range(6):
                acc -= Kt[k, i] * P[k, j]
            Pn[i, j] = acc
    for i in range(n):  # kept symmetric against round-off
        for j in range(i):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            Pn[i, j] = Pn[j, i] = v


@njit(cache=True)
def _kf_update(x, P, U, H, m, eta, psi, J, rJ, accel_std, bias_rate, force_rate, th_scale, gain_rate, Z, pos_std,
               angle_std, vel_std, xn, Pn):
    """:meth:`rhcflight.autopilot.estimator.DisturbanceKF.update` in one call: the steps ``(U[k],
    H[k])`` of :func:`_kf_step` to the measurement's time, the innovation (its angles wrapped as
    ``x - 2 pi rint(x / 2 pi)``: ``math.remainder``'s value, exactly x within pi), the measurement
    variances at the predicted radius (``DisturbanceKF._meas_var``) and :func:`_kf_fuse`."""
    n = x.shape[0]
    xa, Pa = x.copy(), P.copy()
    xb, Pb = np.empty(n), np.empty((n, n))
    for k in range(H.shape[0]):
        _kf_step(xa, Pa, U[k, 0], U[k, 1], H[k], m, eta, psi, J, rJ, accel_std, bias_rate, force_rate, th_scale,
                 gain_rate, xb, Pb)
        xa[:] = xb
        Pa[:, :] = Pb
    two_pi = 2.0 * np.pi
    innov = np.empty(6)
    for i in range(6):
        innov[i] = Z[i] - xa[i]
    for i in (1, 2):
        innov[i] = innov[i] - two_pi * np.rint(innov[i] / two_pi)
    r = max(xa[0], 0.1)
    mv = np.empty(6)
    mv[0], mv[1], mv[2] = pos_std * pos_std, (pos_std / r) * (pos_std / r), angle_std * angle_std
    mv[3], mv[4], mv[5] = vel_std * vel_std, (vel_std / r) * (vel_std / r), vel_std * vel_std
    _kf_fuse(xa, Pa, innov, mv, xn, Pn)


@njit(cache=True)
def _fence_rows(Zbar, Zr, F, r_floor, h, margin, active, grad, lo):
    """The fences' QP rows about the nominal into ``grad`` (F, N, 2) and ``lo`` (F, N): the same
    expressions as :func:`rhcflight.autopilot.rhc_qp.fence_rows` (its notes)."""
    N = Zbar.shape[0] - 1
    for k in range(N):
        r = max(Zbar[k + 1, 0], r_floor)
        cb, sb = np.cos(Zbar[k + 1, 1]), np.sin(Zbar[k + 1, 1])
        rb = r * Zbar[k + 1, 4]
        chord2 = (Zbar[k + 1, 3] * Zbar[k + 1, 3] + rb * rb) * (h * h)
        d0, d1 = Zbar[k + 1, 0] - Zr[k + 1, 0], Zbar[k + 1, 1] - Zr[k + 1, 1]
        for j in range(F.shape[0]):
            cx, cy, rad, sign = F[j, 0], F[j, 1], F[j, 2], F[j, 3]
            pc = cx * cb + cy * sb
            D = np.sqrt(max(r * r - 2.0 * r * pc + (cx * cx + cy * cy), 1e-18))
            kk = sign / D
            g0, g1 = kk * (r - pc), (kk * r) * (cx * sb - cy * cb)
            grad[j, k, 0], grad[j, k, 1] = g0, g1
            g = sign * (D - rad)
            if g > active:
                lo[j, k] = -np.inf
            else:
                sag = chord2 * (1.0 / (8.0 * rad)) if sign > 0 else 0.0
                lo[j, k] = (margin - g) + sag + g0 * d0 + g1 * d1


@njit(cache=True)
def _trim_phase(m, eta, psi, J, rJ, xi, rho, br, bb, bt, out):
    """``(thrust, torque, phi, dthrust/drho, dphi/drho)`` into ``out``: the same expressions as
    :func:`rhcflight.autopilot.target._trim_and_phase`."""
    fc = -m * (rho * xi * xi + br)
    fs = eta * rho * xi - m * rho * bb
    dfc, dfs = -m * xi * xi, eta * xi - m * bb
    thrust = np.hypot(fc, fs)
    out[0], out[1], out[2] = thrust, (psi * xi - J * bt) / rJ, np.arctan2(fs, fc)
    out[3], out[4] = (fc * dfc + fs * dfs) / thrust, (fc * dfs - fs * dfc) / (thrust * thrust)


@njit(cache=True)
def _target_offset(cst, xi, rho, b0, b1, b2, gs, gp, dr, db, lo, hi, steps, out):
    """:func:`rhcflight.autopilot.target.cost_optimal_target`'s Gauss-Newton, the same expressions
    in the same order: ``cst`` is ``(m, eta, psi, J, r_J)``, ``Q``'s ``(r, beta, theta)`` block and
    ``R`` row by row; ``lo``, ``hi`` the offset's bounds; ``(dr, dbeta)`` into ``out``. The phase
    difference is wrapped as ``x - 2 pi rint(x / 2 pi)``: ``math.remainder``'s value (exactly x
    within pi), which numba lacks."""
    m, eta, psi, J, rJ = cst[0], cst[1], cst[2], cst[3], cst[4]
    q00, q01, q02, q10, q11, q12, q20, q21, q22 = cst[5], cst[6], cst[7], cst[8], cst[9], cst[10], cst[11], cst[12], cst[13]
    r00, r01, r10, r11 = cst[14], cst[15], cst[16], cst[17]
    t = np.empty(5)
    _trim_phase(m, eta, psi, J, rJ, xi, rho, 0.0, 0.0, 0.0, t)
    thrust0, torque0, phi0 = t[0], t[1], t[2]
    two_pi = 2.0 * np.pi
    dr = min(max(dr, lo), hi)
    for _ in range(int(steps)):
        _trim_phase(m, eta, psi, J, rJ, xi, rho + dr, b0, b1, b2, t)
        thrust, torque, dphi = t[0], t[1], t[4]
        x = t[2] - phi0
        e0, e1, e2 = dr, db, db + (x - two_pi * np.rint(x / two_pi))
        u0 = 0.5 * (thrust + torque) / gs - 0.5 * (thrust0 + torque0)
        u1 = 0.5 * (thrust - torque) / gp - 0.5 * (thrust0 - torque0)
        d0, d1, p = 0.5 * t[3] / gs, 0.5 * t[3] / gp, dphi
        Qe0 = q00 * e0 + q01 * e1 + q02 * e2
        Qe1 = q10 * e0 + q11 * e1 + q12 * e2
        Qe2 = q20 * e0 + q21 * e1 + q22 * e2
        g0 = Qe0 + p * Qe2 + d0 * (r00 * u0 + r01 * u1) + d1 * (r10 * u0 + r11 * u1)
        g1 = Qe1 + Qe2
        h00 = q00 + p * (q02 + q20) + p * p * q22 + d0 * d0 * r00 + d0 * d1 * (r01 + r10) + d1 * d1 * r11
        h01 = q01 + q02 + p * (q21 + q22)
        h11 = q11 + q12 + q21 + q22
        det = h00 * h11 - h01 * h01
        if not det > 0.0:
            break
        dr = min(max(dr - (h11 * g0 - h01 * g1) / det, lo), hi)
        db = db - (h00 * g1 - h01 * g0) / det
    out[0], out[1] = dr, db


@njit(cache=True)
def _plan_of(Zr, d, Z, Ur, v, f_hi, S, Zplan, Uplan):
    """A QP solution as the plan (:meth:`rhcflight.autopilot.rhc_qp.RhcQp._plan`): the states
    ``Zr + d`` from the measured ``Z``, the forces ``Ur + v`` projected onto ``[0, f_hi]``; returns
    the largest slack (0 at least). The solution is finite (the solver checked)."""
    for j in range(6):
        Zplan[0, j] = Z[j]
    for k in range(1, Zr.shape[0]):
        for j in range(6):
            Zplan[k, j] = Zr[k, j] + d[k, j]
    slack = 0.0
    for k in range(v.shape[0]):
        for j in range(2):
            u = Ur[j] + v[k, j]
            Uplan[k, j] = min(max(u, 0.0), f_hi[j])
        slack = max(slack, S[k])
    return slack


@njit(cache=True)
def _angle_gap(Zbar, Zr):
    """The largest ``|Zbar[k, j] - Zr[k, j]|`` over nodes 1..N and the angles ``j = 1, 2``
    (:func:`rhcflight.autopilot.rhc_qp.angle_branches`' common-case test)."""
    g = 0.0
    for k in range(1, Zbar.shape[0]):
        for j in (1, 2):
            g = max(g, abs(Zbar[k, j] - Zr[k, j]))
    return g


@njit(cache=True)
def _polar_to_xy6(Z, o, out):
    """:func:`rhcflight.common.vehicle.polar_to_cartesian` of one state into ``out[o:o + 6]``."""
    r, b, th, rd, bd, thd = Z[0], Z[1], Z[2], Z[3], Z[4], Z[5]
    cb, sb = np.cos(b), np.sin(b)
    out[o], out[o + 1], out[o + 2] = r * cb, r * sb, th
    out[o + 3], out[o + 4], out[o + 5] = rd * cb - r * bd * sb, rd * sb + r * bd * cb, thd


@njit(cache=True)
def _sample_numbers(X, Z, Ze, forces, bias, t, rho, xi, beta0, theta0, trim_s, trim_p, m, J, has_est, has_bias,
                    plan, out):
    """The numbers of a telemetry sample, rounded (:func:`rhcflight.autopilot.telemetry.sample_numbers`,
    whose numpy twin is the reference): ``X``, ``Z``, the reference ``Z_ref`` at ``t`` and its
    ``X_ref``, ``X_est`` (``X`` without an estimate), the forces, the trim, the disturbance as
    forces (zeros without a bias), then the plan's ``x, y``; 7 decimals for the 30 state values,
    6 for the 7 forces, 5 for the plan."""
    for j in range(6):
        out[j] = X[j]
        out[6 + j] = Z[j]
    b = xi * t
    Zr = np.empty(6)
    Zr[0], Zr[1], Zr[2], Zr[3], Zr[4], Zr[5] = rho, b + beta0, b + theta0, 0.0, xi, xi
    for j in range(6):
        out[12 + j] = Zr[j]
    _polar_to_xy6(Zr, 18, out)
    if has_est != 0.0:
        _polar_to_xy6(Ze, 24, out)
    else:
        for j in range(6):
            out[24 + j] = X[j]
    out[30], out[31], out[32], out[33] = forces[0], forces[1], trim_s, trim_p
    if has_bias != 0.0:
        out[34], out[35], out[36] = m * bias[0], m * Ze[0] * bias[1], J * bias[2]
    else:
        out[34] = out[35] = out[36] = 0.0
    for k in range(plan.shape[0]):
        r, a = plan[k, 0], plan[k, 1]
        out[37 + 2 * k] = r * np.cos(a)
        out[38 + 2 * k] = r * np.sin(a)
    for i in range(out.shape[0]):
        s = 1e7 if i < 30 else (1e6 if i < 37 else 1e5)
        out[i] = np.rint(out[i] * s) / s


@njit(cache=True)
def _retarget_numbers(x, cst, xi, rho, g_lo, g_hi, gs, gp, joint, cost, dr, db, lo, hi, steps, out):
    """The numbers of the filter's retarget each tick (``OffsetFreeController._retarget``) in one
    call, the same expressions as the Python it replaces: the whole bias of the filter state ``x``
    (``estimator.total_bias``), the fans' gains the plans use (``joint``: the estimate clipped to
    ``[g_lo, g_hi]``, ``FanGainKF.model_gains``; else ``gs``, ``gp`` as given), and, with ``cost``
    and a bias, the target's offset (:func:`_target_offset` from ``(dr, db)``, within ``[lo, hi]``);
    into ``out``: ``(b_r, b_beta, b_theta, g_s, g_p, dr, dbeta)``."""
    r = max(x[0], 0.1)
    cb, sb = np.cos(x[1]), np.sin(x[1])
    fx, fy = x[9], x[10]
    b0 = x[6] + fx * cb + fy * sb
    b1 = x[7] + (fy * cb - fx * sb) / r
    b2 = x[8]
    if joint != 0.0:
        gs = min(max(x[11], g_lo), g_hi)
        gp = min(max(x[12], g_lo), g_hi)
    out[0], out[1], out[2], out[3], out[4] = b0, b1, b2, gs, gp
    out[5] = out[6] = 0.0
    if cost != 0.0 and (b0 != 0.0 or b1 != 0.0 or b2 != 0.0):
        off = np.empty(2)
        _target_offset(cst, xi, rho, x[6], x[7], x[8], gs, gp, dr, db, lo, hi, steps, off)
        out[5], out[6] = off[0], off[1]


@njit(cache=True)
def _shift_states(Z, lo, w, out):
    """A stored plan's states at the next plan's nodes (``StoredPlan.shifted``): row ``k`` of ``out``
    ``(1 - w[k]) Z[lo[k]] + w[k] Z[lo[k] + 1]`` (``lo`` the interval, as floats; ``w > 1``
    extrapolates the last one)."""
    for k in range(out.shape[0]):
        i, a = int(lo[k]), w[k]
        b = 1.0 - a
        for j in range(Z.shape[1]):
            out[k, j] = b * Z[i, j] + a * Z[i + 1, j]
