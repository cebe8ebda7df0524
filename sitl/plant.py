"""The true plant: the Cartesian vehicle integrated with fixed-step RK4, behind its fan actuators.

Pure (no I/O, no clock): the SITL process and ``rhc-sim`` both drive it, one tick at a time.
"""

from __future__ import annotations

import math

import numpy as np

from rhcflight.common.vehicle import MVWT, VehicleParams, fan_forces, polar_to_cartesian

__all__ = ["Plant", "FanActuators", "apply_actuators"]


def apply_actuators(command, p: VehicleParams) -> np.ndarray:
    """Forces the fans of ``p`` really produce for a command (:func:`rhcflight.common.vehicle.fan_forces`)."""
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
        self.stuck: tuple[int, float] | None = None  # (side, force N): a fan that gives F whatever it is told

    def set_gain(self, gain) -> None:
        """New true gains from now on (a fan weakened in flight)."""
        self.gain = np.asarray(gain, dtype=float)
        self._unit_gain = bool(np.all(self.gain == 1.0))

    def update(self, command, dt: float) -> np.ndarray:
        """The forces the fans give over the next ``dt`` s for ``command`` (N): the clipped
        command (after the lag) times the true gains. :attr:`forces` keeps it before the gains."""
        u = apply_actuators(command, self.params)
        if self.lag_s > 0.0:
            self.forces = self.forces + (1.0 - math.exp(-dt / self.lag_s)) * (u - self.forces)
        else:
            self.forces = u
        out = self.forces.copy() if self._unit_gain else self.forces * self.gain
        if self.stuck is not None:
            out[self.stuck[0]] = self.stuck[1]
        return out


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
    compiled : bool
        Integrate with the compiled loop (:mod:`rhcflight.sitl.plant_kernels`: the same numbers,
        ~20x faster) or with the Python loop of :meth:`advance`, its reference.
    """

    def __init__(self, params: VehicleParams = MVWT, z0=None, dt_int: float = 1e-3, compiled: bool = True):
        if not (math.isfinite(dt_int) and 0.0 < dt_int <= 0.01):
            raise ValueError(f"dt_int={dt_int!r} s must lie in (0, 0.01] s (>= 100 Hz)")
        self.params = params
        self.dt_int = float(dt_int)
        self._kernel = None
        if compiled:
            from .plant_kernels import advance  # numba's JIT imported only without the ahead-of-time build

            self._kernel = advance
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
        cos, sin = math.cos, math.sin
        m, neta, npsi, J = p.m, -p.eta, -p.psi, p.J
        tq = fdiff * p.r_J
        if self._kernel is not None:  # compiled: the loop below, the same expressions (plant_loops.py)
            out = self._kernel(self.X, n, h, fsum, tq, ax, ay, m, neta, npsi, J)
            self.X = out[-1].copy()
            return out
        x, y, th, xd, yd, thd = (float(v) for v in self.X)
        rows = []
        hh, c = 0.5 * h, h / 6.0
        # Scalar RK4 on floats, :func:`cartesian_rates` written into the stages (the same
        # expressions in the same order: the same numbers, at half the time of calling it four
        # times a step at 1 kHz). x and y enter the rates only through their derivatives.
        for _ in range(n):
            a1 = (neta * xd + fsum * cos(th)) / m + ax  # the external force enters the velocity rates
            b1 = (neta * yd + fsum * sin(th)) / m + ay
            w1 = (npsi * thd + tq) / J
            th2, xd2, yd2, thd2 = th + hh * thd, xd + hh * a1, yd + hh * b1, thd + hh * w1
            a2 = (neta * xd2 + fsum * cos(th2)) / m + ax
            b2 = (neta * yd2 + fsum * sin(th2)) / m + ay
            w2 = (npsi * thd2 + tq) / J
            th3, xd3, yd3, thd3 = th + hh * thd2, xd + hh * a2, yd + hh * b2, thd + hh * w2
            a3 = (neta * xd3 + fsum * cos(th3)) / m + ax
            b3 = (neta * yd3 + fsum * sin(th3)) / m + ay
            w3 = (npsi * thd3 + tq) / J
            th4, xd4, yd4, thd4 = th + h * thd3, xd + h * a3, yd + h * b3, thd + h * w3
            a4 = (neta * xd4 + fsum * cos(th4)) / m + ax
            b4 = (neta * yd4 + fsum * sin(th4)) / m + ay
            w4 = (npsi * thd4 + tq) / J
            x += c * (xd + 2.0 * xd2 + 2.0 * xd3 + xd4)
            y += c * (yd + 2.0 * yd2 + 2.0 * yd3 + yd4)
            th += c * (thd + 2.0 * thd2 + 2.0 * thd3 + thd4)
            xd += c * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            yd += c * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            thd += c * (w1 + 2.0 * w2 + 2.0 * w3 + w4)
            rows.append((x, y, th, xd, yd, thd))
        out = np.array(rows)
        self.X = out[-1].copy()
        return out
