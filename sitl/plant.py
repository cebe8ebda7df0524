"""The true plant: the Cartesian vehicle integrated with fixed-step RK4, behind its fan actuators.

Pure (no I/O, no clock): the SITL process and ``rhc-sim`` both drive it, one tick at a time.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.vehicle import MVWT, VehicleParams, cartesian_dynamics, polar_to_cartesian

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
        U = np.asarray(forces, dtype=float)
        X = self.X
        out = np.empty((n, 6))
        f = cartesian_dynamics
        for i in range(n):
            k1 = f(X, U, p)
            k2 = f(X + 0.5 * h * k1, U, p)
            k3 = f(X + 0.5 * h * k2, U, p)
            k4 = f(X + h * k3, U, p)
            X = X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            out[i] = X
        self.X = X
        self.t += n * h
        return out
