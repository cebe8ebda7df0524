r"""The fans' gains as states of the filter: a joint extended Kalman filter on eq. 17 with each fan's
gain, the constant disturbance and the floor-frame push (issue 27's estimation of the actuator).
Pure (no I/O, no clock).

Notes
-----
A fan whose force is ``g_i`` times the commanded ``u_i`` is a multiplicative error: its effect
scales with the force commanded, which the additive disturbance of
:class:`~rhcflight.autopilot.estimator.DisturbanceKF` follows only as fast as its random walk
lets it. Here the gains are states beside it (13 in all):

.. math:: \dot Z = f_{17}(Z, g \odot U) + G\,(b + T(r, \beta) f), \quad b_\theta = 0, \quad \dot g = w_g, \quad
          \dot b = w_b, \quad \dot f = w_f, \quad y = Z + v,

with ``g = (g_s, g_p)`` a random walk of ``gain_rate`` per sqrt(s) from the prior ``1 +- gain_std0``.
The Jacobian's gain columns are the fans' columns of eq. 17's input matrix times the force
commanded, ``B_i(Z) u_i``: a gain is observable while its fan pushes, and it is told from the
polar bias ``b`` by how the forces vary (a constant ``b`` does not follow them; at a perfectly
steady state with constant forces the two are one direction, which the random walks' ratio
shares, the gains taking what moves fast). A lighter or heavier vehicle reads as both gains
moved alike (every force acts ``m / m'`` times), a weakened fan as one gain apart.

Its uncertainty is the covariance's gain block: ``std = sqrt(P[11, 11]), sqrt(P[12, 12])``; the
detector (:class:`~rhcflight.autopilot.damage.FanFaultDetector`) declares a fault when a gain has
left its band ``1 - n_sigma std`` for ``HOLD_S``. The controller plans in the forces the fans
really give, ``v = g u`` (nominal model, bounds ``0 <= v_i <= g_i f_max``), and commands ``u = v / g``
(:class:`~rhcflight.autopilot.estimator.OffsetFreeController`).

No heading bias: beside the fans' difference it would be the same direction at a steady state,
and its wide prior took a weak fan's torque (estimates 1.15 and 0.48 for a true 1.0 and 0.6); the
heading's constant errors (a torque, the rotational friction) are read as the fans' difference.
So the disturbances are ``b_r, b_beta, f_x, f_y, g_s, g_p``: six, as many as the measured outputs.

References
----------
D. Simon, "Optimal State Estimation", Wiley 2006, section 13.4 (the joint extended Kalman filter
for states and parameters).
"""

from __future__ import annotations

import math

import numpy as np

from .estimator import DisturbanceKF
from rhcflight.common.vehicle import polar_rates_and_jacobian

__all__ = ["FanGainKF", "GAIN_LO", "GAIN_HI"]

#: The gains the model flies with are clipped to this band (a fan estimated below it is as good as
#: failed, one above it is not counted on: the filter's transient is no force to plan with).
GAIN_LO, GAIN_HI = 0.2, 1.5


