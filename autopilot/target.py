r"""The steady-state target calculation of offset-free MPC: the circle the vehicle should settle on
under an estimated disturbance, chosen by the flight's own cost.

Pure (no I/O, no clock). :class:`rhcflight.autopilot.estimator.OffsetFreeController` calls
:func:`cost_optimal_target` every tick with the filter's disturbance (``settings.kf.target ==
"cost"``, the default); ``"track"`` keeps the commanded radius and phase (offset-free in ``r``
and ``beta``, the heading and the forces whatever the disturbed vehicle needs there).

Notes
-----
Under a constant disturbance ``b`` (polar accelerations added to eq. 17) the circles the vehicle
can hold at the commanded rate ``xi`` form a family in the radius ``rho' = rho + dr`` and the
phase ``beta0' = beta0 + dbeta``: each has its heading offset and trim forces from the disturbed
eq. 17 (:meth:`ReferenceCircle.with_bias`). A rate other than ``xi`` would let the ``beta`` error
grow without bound, so ``xi`` stays. On such a circle the flight's stage cost (the summary's,
``e'Q e + du'R du`` against the *commanded* circle and its trim) is a constant rate

.. math:: \ell(dr, d\beta) = e' Q e + \delta u' R\, \delta u, \quad
          e = (dr,\ d\beta,\ d\beta + \phi(\rho') - \phi_0,\ 0, 0, 0), \quad
          \delta u = U_{trim}(\rho'; b) - U_{trim,0},

with ``phi = atan2(F sin, F cos)`` the thrust's direction against ``theta - beta``. The target
minimizes it: with a mass or a fan-gain error, the forces the commanded radius needs cost more
than a little less radius and a heading shared with the phase. Offset-free tracking in ``r`` and
``beta`` (``dr = dbeta = 0``) pays the whole force and heading difference at every second; the
clairvoyant optimum of the flight (``rhc-optimum`` on the true plant) settles on this
compromise. ``ell`` is a smooth function of two variables, close to quadratic (``phi`` and the
thrust's magnitude are smooth in ``rho'``, and ``e`` is linear in ``dbeta``): Gauss-Newton in
``(dr, dbeta)`` from the previous target, two steps per call, on floats. With no disturbance the
minimum is ``dr = dbeta = 0``, the commanded circle itself.

The radius is held inside the floor less ``margin`` and within ``max_dr`` of the command; the
caller checks that the trim stays inside the fans' range.

References
----------
K. R. Muske, T. A. Badgwell, "Disturbance modeling for offset-free linear model predictive
control", Journal of Process Control 12(5), 2002 (the target calculation). G. Pannocchia, J. B.
Rawlings, "Disturbance models for offset-free model-predictive control", AIChE Journal 49(2), 2003.
"""

from __future__ import annotations

import math

import numpy as np

from rhcflight.common.reference import ReferenceCircle

__all__ = ["cost_optimal_target", "steady_cost_rate"]


def _trim_and_phase(c: ReferenceCircle, rho: float, bias) -> tuple[float, float, float, float, float]:
    """``(thrust, torque, phi, dthrust/drho, dphi/drho)`` of the circle ``(rho, c.xi)`` under ``bias``
    (eq. 17 at rest on it, as :meth:`ReferenceCircle._balance`)."""
    p, xi = c.params, c.xi
    br, bb, bt = bias
    fc = -p.m * (rho * xi * xi + br)
    fs = p.eta * rho * xi - p.m * rho * bb
    dfc, dfs = -p.m * xi * xi, p.eta * xi - p.m * bb
    thrust = math.hypot(fc, fs)
    torque = (p.psi * xi - p.J * bt) / p.r_J
    return (thrust, torque, math.atan2(fs, fc), (fc * dfc + fs * dfs) / thrust,
            (fc * dfs - fs * dfc) / (thrust * thrust))


def _terms(c: ReferenceCircle, dr: float, db: float, bias, ref, gains=(1.0, 1.0)):
    """``(e3, de3, du, ddu)``: the error's ``(r, beta, theta)`` part and the commanded forces'
    change from the commanded trim at ``(dr, dbeta)``, with their derivatives (``de3`` in ``(dr,
    dbeta)``, ``ddu`` (two entries) in ``dr``: the forces do not move with the phase). A fan of
    gain ``g`` is commanded ``F / g`` for the force ``F`` it must give."""
    thrust0, torque0, phi0 = ref
    thrust, torque, phi, dthrust, dphi = _trim_and_phase(c, c.rho + dr, bias)
    dphi0 = math.remainder(phi - phi0, 2.0 * math.pi)  # the heading offset's change, on its branch
    e3 = (dr, db, db + dphi0)
    # (F_s, F_p) = ((torque + thrust) / 2, (thrust - torque) / 2): the torque does not move with rho
    gs, gp = gains
    du = (0.5 * (thrust + torque) / gs - 0.5 * (thrust0 + torque0), 0.5 * (thrust - torque) / gp - 0.5 * (thrust0 - torque0))
    return e3, ((1.0, 0.0), (0.0, 1.0), (dphi, 1.0)), du, (0.5 * dthrust / gs, 0.5 * dthrust / gp)


