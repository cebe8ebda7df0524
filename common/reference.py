"""Reference circles (eq. 19), their trim forces, feasibility, and the linearization eq. 20.

References
----------
Murray, Dunbar, Olfati-Saber, Cremean, eqs. 19-20.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .knobs import knob
from .vehicle import MVWT, VehicleParams, polar_jacobian, wrap_angle, wrap_angle_float

__all__ = [
    "ReferenceCircle",
    "InfeasibleReference",
    "reference_circle",
    "check_reference",
    "check_alignment_gain",
    "linearize_polar",
    "tracking_error",
    "DEFAULT_TRIM_MARGIN",
    "MAX_PHASE_RAD",
]

#: Default margin kept between the trim forces and the fan limits, as a fraction of ``f_max``:
#: the controller needs authority on both sides of the trim to correct errors.
DEFAULT_TRIM_MARGIN = 0.1
#: The largest |beta0| a command may give, rad (a thousand turns): far beyond it a float64 phase
#: loses the precision of the reference point (1e308 wrecked a flight).
MAX_PHASE_RAD = 2000.0 * math.pi


class _cached:
    """A property computed once per (frozen) instance: functools.cached_property without its
    per-instance lock (Python 3.11 takes one on every first access, 1-2 us a circle)."""

    def __init__(self, f):
        self.f, self.__doc__ = f, f.__doc__

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        v = obj.__dict__[self.name] = self.f(obj)  # the instance's dict shadows this from now on
        return v


class InfeasibleReference(ValueError):
    """A reference circle the vehicle cannot (or should not) fly; the message names the rule."""


@dataclass(frozen=True)
class ReferenceCircle:
    """A circular reference path ``Z_r(t) = (rho, xi t + beta0, xi t + theta0, 0, xi, xi)``.

    Attributes
    ----------
    rho : float
        Radius, m.
    xi : float
        Angular rate, rad/s; positive is counter-clockwise in the (x, y) plane.
    beta0 : float
        Polar angle at ``t = 0``, rad.
    params : VehicleParams
        The vehicle the trim is computed for.
    accel_bias : tuple of 3 floats
        Constant accelerations ``(b_r, b_beta, b_theta)`` (m/s^2, rad/s^2, rad/s^2) the model adds
        to eq. 17's ``(rddot, betaddot, thetaddot)``: an estimated disturbance
        (:mod:`rhcflight.autopilot.estimator`). The heading offset and the trim forces balance it,
        so the biased circle is an equilibrium of the biased model (the offset-free target).
        Zero for the paper's circle.

    Notes
    -----
    The angle of attack and heading offset are

    .. math:: \\alpha_0 = \\arctan(m\\xi/\\eta), \\quad
              \\theta_{r0} = \\beta_{r0} + \\alpha_0 + \\pi\\,\\mathrm{sign}(\\xi)/2,

    and the trim forces (with no bias)

    .. math:: F_{sr} = \\tfrac12\\left(\\psi\\xi/r_J + \\rho|\\xi|\\sqrt{\\eta^2 + (m\\xi)^2}\\right),
              \\quad F_{pr} = F_{sr} - \\psi\\xi/r_J.

    The paper prints ``rho xi`` in ``F_sr``; with ``|xi|`` the clockwise circles (``xi < 0``)
    also balance eq. 17 (the total thrust must be positive either way).
    """

    rho: float = knob(2.0, "the circle's radius (a new one keeps the phase where the reference is)", unit="m",
                      positive=True, cli="--rho", param="CIRC_RADIUS", flight=(0.8, 3.0))
    xi: float = knob(0.7, "its angular rate (> 0 counter-clockwise in x-y)", unit="rad/s", nonzero=True, cli="--xi",
                     param="CIRC_RATE", flight=(-3.0, 3.0))
    beta0: float = knob(0.0, "its phase at t = 0", unit="rad", cli="--beta0", param="CIRC_PHASE",
                        flight=(-MAX_PHASE_RAD, MAX_PHASE_RAD))
    params: VehicleParams = field(default=MVWT, repr=False)
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: The radius whose linearization and gains this circle shares (:meth:`same_path`; None: its
    #: own): a steady-state target off the commanded radius (:meth:`offset`) keeps the command's.
    path_rho: float | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("rho", "xi", "beta0"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise InfeasibleReference(f"{name}={v!r} must be a number")
            if not math.isfinite(v):
                raise InfeasibleReference(f"{name}={v!r} must be finite")
        if self.rho <= 0.0:
            raise InfeasibleReference(f"rho={self.rho} m must be > 0")
        if self.xi == 0.0:
            raise InfeasibleReference("xi=0 rad/s: a circle needs a non-zero angular rate (eq. 19)")
        b = self.accel_bias
        if len(b) != 3 or not all(isinstance(v, (int, float, np.floating)) and math.isfinite(v) for v in b):
            raise InfeasibleReference(f"accel_bias={b!r} must be 3 finite numbers")

    @property
    def biased(self) -> bool:
        return any(self.accel_bias)

    @_cached
    def _balance(self) -> tuple[float, float, float]:
        """``(F cos(theta - beta), F sin(theta - beta), Fs - Fp)`` holding the biased circle.

        Eq. 17 with ``r = rho``, ``rdot = 0``, ``betadot = thetadot = xi`` and the bias added:
        ``0 = rho xi^2 + F cos / m + b_r``, ``0 = -eta xi / m + F sin / (m rho) + b_beta``,
        ``0 = (-psi xi + (Fs - Fp) r_J) / J + b_theta``.
        """
        p, (br, bb, bt) = self.params, self.accel_bias
        return (-p.m * (self.rho * self.xi ** 2 + br), p.eta * self.rho * self.xi - p.m * self.rho * bb,
                (p.psi * self.xi - p.J * bt) / p.r_J)

    # alpha0, theta0 and the trim are cached on the (frozen) circle: the estimator makes a new
    # biased circle every tick, and the controller, the summary and the telemetry each ask for them
    @_cached
    def alpha0(self) -> float:
        """Constant angle of attack, rad."""
        a = math.atan(self.params.m * self.xi / self.params.eta)
        if not self.biased:
            return a
        fc, fs, _ = self._balance
        # the bias turns the thrust direction theta - beta; alpha0 follows it on the same branch
        phi0 = a + math.pi * math.copysign(1.0, self.xi) / 2.0
        return a + math.remainder(math.atan2(fs, fc) - phi0, 2.0 * math.pi)

    @_cached
    def theta0(self) -> float:
        """Heading at ``t = 0``, rad."""
        return self.beta0 + self.alpha0 + math.pi * math.copysign(1.0, self.xi) / 2.0

    @_cached
    def trim_forces(self) -> tuple[float, float]:
        """``(F_sr, F_pr)``, N: the constant fan forces that hold the circle."""
        p = self.params
        if self.biased:
            fc, fs, torque = self._balance
            thrust = math.hypot(fc, fs)
        else:
            torque = p.psi * self.xi / p.r_J
            thrust = self.rho * abs(self.xi) * math.hypot(p.eta, p.m * self.xi)
        f_s = 0.5 * (torque + thrust)
        return f_s, f_s - torque

    def with_bias(self, accel_bias) -> "ReferenceCircle":
        """The same circle balancing the constant accelerations ``accel_bias`` (see the class)."""
        return self._moved(0.0, 0.0, accel_bias, self.path_rho)

    def offset(self, dr: float, dbeta: float, accel_bias) -> "ReferenceCircle":
        """The circle ``dr`` wider and ``dbeta`` ahead in phase, balancing ``accel_bias``, on this
        one's path (:meth:`same_path` holds: the commanded circle's linearization and gains stay):
        a steady-state target (:mod:`rhcflight.autopilot.target`)."""
        return self._moved(float(dr), float(dbeta), accel_bias, self.path_rho if self.path_rho is not None else self.rho)

    def _moved(self, dr: float, dbeta: float, accel_bias, path_rho) -> "ReferenceCircle":
        b = tuple(accel_bias.tolist()) if isinstance(accel_bias, np.ndarray) else tuple(float(v) for v in accel_bias)
        if len(b) != 3 or not all(map(math.isfinite, b)):
            raise InfeasibleReference(f"accel_bias={b!r} must be 3 finite numbers")
        # The estimator asks for a new target every tick: the circle's own fields are checked
        # already, so only the bias is (building through __init__ re-checks them all, ~4 us).
        c = object.__new__(ReferenceCircle)
        c.__dict__.update(rho=self.rho + dr if dr else self.rho, xi=self.xi,
                          beta0=self.beta0 + dbeta if dbeta else self.beta0, params=self.params, accel_bias=b,
                          path_rho=path_rho)
        return c

    def state(self, t) -> np.ndarray:
        """Reference polar state(s) at time(s) ``t`` (shape ``(6,)`` or ``(len(t), 6)``)."""
        if isinstance(t, float):  # one time (every tick): one small array, not a column at a time
            b = self.xi * t
            return np.array([self.rho, b + self.beta0, b + self.theta0, 0.0, self.xi, self.xi])
        t = np.asarray(t, dtype=float)
        Z = np.empty(t.shape + (6,))  # filled column by column (np.stack: ~6 us a call, every tick)
        Z[..., 0] = self.rho
        Z[..., 1] = self.xi * t + self.beta0
        Z[..., 2] = self.xi * t + self.theta0
        Z[..., 3] = 0.0
        Z[..., 4] = Z[..., 5] = self.xi
        return Z

    def same_path(self, other: "ReferenceCircle") -> bool:
        """The same circle up to its phase and bias (``rho``, ``xi``, vehicle): the same nominal
        linearization and gains; only the error is taken against another point (fleet alignment
        moves the phase every tick) and, with a new bias, about another trim (the estimator
        moves it every tick)."""
        mine = self.rho if self.path_rho is None else self.path_rho
        theirs = other.rho if other.path_rho is None else other.path_rho
        return mine == theirs and self.xi == other.xi and (self.params is other.params
                                                                  or self.params == other.params)

    def with_phase_at(self, t: float, beta: float) -> "ReferenceCircle":
        """The same circle (rho, xi) shifted so that its polar angle at time ``t`` is ``beta``."""
        return ReferenceCircle(self.rho, self.xi, beta - self.xi * t, self.params, self.accel_bias, self.path_rho)

    def retarget(self, rho: float, xi: float, t: float) -> "ReferenceCircle":
        """The circle ``(rho, xi)`` whose reference point at ``t`` has this one's phase (a circle
        command without ``beta0``, a mission's next leg: no jump of the reference point). Not
        checked: :func:`check_reference` is the caller's."""
        return ReferenceCircle(rho, xi, 0.0, self.params).with_phase_at(t, self.beta0 + self.xi * t)