class FanGainKF(DisturbanceKF):
    """:class:`DisturbanceKF` with the fans' gains as two more states: ``(Z, b, f, g_s, g_p)``.

    Parameters
    ----------
    params : VehicleParams
        The model's vehicle (the nominal one; its forces are scaled by the gains).
    est : EstimatorSettings
        Its ``gain_rate`` and ``gain_std0`` tune the gains.
    max_step_s : float
        Longest RK4 step of a prediction, s.
    compiled : bool
        The step through the compiled kernel (:func:`rhcflight.autopilot.kernels.kf_step`, which
        takes 11 or 13 states; default) or this class's numpy :meth:`step` (the reference, tested
        equal in ``tests/test_kernels.py``).
    """

    N = 13
    #: The band its gains are clipped to for the plans (:meth:`model_gains`).
    GAIN_BAND = (GAIN_LO, GAIN_HI)

    def __init__(self, params, est, max_step_s: float = 0.02, compiled: bool = True):
        super().__init__(params, est, max_step_s=max_step_s, compiled=compiled)
        # the bias is what the gains leave: slower than the additive filter's, or it takes a share
        # of a weak fan's thrust (gains 0.92, 0.56 for a true 1.0, 0.6 at the additive rate 0.02)
        self.bias_rate = est.joint_bias_rate

    @property
    def gains(self) -> tuple[float, float]:
        """The estimated gains ``(g_s, g_p)``."""
        return float(self.x[11]), float(self.x[12])

    @property
    def gain_std(self) -> tuple[float, float]:
        """Their standard deviations (the covariance's gain block)."""
        return math.sqrt(max(self.P[11, 11], 0.0)), math.sqrt(max(self.P[12, 12], 0.0))

    def model_gains(self) -> np.ndarray:
        """The gains the controller plans with: the estimate clipped to ``[GAIN_LO, GAIN_HI]``."""
        gs, gp = float(self.x[11]), float(self.x[12])  # floats: every tick (np.clip's wrapper is ~5 us)
        return np.array([min(max(gs, GAIN_LO), GAIN_HI), min(max(gp, GAIN_LO), GAIN_HI)])

    def reset(self, t: float, Z) -> None:
        """:meth:`DisturbanceKF.reset`, the gains at 1 with the prior std ``gain_std0``."""
        super().reset(t, Z)
        self.x = np.concatenate([self.x, [1.0, 1.0]])
        P = np.zeros((13, 13))
        P[:11, :11] = self.P
        P[11, 11] = P[12, 12] = self.est.gain_std0 ** 2
        # no heading bias: the fans' difference is the torque's one channel (beside it, at a steady
        # state, a bias and a gain are one direction, and the bias's wide prior took a weak fan's
        # torque: 1.15 and 0.48 for a true 1.0 and 0.6)
        P[8, :] = P[:, 8] = 0.0
        self.P = P

    def rk4(self, x, u, h) -> np.ndarray:
        """One RK4 step with the forces the fans give, ``g u`` (the gains held over the step)."""
        gs, gp = float(x[11]), float(x[12])
        xn = super().rk4(x[:11], (gs * float(u[0]), gp * float(u[1])), h)
        return np.concatenate([xn, [gs, gp]])

    def step(self, x, P, u, h):
        """``(x, P)`` one step on: the covariance through the 13-state Jacobian to second order."""
        xn = self.rk4(x, u, h)
        if P is None:
            return xn, None
        g = x[11:13]
        ug = np.array([g[0] * u[0], g[1] * u[1]])
        Z, fx, fy = x[:6], x[9], x[10]
        r, beta = max(Z[0], 0.1), Z[1]
        cb, sb = math.cos(beta), math.sin(beta)
        _, Az, Bz = polar_rates_and_jacobian(Z, ug, self.p, bias=x[6:9])
        A = np.zeros((13, 13))
        A[:6, :6] = Az
        A[3:6, 6:9] = np.eye(3)
        ft = fy * cb - fx * sb
        A[3, 1] += ft
        A[4, 1] += -(fx * cb + fy * sb) / r
        A[4, 0] += -ft / (r * r)
        A[3, 9], A[3, 10], A[4, 9], A[4, 10] = cb, sb, -sb / r, cb / r
        A[:6, 11] = Bz[:, 0] * u[0]  # d f / d g_i = B_i(Z) u_i
        A[:6, 12] = Bz[:, 1] * u[1]
        hA = h * A
        F = np.eye(13) + hA + 0.5 * hA @ hA
        e, th = self.est, self.theta_scale
        q = np.array([0.0, 0.0, 0.0,
                      e.accel_std, e.accel_std / r, e.accel_std * th,
                      self.bias_rate, self.bias_rate / r, 0.0, e.force_rate, e.force_rate,
                      e.gain_rate, e.gain_rate]) ** 2 * h
        return xn, F @ P @ F.T + np.diag(q)

