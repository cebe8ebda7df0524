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
        Integrate with the compiled loop (:mod:`rhcflight.sitl.plant_kernels`) or with the same
        source run by Python (the same numbers bit for bit, ~20x slower).
    """

    def __init__(self, params: VehicleParams = MVWT, z0=None, dt_int: float = 1e-3, compiled: bool = True):
        if not (math.isfinite(dt_int) and 0.0 < dt_int <= 0.01):
            raise ValueError(f"dt_int={dt_int!r} s must lie in (0, 0.01] s (>= 100 Hz)")
        self.params = params
        self.dt_int = float(dt_int)
        # (numba's JIT is imported only without the ahead-of-time build, or for the Python run)
        from .plant_kernels import advance, advance_in_python

        self._advance = advance if compiled else advance_in_python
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
        # Scalar RK4 on floats, :func:`cartesian_rates` written into the stages (the same numbers
        # as calling it four times a step; x and y enter the rates only through their
        # derivatives): sitl/plant_loops.py, compiled, or the same source run by Python
        out = self._advance(self.X, n, h, fsum, fdiff * p.r_J, ax, ay, p.m, -p.eta, -p.psi, p.J)
        self.X = out[-1].copy()
        return out