def reference_circle(
    rho: float, xi: float, beta0: float = 0.0, params: VehicleParams = MVWT
) -> ReferenceCircle:
    """Construct a reference circle (eq. 19); see :class:`ReferenceCircle`."""
    return ReferenceCircle(rho, xi, beta0, params)


def check_reference(circle: ReferenceCircle, margin: float = DEFAULT_TRIM_MARGIN) -> ReferenceCircle:
    """Reject a circle the vehicle should not fly; return it unchanged when it is feasible.

    Rules, each with its own message naming the value and the limit:

    - ``rho`` within ``[r_min, r_max]`` (the floor, eq. 18);
    - ``xi != 0`` and every number finite (checked when the circle is built);
    - each trim force within ``[margin f_max, (1 - margin) f_max]``, so that the controller keeps
      authority on both sides of the trim.

    Raises
    ------
    InfeasibleReference
    """
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not (0.0 <= margin < 0.5):
        raise ValueError(f"trim margin={margin!r} must be a fraction of f_max in [0, 0.5)")
    p = circle.params
    if not (p.r_min <= circle.rho <= p.r_max):
        raise InfeasibleReference(
            f"rho={circle.rho:g} m is off the floor: it must lie in [r_min={p.r_min:g}, r_max={p.r_max:g}] m"
        )
    lo, hi = margin * p.f_max, (1.0 - margin) * p.f_max
    for name, f in zip(("F_sr", "F_pr"), circle.trim_forces):
        if not (lo <= f <= hi):
            raise InfeasibleReference(
                f"trim force {name}={f:.4g} N for rho={circle.rho:g} m, xi={circle.xi:g} rad/s is outside "
                f"[{lo:.4g}, {hi:.4g}] N (fan limit f_max={p.f_max:g} N with margin {margin:g} f_max)"
            )
    return circle


