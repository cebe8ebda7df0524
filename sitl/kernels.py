"""The plant's integration loop compiled with numba.

:func:`rk4_hold` is :meth:`rhcflight.sitl.plant.Plant.advance`'s loop (the Cartesian equations of
motion, RK4 at ``dt_int`` under held forces and a held external force) node for node: the same
operations in the same order, compiled instead of interpreted. At 1 kHz a 20 ms tick is 20 steps
of 4 stages; the interpreted loop took ~46 us a tick, this one ~4 us (timeit, 2000 calls), what a
lockstep SITL spends per tick on physics. ``Plant(..., compiled=False)`` flies the interpreted
reference, and ``tests/test_simulator.py`` checks the two agree.

Why numba (as :mod:`rhcflight.autopilot.kernels`): plain loops over floats, compiled at the first
call into an on-disk cache, loaded from there by later processes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["rk4_hold"]


@njit(cache=True)
def _rates(th, xd, yd, thd, fsum, fdiff, m, eta, psi, J, rJ):
    # rhcflight.autopilot.vehicle.cartesian_rates, the same expressions
    return (xd, yd, thd, (-eta * xd + fsum * math.cos(th)) / m, (-eta * yd + fsum * math.sin(th)) / m,
            (-psi * thd + fdiff * rJ) / J)


@njit(cache=True)
def rk4_hold(X, n, h, fsum, fdiff, ax, ay, m, eta, psi, J, rJ, out):
    """``n`` RK4 steps of ``h`` from ``X`` into ``out`` (shape ``(n, 6)``), forces held."""
    x, y, th, xd, yd, thd = X[0], X[1], X[2], X[3], X[4], X[5]
    c = h / 6.0
    for i in range(n):
        k1 = _rates(th, xd, yd, thd, fsum, fdiff, m, eta, psi, J, rJ)
        a1, b1 = k1[3] + ax, k1[4] + ay
        k2 = _rates(th + 0.5 * h * k1[2], xd + 0.5 * h * a1, yd + 0.5 * h * b1, thd + 0.5 * h * k1[5],
                    fsum, fdiff, m, eta, psi, J, rJ)
        a2, b2 = k2[3] + ax, k2[4] + ay
        k3 = _rates(th + 0.5 * h * k2[2], xd + 0.5 * h * a2, yd + 0.5 * h * b2, thd + 0.5 * h * k2[5],
                    fsum, fdiff, m, eta, psi, J, rJ)
        a3, b3 = k3[3] + ax, k3[4] + ay
        k4 = _rates(th + h * k3[2], xd + h * a3, yd + h * b3, thd + h * k3[5], fsum, fdiff, m, eta, psi, J, rJ)
        a4, b4 = k4[3] + ax, k4[4] + ay
        x += c * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        y += c * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        th += c * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        xd += c * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        yd += c * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        thd += c * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = x, y, th, xd, yd, thd


def warm() -> None:
    """Load (or compile) the kernel now, not at the first tick."""
    rk4_hold(np.zeros(6), 1, 1e-3, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, np.empty((1, 6)))
