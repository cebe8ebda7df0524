"""The planar ducted-fan vehicle (Caltech MVWT): parameters, equations of motion, state forms.

This module is the one source of truth for the vehicle's physical parameters and its dynamics.
The SITL integrates the Cartesian rates :func:`cartesian_rates` by scalar RK4 (``sitl.plant``;
:func:`cartesian_dynamics` is their array form); the autopilot predicts with eq. 17,
:func:`polar_rates_and_jacobian` (the rates and their Jacobians in one pass).

State forms
-----------
Cartesian ``X = (x, y, theta, xdot, ydot, thetadot)`` in m, rad, m/s, rad/s.
Polar ``Z = (r, beta, theta, rdot, betadot, thetadot)``: ``x = r cos(beta)``, ``y = r sin(beta)``.
Inputs ``U = (Fs, Fp)``: starboard and port fan forces in N, each physically in ``[0, Fmax]``.

All functions accept a single state (shape ``(6,)``) or a batch (shape ``(..., 6)``) with
matching inputs (``(2,)`` or ``(..., 2)``), so the MPC can linearize a whole horizon at once.

References
----------
R. M. Murray, W. B. Dunbar, R. Olfati-Saber, L. Cremean, "Controller Synthesis for Constrained
Flight Systems via Receding Horizon Optimization", eqs. 17-18.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields

import numpy as np

from .knobs import knob

__all__ = [
    "VehicleParams",
    "MVWT",
    "cartesian_rates",
    "cartesian_dynamics",
    "polar_dynamics",
    "polar_jacobian",
    "polar_rates_and_jacobian",
    "polar_accelerations",
    "cartesian_to_polar",
    "wrap_angle_float",
    "fan_forces",
    "polar_to_cartesian",
    "wrap_angle",
]


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the vehicle and its floor.

    Attributes
    ----------
    m : float
        Mass, kg.
    J : float
        Moment of inertia about the vertical axis, kg m^2.
    eta : float
        Translational viscous friction, kg/s.
    psi : float
        Rotational viscous friction, kg m^2/s.
    r_J : float
        Moment arm of the fan forces, m.
    f_max : float
        Largest force one fan produces, N (the fans only push: forces lie in ``[0, f_max]``).
    r_min, r_max : float
        Radius of the central obstacle and of the outer wall, m (eq. 18).
    """

    m: float = knob(5.0, "the mass", unit="kg", positive=True)
    J: float = knob(0.05, "the moment of inertia about the vertical axis", unit="kg m^2", positive=True)
    eta: float = knob(4.5, "the translational viscous friction", unit="kg/s", positive=True)
    psi: float = knob(0.084, "the rotational viscous friction", unit="kg m^2/s", positive=True)
    r_J: float = knob(0.123, "the moment arm of the fan forces", unit="m", positive=True)
    f_max: float = knob(5.0, "the largest force one fan produces", unit="N", positive=True)
    r_min: float = knob(0.8, "the radius of the central obstacle (eq. 18)", unit="m", positive=True)
    r_max: float = knob(3.0, "the radius of the outer wall (eq. 18)", unit="m", positive=True)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise TypeError(f"vehicle parameter {f.name}={value!r} must be a number")
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"vehicle parameter {f.name}={value!r} must be finite and > 0")
        if self.r_min >= self.r_max:
            raise ValueError(f"r_min={self.r_min} must be below r_max={self.r_max}")

    def scaled(self, *, mass: float = 1.0, inertia: float = 1.0, friction: float = 1.0) -> "VehicleParams":
        """Return a copy with mass, inertia and both frictions multiplied (plant mismatch)."""
        return VehicleParams(
            m=self.m * mass,
            J=self.J * inertia,
            eta=self.eta * friction,
            psi=self.psi * friction,
            r_J=self.r_J,
            f_max=self.f_max,
            r_min=self.r_min,
            r_max=self.r_max,
        )


#: The paper's vehicle (section "Simulation Study for Planar Flight Vehicle") and floor (eq. 18).
MVWT = VehicleParams()


def fan_forces(command, f_max: float) -> np.ndarray:
    """The forces fans give for a command: clipped to ``[0, f_max]``, a non-finite entry -> 0.

    The one rule for every place a command becomes a force (the SITL's fans, the autopilot's
    answer, the summary's cost): the fans only push and saturate at ``f_max``, and a non-finite
    command (a controller fault) gives no thrust rather than full thrust.
    """
    u = np.array(command, dtype=float)
    if u.shape == (2,):  # one command (every tick): on floats, 1.5 us not 4.7
        a, b = u.tolist()
        return np.array([min(max(a, 0.0), f_max) if math.isfinite(a) else 0.0,
                         min(max(b, 0.0), f_max) if math.isfinite(b) else 0.0])
    u[~np.isfinite(u)] = 0.0
    return np.clip(u, 0.0, f_max)


