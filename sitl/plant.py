"""The true plant: the Cartesian vehicle integrated with fixed-step RK4, behind its fan actuators.

Pure (no I/O, no clock): the SITL process and ``rhc-sim`` both drive it, one tick at a time.
"""

from __future__ import annotations

import math

import numpy as np

from rhcflight.autopilot.vehicle import MVWT, VehicleParams, cartesian_rates, fan_forces, polar_to_cartesian

__all__ = ["Plant", "FanActuators", "apply_actuators"]


def apply_actuators(command, p: VehicleParams) -> np.ndarray:
    """Forces the fans of ``p`` really produce for a command (:func:`rhcflight.autopilot.vehicle.fan_forces`)."""
    return fan_forces(command, p.f_max)


class FanActuators:
    """The fans: clipped to ``[0, f_max]``, optionally a first-order lag, and their true gains.

    Parameters
    ----------
    params : VehicleParams
    lag_s : float
        Time constant of the fans, s (0: the force follows the command at once).
    gain : tuple of 2 floats
        True force over commanded, starboard and port (a fan stronger or weaker than the model).

    Notes
    -----
    With a lag, ``F`` moves toward the (clipped) command as ``dF/dt = (u - F) / lag_s``, applied
    exactly over each held command: ``F += (1 - exp(-dt / lag_s)) (u - F)``.
    """

    def __init__(self, params: VehicleParams, lag_s: float = 0.0, gain=(1.0, 1.0)):
        if not (math.isfinite(lag_s) and 0.0 <= lag_s <= 5.0):
            raise ValueError(f"fan lag={lag_s!r} s must lie in [0, 5] s")
        self.params = params
        self.lag_s = float(lag_s)
        self.gain = np.asarray(gain, dtype=float)
        self._unit_gain = bool(np.all(self.gain == 1.0))
        self.forces = np.zeros(2)  # what the fans were told, after the lag (N)

    def update(self, command, dt: float) -> np.ndarray:
        """The forces the fans give over the next ``dt`` s for ``command`` (N): the clipped
        command (after the lag) times the true gains. :attr:`forces` keeps it before the gains."""
        u = apply_actuators(command, self.params)
        if self.lag_s > 0.0:
            self.forces = self.forces + (1.0 - math.exp(-dt / self.lag_s)) * (u - self.forces)
        else:
            self.forces = u
        return self.forces.copy() if self._unit_gain else self.forces * self.gain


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

    def substeps(self, duration: float) -> int:
        n = duration / self.dt_int
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(f"duration {duration} s must be a whole number (>= 1) of dt_int={self.dt_int} s steps")
        return int(round(n))

    def advance(self, forces, duration: float, disturbance=(0.0, 0.0), torque: float = 0.0) -> np.ndarray:
        """Hold the applied ``forces`` for ``duration`` s; return the state after each step.

        ``disturbance`` is an external force ``(F_x, F_y)`` in N on the body (floor frame), and
        ``torque`` an external torque in N m, held as well (wind, a tether, a bump: the SITL's
        constant and seeded disturbances).

        Returns an array of shape ``(n, 6)``: the Cartesian state at ``t + dt_int, ..., t +
        duration`` (every integration step, so that constraints are checked between ticks).
        """
        n = self.substeps(duration)
        h = self.dt_int
        p = self.params
        fs, fp = (float(v) for v in forces)
        fsum, fdiff = fs + fp, fs - fp
        ax, ay = (float(v) / p.m for v in disturbance)
        fdiff += float(torque) / p.r_J  # an external torque enters as the fans' torque does
        rates = cartesian_rates
        cos, sin = math.cos, math.sin
        x, y, th, xd, yd, thd = (float(v) for v in self.X)
        out = np.empty((n, 6))
        # Scalar RK4 on floats: ~10x faster than numpy on a 6-vector at 1 kHz. x and y enter
        # the rates only through their derivatives, so the stages need th, xd, yd, thd only.
        for i in range(n):
            k1 = rates(th, xd, yd, thd, fsum, fdiff, p, cos, sin)
            a1, b1 = k1[3] + ax, k1[4] + ay  # the external force enters the velocity rates
            k2 = rates(th + 0.5 * h * k1[2], xd + 0.5 * h * a1, yd + 0.5 * h * b1, thd + 0.5 * h * k1[5],
                       fsum, fdiff, p, cos, sin)
            a2, b2 = k2[3] + ax, k2[4] + ay
            k3 = rates(th + 0.5 * h * k2[2], xd + 0.5 * h * a2, yd + 0.5 * h * b2, thd + 0.5 * h * k2[5],
                       fsum, fdiff, p, cos, sin)
            a3, b3 = k3[3] + ax, k3[4] + ay
            k4 = rates(th + h * k3[2], xd + h * a3, yd + h * b3, thd + h * k3[5], fsum, fdiff, p, cos, sin)
            a4, b4 = k4[3] + ax, k4[4] + ay
            c = h / 6.0
            x += c * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            y += c * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
            th += c * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
            xd += c * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            yd += c * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            thd += c * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
            out[i] = (x, y, th, xd, yd, thd)
        self.X = out[-1].copy()
        return out
