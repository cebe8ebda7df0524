"""The plant's RK4 loop as numba compiles it (:mod:`rhcflight.sitl.plant_kernels` loads the build).

:func:`rhcflight.common.vehicle.cartesian_rates` written into the RK4 stages on floats (x and y
enter the rates only through their derivatives). Compiled or run by Python (its ``py_func``, the
reference) it gives the same numbers bit for bit (``tests/test_simulator.py``, which also checks
it against RK4 of :func:`~rhcflight.common.vehicle.cartesian_dynamics`): IEEE arithmetic without
reassociation or fused multiply-adds (numba's default, no fastmath; the ahead-of-time build
targets a generic x86-64, which has no FMA), ``math.cos``/``math.sin`` from the C library either
way. ``SIGNATURES``: the types the ahead-of-time build exports.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["SIGNATURES", "_advance", "_rates"]

SIGNATURES = {
    "_advance": "void(f8[::1],i8,f8,f8,f8,f8,f8,f8,f8,f8,f8,f8[:,::1])",
}


@njit(cache=True)
def _rates(th, xd, yd, thd, fsum, tq, ax, ay, m, neta, npsi, J):
    """The velocity rates of the Cartesian eq. 17 at one RK4 stage: ``(xddot, yddot, thddot)``
    (the positions' rates are the velocities themselves)."""
    return ((neta * xd + fsum * math.cos(th)) / m + ax, (neta * yd + fsum * math.sin(th)) / m + ay,
            (npsi * thd + tq) / J)


@njit(cache=True)
def _advance(X, n, h, fsum, tq, ax, ay, m, neta, npsi, J, out):
    """``n`` RK4 steps of ``h`` s of the Cartesian eq. 17 from ``X`` with the thrust ``fsum``, the
    torque ``tq`` and the external accelerations ``(ax, ay)`` held; every step's state into
    ``out`` (n, 6). ``neta, npsi`` are ``-eta, -psi``."""
    x, y, th, xd, yd, thd = X[0], X[1], X[2], X[3], X[4], X[5]
    hh, c = 0.5 * h, h / 6.0
    for k in range(n):
        a1, b1, w1 = _rates(th, xd, yd, thd, fsum, tq, ax, ay, m, neta, npsi, J)
        th2, xd2, yd2, thd2 = th + hh * thd, xd + hh * a1, yd + hh * b1, thd + hh * w1
        a2, b2, w2 = _rates(th2, xd2, yd2, thd2, fsum, tq, ax, ay, m, neta, npsi, J)
        th3, xd3, yd3, thd3 = th + hh * thd2, xd + hh * a2, yd + hh * b2, thd + hh * w2
        a3, b3, w3 = _rates(th3, xd3, yd3, thd3, fsum, tq, ax, ay, m, neta, npsi, J)
        th4, xd4, yd4, thd4 = th + h * thd3, xd + h * a3, yd + h * b3, thd + h * w3
        a4, b4, w4 = _rates(th4, xd4, yd4, thd4, fsum, tq, ax, ay, m, neta, npsi, J)
        x += c * (xd + 2.0 * xd2 + 2.0 * xd3 + xd4)
        y += c * (yd + 2.0 * yd2 + 2.0 * yd3 + yd4)
        th += c * (thd + 2.0 * thd2 + 2.0 * thd3 + thd4)
        xd += c * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        yd += c * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        thd += c * (w1 + 2.0 * w2 + 2.0 * w3 + w4)
        out[k, 0], out[k, 1], out[k, 2] = x, y, th
        out[k, 3], out[k, 4], out[k, 5] = xd, yd, thd