def wrap_angle(a):
    """Wrap angles to ``(-pi, pi]``."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    # np.mod maps +pi to -pi; the convention here is (-pi, pi].
    return np.where(w == -np.pi, np.pi, w)


_TWO_PI = 2.0 * math.pi


def wrap_angle_float(a: float) -> float:
    """:func:`wrap_angle` of one float, without arrays (Python's ``%`` is numpy's ``mod``: the
    same numbers), for the per-tick code."""
    w = (a + math.pi) % _TWO_PI - math.pi
    return math.pi if w == -math.pi else w


def cartesian_rates(th, xd, yd, thd, fsum, fdiff, p: VehicleParams, cos=np.cos, sin=np.sin):
    """The Cartesian equations of motion, written once for floats and arrays alike.

    Returns ``(xdot, ydot, thetadot, xddot, yddot, thetaddot)``. ``fsum = Fs + Fp`` and
    ``fdiff = Fs - Fp``. :func:`cartesian_dynamics` passes arrays; the SITL's plant writes the same
    expressions into its RK4 stages on floats (``sitl.plant.Plant.advance``: its loop runs at 1 kHz,
    where numpy's per-call cost, and even a call's, dominates; ``tests/test_simulator.py`` holds the two
    equal).

    Notes
    -----
    .. math::
        m \\ddot x = -\\eta \\dot x + (F_s + F_p) \\cos\\theta, \\quad
        m \\ddot y = -\\eta \\dot y + (F_s + F_p) \\sin\\theta, \\quad
        J \\ddot\\theta = -\\psi \\dot\\theta + (F_s - F_p) r_J
    """
    return (
        xd,
        yd,
        thd,
        (-p.eta * xd + fsum * cos(th)) / p.m,
        (-p.eta * yd + fsum * sin(th)) / p.m,
        (-p.psi * thd + fdiff * p.r_J) / p.J,
    )


def cartesian_dynamics(X, U, p: VehicleParams = MVWT) -> np.ndarray:
    """Time derivative of the Cartesian state (the plant); see :func:`cartesian_rates`."""
    X = np.asarray(X, dtype=float)
    U = np.asarray(U, dtype=float)
    rates = cartesian_rates(X[..., 2], X[..., 3], X[..., 4], X[..., 5],
                            U[..., 0] + U[..., 1], U[..., 0] - U[..., 1], p)
    return np.stack(np.broadcast_arrays(*rates), axis=-1)


def polar_accelerations(r, rd, bd, thd, fsum, fdiff, c, s, p: VehicleParams):
    """``(rddot, betaddot, thetaddot)`` of eq. 17 for floats and arrays alike, with ``c, s`` the
    cosine and sine of ``theta - beta`` (:func:`polar_rates_and_jacobian` writes them into its
    rates; the estimator's single-state RK4 calls it on floats, where numpy's per-call cost
    would dominate)."""
    inv_m = 1.0 / p.m
    return (r * bd * bd - p.eta * inv_m * rd + fsum * c * inv_m,
            -p.eta * inv_m * bd + (fsum * s * inv_m - 2.0 * rd * bd) / r,
            (-p.psi * thd + fdiff * p.r_J) / p.J)


def polar_dynamics(Z, U, p: VehicleParams = MVWT, bias=None) -> np.ndarray:
    """Time derivative of the polar state, eq. 17 (see :func:`polar_rates_and_jacobian`)."""
    return polar_rates_and_jacobian(Z, U, p, jacobian=False, bias=bias)[0]


def polar_jacobian(Z, U, p: VehicleParams = MVWT) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobians ``(df/dZ, df/dU)`` of :func:`polar_dynamics`.

    Returns arrays of shape ``(..., 6, 6)`` and ``(..., 6, 2)``. At a point of the reference
    circle this is the ``(A, B)`` of eq. 20 (see :func:`rhcflight.common.reference.linearize_polar`).
    """
    _, A, B = polar_rates_and_jacobian(Z, U, p)
    return A, B


