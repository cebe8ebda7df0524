"""The autopilot's sensor as the SITL simulates it: an overhead camera with noise, a rate and a latency.

Pure (no I/O, no clock; seeded). :class:`rhcflight.sitl.simulator.Simulator` feeds it the true state
at every integration step and asks it, each tick, for the newest measurement that has arrived.
With the default :class:`~rhcflight.common.scenario.SensorSettings` it hands out the true
state itself.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from rhcflight.common.scenario import SensorSettings

__all__ = ["Sensor"]


class Sensor:
    """Samples of the true Cartesian state, noisy and late.

    - a sample is taken every ``1 / meas_rate_hz`` s (every tick by default), at the first
      integration step at or after its time;
    - Gaussian noise of the stds given, per sample, on ``(x, y)``, ``theta`` and the three rates;
    - it arrives ``latency_s`` after it was taken; each tick gets the newest arrived one (the
      same one again when none arrived since). The sample at ``t = 0`` is there from the start;
    - in a dropout (``dropout_s``: ``[t0, t1)``) no sample is taken (the camera lost the vehicle).

    Parameters
    ----------
    settings : SensorSettings
    tick_s, dt_int_s : float
    rng : numpy Generator
        The noise's own stream (seeded by the caller).
    """

    def __init__(self, settings: SensorSettings, tick_s: float, dt_int_s: float, rng: np.random.Generator):
        self.settings = settings
        self.ideal = settings.ideal
        self.period = 1.0 / settings.meas_rate_hz if settings.meas_rate_hz else tick_s
        self.dt = dt_int_s
        self.rng = rng
        s = settings
        self._std = np.array([s.pos_noise_m, s.pos_noise_m, s.angle_noise_rad, s.vel_noise, s.vel_noise, s.vel_noise])
        self._noisy = bool(np.any(self._std > 0.0))
        self._dropout = settings.dropout_s or (math.inf, math.inf)
        self._next_k = 0  # index of the next sample
        self._pending: deque = deque()  # (arrival time, measured X), oldest first
        self._current: np.ndarray | None = None
        self.samples = 0

    def _measure(self, X) -> np.ndarray:
        """One measurement of the true state ``X``: a copy, with its noise drawn."""
        self.samples += 1
        X = np.array(X, dtype=float)
        return X + self._std * self.rng.standard_normal(6) if self._noisy else X

    def observe(self, t0: float, X0, X_steps) -> None:
        """The true states at ``t0`` (``X0``) and at each integration step after it (``X_steps``)."""
        if self.ideal:
            return
        if self._current is None and self._next_k == 0:
            self._next_k = 1
            self._current = self._measure(X0)  # the first sample: there from the start
        n = len(X_steps)
        for i in range(n):
            t = t0 + (i + 1) * self.dt
            if t + 1e-9 >= self._next_k * self.period:
                if not self._dropout[0] - 1e-9 <= t < self._dropout[1] - 1e-9:
                    self._pending.append((t + self.settings.latency_s, self._measure(X_steps[i])))
                self._next_k = int(np.floor((t + 1e-9) / self.period)) + 1

    def measurement(self, t: float, X_true) -> np.ndarray:
        """What the autopilot gets at tick ``t`` (``X_true``: the true state now, for the ideal sensor)."""
        if self.ideal:
            return X_true
        if self._current is None:  # before the first observe: the t = 0 sample
            self.observe(t, X_true, ())
        while self._pending and self._pending[0][0] <= t + 1e-9:
            self._current = self._pending.popleft()[1]
        return self._current