def check_alignment_gain(circle: ReferenceCircle, gain: float, degree: int,
                         margin: float = DEFAULT_TRIM_MARGIN) -> None:
    """A phase-aligning reference turns at ``xi + gain * rate`` with ``|rate| <= degree`` (eq. 16):
    both extremes must be feasible circles. Raises ValueError naming the gain and the rule."""
    if not (math.isfinite(gain) and 0.0 < gain <= 1.0):
        raise ValueError(f"alignment gain {gain} must lie in (0, 1] rad/s")
    for sign in (-1.0, 1.0):
        xi = circle.xi + sign * gain * degree
        try:
            check_reference(ReferenceCircle(circle.rho, xi, circle.beta0, circle.params), margin)
        except InfeasibleReference as exc:
            raise ValueError(f"alignment gain {gain}: with {degree} neighbours the reference of radius "
                             f"{circle.rho:g} m may turn at {xi:g} rad/s, which is not feasible: {exc}") from None


def linearize_polar(circle: ReferenceCircle) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of eq. 20: the polar dynamics linearized about the reference circle.

    The error dynamics ``d/dt Z_e = A Z_e + B U_e`` with ``Z_e = Z - Z_r`` and
    ``U_e = (F_s - F_sr, F_p - F_pr)`` are time-invariant: eq. 17 depends on the angles only
    through ``theta - beta``, which is constant on the circle.
    """
    A, B = polar_jacobian(circle.state(0.0), np.array(circle.trim_forces), circle.params)
    return A, B


def tracking_error(Z, circle: ReferenceCircle, t) -> np.ndarray:
    """Polar error ``Z - Z_r(t)`` with the ``beta`` and ``theta`` parts wrapped to ``(-pi, pi]``."""
    e = np.asarray(Z, dtype=float) - circle.state(t)
    if e.shape == (6,):
        e[1], e[2] = wrap_angle_float(float(e[1])), wrap_angle_float(float(e[2]))
        return e
    e[..., 1] = wrap_angle(e[..., 1])
    e[..., 2] = wrap_angle(e[..., 2])
    return e