def polar_rates_and_jacobian(Z, U, p: VehicleParams = MVWT, jacobian: bool = True, bias=None):
    """Eq. 17 and, optionally, its analytic Jacobians, sharing their common terms.

    Returns ``(f, A, B)`` with ``f = dZ/dt`` of shape ``(..., 6)`` and ``A = df/dZ``, ``B = df/dU``
    (``None`` when ``jacobian`` is False). The one place eq. 17 is written; the MPC evaluates it
    for every node of the horizon four times a tick, so it avoids temporaries where it can.
    ``bias`` (3 accelerations, or None) is added to ``(rddot, betaddot, thetaddot)``: a constant
    disturbance the estimator found (:class:`rhcflight.common.reference.ReferenceCircle`'s
    ``accel_bias``); being constant, it leaves the Jacobians as they are.

    Notes
    -----
    .. math::
        m (r \\ddot\\beta + 2 \\dot r \\dot\\beta) = -\\eta r \\dot\\beta + (F_s + F_p) \\sin(\\theta - \\beta)

        m (\\ddot r - r \\dot\\beta^2) = -\\eta \\dot r + (F_s + F_p) \\cos(\\theta - \\beta)

        J \\ddot\\theta = -\\psi \\dot\\theta + (F_s - F_p) r_J

    Singular at ``r = 0`` (the polar form has no meaning at the origin, which lies inside the
    obstacle).
    """
    Z = np.asarray(Z, dtype=float)
    U = np.asarray(U, dtype=float)
    r, b, th, rd, bd, thd = (Z[..., i] for i in range(6))
    fsum = U[..., 0] + U[..., 1]
    phi = th - b
    c, s = np.cos(phi), np.sin(phi)
    inv_m, inv_r = 1.0 / p.m, 1.0 / r
    fc_m, fs_m = fsum * c * inv_m, fsum * s * inv_m
    shape = np.broadcast_shapes(Z.shape[:-1], U.shape[:-1])
    f = np.empty(shape + (6,))
    f[..., 0], f[..., 1], f[..., 2] = rd, bd, thd
    # the accelerations of the Notes, solved for rddot, bddot and thddot
    f[..., 3], f[..., 4], f[..., 5] = polar_accelerations(r, rd, bd, thd, fsum, U[..., 0] - U[..., 1], c, s, p)
    if bias is not None:
        f[..., 3:] += bias
    if not jacobian:
        return f, None, None
    # Constant entries come from a template; the state-dependent ones are filled in below.
    A0, B0 = _jacobian_template(p)
    A = np.empty(shape + (6, 6))
    A[...] = A0
    B = np.empty(shape + (6, 2))
    B[...] = B0
    fc_mr = fc_m * inv_r
    A[..., 3, 0] = bd * bd
    A[..., 3, 1] = fs_m
    A[..., 3, 2] = -fs_m
    A[..., 3, 4] = 2.0 * r * bd
    B[..., 3, 0] = B[..., 3, 1] = c * inv_m
    A[..., 4, 0] = (2.0 * rd * bd - fs_m) * inv_r * inv_r
    A[..., 4, 1] = -fc_mr
    A[..., 4, 2] = fc_mr
    A[..., 4, 3] = -2.0 * bd * inv_r
    A[..., 4, 4] = -p.eta * inv_m - 2.0 * rd * inv_r
    B[..., 4, 0] = B[..., 4, 1] = s * inv_m * inv_r
    return f, A, B


@functools.lru_cache(maxsize=16)
def _jacobian_template(p: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """The state-independent entries of :func:`polar_rates_and_jacobian`'s Jacobians."""
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3, 3] = -p.eta / p.m
    # thddot = (-psi thd + (Fs - Fp) r_J) / J
    A[5, 5] = -p.psi / p.J
    B[5, 0] = p.r_J / p.J
    B[5, 1] = -p.r_J / p.J
    A.setflags(write=False)
    B.setflags(write=False)
    return A, B


def polar_to_cartesian(Z) -> np.ndarray:
    """Convert polar state(s) to Cartesian state(s) (exact)."""
    Z = np.asarray(Z, dtype=float)
    if Z.shape == (6,):  # one state (the telemetry's, every tick): on floats
        r, b, th, rd, bd, thd = Z.tolist()
        cb, sb = math.cos(b), math.sin(b)
        return np.array([r * cb, r * sb, th, rd * cb - r * bd * sb, rd * sb + r * bd * cb, thd])
    r, b, th, rd, bd, thd = (Z[..., i] for i in range(6))
    cb, sb = np.cos(b), np.sin(b)
    X = np.empty(Z.shape)  # filled column by column: np.stack's generality cost ~6 us a call
    X[..., 0], X[..., 1], X[..., 2] = r * cb, r * sb, th
    X[..., 3], X[..., 4], X[..., 5] = rd * cb - r * bd * sb, rd * sb + r * bd * cb, thd
    return X


def cartesian_to_polar(X, beta_near=None) -> np.ndarray:
    """Convert Cartesian state(s) to polar state(s) (exact away from the origin).

    Parameters
    ----------
    X : array_like, shape (..., 6)
    beta_near : array_like, optional
        The polar angle is only defined modulo 2 pi; when given, ``beta`` is chosen on the branch
        nearest to ``beta_near`` (so a tracked ``beta`` stays continuous). Otherwise it lies in
        ``(-pi, pi]``. ``theta`` is passed through unchanged.
    """
    X = np.asarray(X, dtype=float)
    if X.shape == (6,):  # one state (every tick of the autopilot): on floats, ~3 us not 19
        x, y, th, xd, yd, thd = X.tolist()
        r = math.hypot(x, y)
        b = math.atan2(y, x)
        if beta_near is not None:
            b = beta_near + wrap_angle_float(b - float(beta_near))
        return np.array([r, b, th, (x * xd + y * yd) / r, (x * yd - y * xd) / (r * r), thd])
    x, y, th, xd, yd, thd = (X[..., i] for i in range(6))
    r = np.hypot(x, y)
    b = np.arctan2(y, x)
    if beta_near is not None:
        b = beta_near + wrap_angle(b - beta_near)
    rd = (x * xd + y * yd) / r
    bd = (x * yd - y * xd) / r**2
    return np.stack([r, b, th, rd, bd, thd], axis=-1)