def _rate(e3, du, Q3, R) -> float:
    return (sum(e3[i] * Q3[i][j] * e3[j] for i in range(3) for j in range(3))
            + sum(du[i] * R[i][j] * du[j] for i in range(2) for j in range(2)))


def steady_cost_rate(commanded: ReferenceCircle, bias, Q, R, dr: float = 0.0, dbeta: float = 0.0,
                     gains=(1.0, 1.0)) -> float:
    """``ell(dr, dbeta)`` of the module notes: the stage cost per second of holding the circle
    ``(rho + dr, beta0 + dbeta)`` under ``bias`` with fans of ``gains``, scored against ``commanded``."""
    ref = _trim_and_phase(commanded, commanded.rho, (0.0, 0.0, 0.0))[:3]
    e3, _, du, _ = _terms(commanded, dr, dbeta, bias, ref, gains)
    return _rate(e3, du, np.asarray(Q, dtype=float)[:3, :3].tolist(), np.asarray(R, dtype=float).tolist())


def cost_optimal_target(commanded: ReferenceCircle, bias, Q, R, *, start: tuple[float, float] = (0.0, 0.0),
                        r_lo: float, r_hi: float, max_dr: float, steps: int = 2,
                        gains=(1.0, 1.0)) -> tuple[float, float]:
    """``(dr, dbeta)`` minimizing the steady cost rate of the module notes.

    Parameters
    ----------
    commanded : ReferenceCircle
        The commanded circle (its own bias ignored: the cost is against its unbiased trim).
    bias : 3 floats
        The estimated disturbance, polar accelerations (m/s^2, rad/s^2, rad/s^2).
    Q, R : array_like
        The stage weights (6x6, 2x2; only Q's ``(r, beta, theta)`` block matters: the rates'
        errors vanish on a circle at the commanded rate).
    start : (dr, dbeta)
        Where Gauss-Newton starts (the previous target: the disturbance moves slowly; from zero
        three steps reach the minimum to 1e-10 m for a mass 0.8x).
    r_lo, r_hi : float
        The target radius's bounds, m (the floor less the margin).
    max_dr : float
        The largest ``|dr|``, m.
    steps : int
        Gauss-Newton steps (on floats: ~6 us each; the estimator calls this every tick).
    gains : 2 floats
        The fans' gains (the joint filter's, :mod:`rhcflight.autopilot.fan_kf`): the forces are
        scored as commanded, ``F / g``.
    """
    (q00, q01, q02), (q10, q11, q12), (q20, q21, q22) = ([float(v) for v in row[:3]] for row in Q[:3])
    (r00, r01), (r10, r11) = ([float(v) for v in row] for row in R)
    ref = _trim_and_phase(commanded, commanded.rho, (0.0, 0.0, 0.0))[:3]
    lo, hi = max(r_lo - commanded.rho, -max_dr), min(r_hi - commanded.rho, max_dr)
    dr, db = min(max(float(start[0]), lo), hi), float(start[1])
    for _ in range(steps):
        (e0, e1, e2), (_, _, (p, _)), (u0, u1), (d0, d1) = _terms(commanded, dr, db, bias, ref, gains)
        # Gauss-Newton's normal equations H s = -g for ell = e'Q e + du'R du in (dr, dbeta), with
        # de/d(dr) = (1, 0, p), de/d(dbeta) = (0, 1, 1), d(du)/d(dr) = (d0, d1)
        Qe0 = q00 * e0 + q01 * e1 + q02 * e2
        Qe1 = q10 * e0 + q11 * e1 + q12 * e2
        Qe2 = q20 * e0 + q21 * e1 + q22 * e2
        g0 = Qe0 + p * Qe2 + d0 * (r00 * u0 + r01 * u1) + d1 * (r10 * u0 + r11 * u1)
        g1 = Qe1 + Qe2
        h00 = q00 + p * (q02 + q20) + p * p * q22 + d0 * d0 * r00 + d0 * d1 * (r01 + r10) + d1 * d1 * r11
        h01 = q01 + q02 + p * (q21 + q22)
        h11 = q11 + q12 + q21 + q22
        det = h00 * h11 - h01 * h01
        if not det > 0.0:
            break
        dr = min(max(dr - (h11 * g0 - h01 * g1) / det, lo), hi)
        db = db - (h00 * g1 - h01 * g0) / det
    return dr, db
