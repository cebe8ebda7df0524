"""The true plant: the Cartesian vehicle integrated with fixed-step RK4, behind its fan actuators.

Pure (no I/O, no clock): the SITL process and ``rhc-sim`` both drive it, one tick at a time.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.vehicle import MVWT, VehicleParams, cartesian_rates, polar_to_cartesian

__all__ = ["Plant", "apply_actuators"]


def apply_actuators(command, p: VehicleParams) -> np.ndarray:
    """Forces the fans really produce for a command: clipped to ``[0, f_max]``, non-finite -> 0.

    The fans only push and saturate at ``f_max``; a non-finite command (a controller fault)
    produces no thrust rather than an undefined one.
    """
    u = np.asarray(command, dtype=float).copy()
    u[~np.isfinite(u)] = 0.0
    return np.clip(u, 0.0, p.f_max)


class Plant:
    """The vehicle's Cartesian dynamics, integrated by RK4 with step ``dt_int``.

    Parameters
    ----------
    params : VehicleParams
        The TRUE vehicle (may differ from the controller's nominal one).
    z0 : array_like, shape (6,)
        Initial polar state.
    dt_int : float
        Integration step, s (1 kHz by default).
    """

    def __init__(self, params: VehicleParams = MVWT, z0=None, dt_int: float = 1e-3):
        if not (math.isfinite(dt_int) and 0.0 < dt_int <= 0.01):
            raise ValueError(f"dt_int={dt_int!r} s must lie in (0, 0.01] s (>= 100 Hz)")
        self.params = params
        self.dt_int = float(dt_int)
        self.X = polar_to_cartesian(np.asarray(z0, dtype=float))
        self.t = 0.0

    def substeps(self, duration: float) -> int:
        n = duration / self.dt_int
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(f"duration {duration} s must be a whole number (>= 1) of dt_int={self.dt_int} s steps")
        return int(round(n))

    def advance(self, forces, duration: float) -> np.ndarray:
        """Hold the applied ``forces`` for ``duration`` s; return the state after each step.

        Returns an array of shape ``(n, 6)``: the Cartesian state at ``t + dt_int, ..., t +
        duration`` (every integration step, so that constraints are checked between ticks).
        """
        n = self.substeps(duration)
        h = self.dt_int
        p = self.params
        fs, fp = (float(v) for v in forces)
        fsum, fdiff = fs + fp, fs - fp
        rates = cartesian_rates
        cos, sin = math.cos, math.sin
        x, y, th, xd, yd, thd = (float(v) for v in self.X)
        out = np.empty((n, 6))
        # Scalar RK4 on floats: ~10x faster than numpy on a 6-vector at 1 kHz. x and y enter
        # the rates only through their derivatives, so the stages need th, xd, yd, thd only.
        for i in range(n):
            k1 = rates(th, xd, yd, thd, fsum, fdiff, p, cos, sin)
            k2 = rates(th + 0.5 * h * k1[2], xd + 0.5 * h * k1[3], yd + 0.5 * h * k1[4], thd + 0.5 * h * k1[5],
                       fsum, fdiff, p, cos, sin)
            k3 = rates(th + 0.5 * h * k2[2], xd + 0.5 * h * k2[3], yd + 0.5 * h * k2[4], thd + 0.5 * h * k2[5],
                       fsum, fdiff, p, cos, sin)
            k4 = rates(th + h * k3[2], xd + h * k3[3], yd + h * k3[4], thd + h * k3[5], fsum, fdiff, p, cos, sin)
            c = h / 6.0
            x += c * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            y += c * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            th += c * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
            xd += c * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
            yd += c * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
            thd += c * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
            out[i] = (x, y, th, xd, yd, thd)
        self.X = out[-1].copy()
        self.t += n * h
        return out
