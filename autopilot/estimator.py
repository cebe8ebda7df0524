r"""State and disturbance estimation for offset-free tracking: a Kalman filter on eq. 17 with an
augmented constant disturbance, and the controller wrapper that tracks with its estimate.

Pure (no I/O, no clock). :func:`rhcflight.autopilot.factory.make_controller` wraps the LQR or the
RHC in an :class:`OffsetFreeController` when ``settings.estimator == "kf"`` (the default).

Notes
-----
The disturbance is two constant parts: a polar bias ``b = (b_r, b_beta, b_theta)`` added to eq.
17's ``(rddot, betaddot, thetaddot)``, and a floor-frame acceleration ``f = (f_x, f_y)`` (a push
per unit mass) seen in the polar frame through ``beta``:

.. math:: \dot Z = f_{17}(Z, U) + G\,(b + T(r, \beta) f), \quad \dot b = w_b, \quad \dot f = w_f,
          \quad y = Z + v,

with ``G = [0; I_3]`` and ``T(r, beta) f = (f_x cos beta + f_y sin beta, (f_y cos beta - f_x sin
beta) / r, 0)``. The polar frame is the one in which the circle's steady state is constant, so a
body-fixed mismatch (mass, inertia, fan gains) is a constant ``b``; a constant push on the floor
turns with ``beta`` and is ``f``. The model is discretized by an RK4 step as the RHC's
(:func:`rhcflight.autopilot.prediction.rk4_step`, with the bias; on floats for one state), its
covariance propagated with ``F = I + hA + (hA)^2/2`` from the augmented Jacobian at the step's
start (an extended Kalman filter, 11 states).

Offset-free tracking follows Pannocchia & Rawlings (2003) and Maeder, Borrelli & Morari (2009):
the disturbances (5) do not outnumber the measured outputs (6), and the augmented pair is
observable (``C = I``; the ``b`` columns are independent, and ``f`` differs from ``b`` as ``beta``
turns). The target is a circle balancing the current disturbance ``b + T f``: its trim forces and
heading offset solve the disturbed eq. 17, so it is an equilibrium of the disturbed model. By
default (``kf.target = "cost"``) it is the one of least stage cost against the commanded circle
and its trim (:mod:`rhcflight.autopilot.target`: a radius and a phase off the commanded ones,
:meth:`ReferenceCircle.offset`; its radius inside the floor and clear of the fences), the steady
state the clairvoyant optimum settles on; with ``"track"`` it is the commanded radius and phase
(:meth:`ReferenceCircle.with_bias`). At a closed-loop steady state with the filter converged, the
innovations vanish, the disturbed model reproduces the true motion, and the controller, which
predicts with the bias (RHC) or feeds the bias's trim forward (LQR), has zero error against its
target (with ``track``: ``r`` and ``beta`` on the commanded circle, ``theta`` at the heading the
true vehicle needs there). (A push on the floor calls for a target that moves once a lap; the
quasi-static one here leaves a small periodic error: docs/estimation.md.)

Measurements may be ``latency_s`` old (known): each is fused at its own time, and the state the
controller gets is predicted from there to the tick with the forces applied since. A tick with
no new measurement (the same one again) is a prediction only.

References
----------
G. Pannocchia, J. B. Rawlings, "Disturbance models for offset-free model-predictive control",
AIChE Journal 49(2), 2003. U. Maeder, F. Borrelli, M. Morari, "Linear offset-free model predictive
control", Automatica 45(10), 2009.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .control import ControlOutput
from .damage import FanFault, FanFaultDetector, degraded_circle, fan_gain_fit
from .target import cost_optimal_target
from rhcflight.common.fences import feasible_radii
from rhcflight.common.reference import ReferenceCircle, InfeasibleReference
from rhcflight.common.scenario import ControllerSettings, EstimatorSettings
from rhcflight.common.vehicle import VehicleParams, fan_forces, polar_accelerations, polar_rates_and_jacobian

__all__ = ["DisturbanceKF", "ForceHistory", "OffsetFreeController"]



def total_bias(x) -> np.ndarray:
    """The disturbance of the filter state ``x`` as polar accelerations: the polar bias ``b``
    plus the floor-frame acceleration ``f`` seen in the polar frame at ``x``'s ``r`` and ``beta``."""
    r, beta, _, _, _, _, b0, b1, b2, fx, fy = x[:11].tolist()  # floats: every tick
    r = max(r, 0.1)
    cb, sb = math.cos(beta), math.sin(beta)
    return np.array([b0 + fx * cb + fy * sb, b1 + (fy * cb - fx * sb) / r, b2])
_TWO_PI = 2.0 * np.pi
#: The longest gap between two measurements the filter predicts across with the forces really
#: applied, s (the force history's length beyond the latency).
MAX_GAP_S = 2.0


class DisturbanceKF:
    """The extended Kalman filter of the module notes: state ``(Z, b, f)``, 11 entries.

    Parameters
    ----------
    params : VehicleParams
        The model's vehicle (the nominal one).
    est : EstimatorSettings
    max_step_s : float
        Longest RK4 step of a prediction, s (a longer interval is split).
    compiled : bool
        The covariance step and the update through :mod:`rhcflight.autopilot.kernels` (numba;
        default), or the numpy reference (:meth:`_step`, the update's ``solve``): the same numbers
        to rounding (``tests/test_kernels.py``), 3.5 us instead of 51 for a step.
    """

    N = 11

    def __init__(self, params: VehicleParams, est: EstimatorSettings, max_step_s: float = 0.02,
                 compiled: bool = True):
        self.p, self.est, self.max_step_s = params, est, max_step_s
        self._kernels = None
        if compiled:
            from . import kernels  # numba: imported only where it is used

            self._kernels = kernels
            # the first calls load (or compile) the kernels: paid here, not by the first tick
            x, P = np.r_[1.0, np.zeros(10)], np.eye(11)
            kernels.kf_step(x, P, (0.0, 0.0), 0.01, params, 0.0, 0.0, 0.0, 1.0)  # propagate's (the update's is kf_update)
            kernels.kf_update(x, P, [((0.0, 0.0), 0.01)], x[:6], params, 0.0, 0.0, 0.0, 1.0, 0.0, 0.01, 0.01, 0.01)
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.t: float | None = None  # time of the estimate, s
        # the polar bias's random walk per component: radial as given, tangential over r, angular
        # by m r_J / J (a force error on one fan moves theta that much more than r)
        self.theta_scale = params.m * params.r_J / params.J  # the heading's bias in the tangential's units
        self.bias_rate = est.bias_rate  # the polar bias's random walk

    @property
    def ready(self) -> bool:
        return self.x is not None

    @property
    def bias(self) -> np.ndarray:
        """The whole disturbance now, as polar accelerations: ``b`` plus the floor-frame ``f``
        turned into the polar frame at the estimate's ``beta`` and ``r``."""
        return total_bias(self.x)

    def _meas_var(self, r: float) -> np.ndarray:
        e = self.est
        r = max(r, 0.1)
        return np.array([e.pos_std_m, e.pos_std_m / r, e.angle_std_rad, e.vel_std, e.vel_std / r, e.vel_std]) ** 2

    def reset(self, t: float, Z) -> None:
        """Start from the measurement ``Z`` at ``t`` and no disturbance (prior stds ``bias_std0``
        for ``b``, ``force_std0`` for ``f``)."""
        Z = np.asarray(Z, dtype=float)
        e, r = self.est, max(Z[0], 0.1)
        self.x = np.concatenate([Z, np.zeros(5)])
        prior = [e.bias_std0, e.bias_std0 / r, e.bias_std0 * self.theta_scale, e.force_std0, e.force_std0]
        self.P = np.diag(np.concatenate([self._meas_var(Z[0]), np.square(prior)]))
        self.t = t

    def rk4(self, x, u, h) -> np.ndarray:
        """One RK4 step of the filter's model, the disturbed eq. 17, from the extended state ``x``
        with forces ``u`` over ``h`` s (on floats: a single state, no numpy per stage)."""
        p = self.p
        r, b, th, rd, bd, thd, b0, b1, b2, fx, fy = (float(v) for v in x)
        fsum, fdiff = float(u[0] + u[1]), float(u[0] - u[1])
        cos, sin = math.cos, math.sin

        def rates(r, b, th, rd, bd, thd):
            phi = th - b
            a0, a1, a2 = polar_accelerations(r, rd, bd, thd, fsum, fdiff, cos(phi), sin(phi), p)
            cb, sb = cos(b), sin(b)
            return rd, bd, thd, a0 + b0 + fx * cb + fy * sb, a1 + b1 + (fy * cb - fx * sb) / r, a2 + b2

        z = (r, b, th, rd, bd, thd)
        k1 = rates(*z)
        k2 = rates(*(zi + 0.5 * h * ki for zi, ki in zip(z, k1)))
        k3 = rates(*(zi + 0.5 * h * ki for zi, ki in zip(z, k2)))
        k4 = rates(*(zi + h * ki for zi, ki in zip(z, k3)))
        c = h / 6.0
        return np.array([zi + c * (a + 2.0 * b_ + 2.0 * d + e) for zi, a, b_, d, e in zip(z, k1, k2, k3, k4)]
                        + [b0, b1, b2, fx, fy])

    def step(self, x, P, u, h):
        """``(x, P)`` one step of ``h`` s on: the state by :meth:`rk4`, the covariance (None: not
        asked for) through the step's Jacobian (the numpy reference of the compiled ``kf_step``)."""
        xn = self.rk4(x, u, h)
        if P is None:
            return xn, None
        # the covariance through the step's Jacobian to second order, F = I + hA + (hA)^2 / 2 (one
        # Jacobian, not RK4's four: the gain, not the state, depends on it)
        Z, fx, fy = x[:6], x[9], x[10]
        r, beta = max(Z[0], 0.1), Z[1]
        cb, sb = math.cos(beta), math.sin(beta)
        A = np.zeros((11, 11))
        A[:6, :6] = polar_rates_and_jacobian(Z, u, self.p, bias=x[6:9])[1]
        A[3:6, 6:9] = np.eye(3)
        ft = fy * cb - fx * sb  # the floor force's tangential part
        A[3, 1] += ft
        A[4, 1] += -(fx * cb + fy * sb) / r
        A[4, 0] += -ft / (r * r)
        A[3, 9], A[3, 10], A[4, 9], A[4, 10] = cb, sb, -sb / r, cb / r
        hA = h * A
        F = np.eye(11) + hA + 0.5 * hA @ hA
        e = self.est
        th = self.theta_scale
        q = np.array([0.0, 0.0, 0.0,
                      e.accel_std, e.accel_std / r, e.accel_std * th,
                      e.bias_rate, e.bias_rate / r, e.bias_rate * th, e.force_rate, e.force_rate]) ** 2 * h
        return xn, F @ P @ F.T + np.diag(q)

    def propagate(self, t_to: float, forces: "ForceHistory", *, covariance: bool = True):
        """``(x, P)`` predicted from the estimate's time to ``t_to`` with the forces applied
        (``P`` None when ``covariance`` is False); the filter itself is not changed."""
        x, P = self.x.copy(), (self.P.copy() if covariance else None)
        k, e = self._kernels, self.est
        for u, h in forces.segments(self.t, t_to, self.max_step_s):
            if k is not None:
                # compiled: the covariance comes with the state for ~2 us (the float RK4 took ~15),
                # and is dropped when not asked for
                x, Pn = k.kf_step(x, self.P if P is None else P, u, h, self.p, e.accel_std, self.bias_rate, e.force_rate,
                                  self.theta_scale, e.gain_rate)
                P = None if P is None else Pn
            else:
                x, P = self.step(x, P, u, h)
        return x, P

    def update(self, t: float, Z, forces: "ForceHistory") -> None:
        """Fuse the measurement ``Z`` taken at ``t`` (predicting to it first)."""
        k, e = self._kernels, self.est
        if k is not None:  # compiled, in one call (the numpy reference below: tests/test_kernels.py)
            self.x, self.P = k.kf_update(self.x, self.P, list(forces.segments(self.t, t, self.max_step_s)), Z, self.p,
                                         e.accel_std, self.bias_rate, e.force_rate, self.theta_scale, e.gain_rate,
                                         e.pos_std_m, e.angle_std_rad, e.vel_std)
            self.t = t
            return
        x, P = self.propagate(t, forces)
        innov = np.asarray(Z, dtype=float) - x[:6]
        innov[1] = math.remainder(innov[1], _TWO_PI)  # angle innovations wrapped
        innov[2] = math.remainder(innov[2], _TWO_PI)
        S = P[:6, :6] + np.diag(self._meas_var(x[0]))
        K = np.linalg.solve(S, P[:6, :]).T  # P H' S^-1 with H = [I 0] (S symmetric)
        x = x + K @ innov
        P = P - K @ P[:6, :]  # (I - K H) P
        self.P = 0.5 * (P + P.T)  # kept symmetric against round-off
        self.x, self.t = x, t


_NO_FORCE = (0.0, 0.0)


class ForceHistory:
    """The forces applied, piecewise constant from each tick on (bounded: the last ``keep``)."""

    def __init__(self, keep: int = 64):
        self._t: deque = deque(maxlen=keep)
        self._u: deque = deque(maxlen=keep)

    def add(self, t: float, u) -> None:
        self._t.append(t)
        self._u.append((float(u[0]), float(u[1])))  # floats: the compiled update takes them as they are

    def segments(self, t0: float, t1: float, max_step: float):
        """``(u, h)`` pieces covering ``[t0, t1]``, none longer than ``max_step``."""
        if t1 <= t0 + 1e-12:
            return
        if not self._t or self._t[-1] <= t0 + 1e-12:
            # nothing applied after t0 (every tick: the filter is a tick behind): one piece
            pieces = [(t0, t1, self._u[-1] if self._u else _NO_FORCE)]
        else:
            # the entries from the last one at or before t0 on, found from the newest back (a
            # dropout's gap reaches far back; a tick's, one entry)
            i = len(self._t) - 1
            while i >= 0 and self._t[i] > t0 + 1e-12:
                i -= 1
            u = self._u[i] if i >= 0 else _NO_FORCE  # zero before the first (not yet armed)
            pieces, a = [], t0
            for j in range(i + 1, len(self._t)):
                tj = self._t[j]
                if tj >= t1 - 1e-12:
                    break
                pieces.append((a, tj, u))
                a, u = tj, self._u[j]
            pieces.append((a, t1, u))
        for a, b, u in pieces:
            n = max(1, math.ceil((b - a) / max_step - 1e-9))
            for _ in range(n):
                yield u, (b - a) / n


class OffsetFreeController:
    """A controller (LQR or RHC) tracking with the filter's state and disturbance estimates.

    Each step: fuse the measurement (if new) at its time ``t - latency_s``, predict to ``t`` with
    the forces applied, give the controller the biased circle as its reference (the target) and
    the estimated state, and remember the force it commands. With a controller that prepares its
    ticks ahead (``PREPARES``: the RHC) the target moves between ticks instead, in
    :meth:`prepare`: the bias fused at one tick is the next tick's, so that the controller can
    build the next tick's QP while the vehicle flies (a step with nothing prepared retargets
    first, with the same bias: preparing or not, the flight is the same to rounding). The LQR law
    has nothing to prepare and takes each bias at once.

    Parameters
    ----------
    inner : controller
        Built for the nominal circle; this wrapper moves its reference's bias.
    circle : ReferenceCircle
        The commanded (nominal) circle.
    settings : ControllerSettings
    kf : DisturbanceKF, optional
        The filter (default: a :class:`DisturbanceKF` of ``settings.kf``). One with the fans' gains
        as states (:class:`~rhcflight.autopilot.fan_kf.FanGainKF`, ``kf.fan_model = "joint"``)
        makes the controller plan in the forces the fans give, ``v = g u``, within ``[0, g f_max]``,
        and command ``u = v / g``; its gains and their stds feed the fan watch.
    """

    def __init__(self, inner, circle: ReferenceCircle, settings: ControllerSettings, kf: DisturbanceKF | None = None):
        self.inner = inner
        self.settings = settings
        self.Q, self.R = inner.Q, inner.R
        self.nominal = circle
        self.kf = kf if kf is not None else DisturbanceKF(circle.params, settings.kf, max_step_s=settings.tick_s)
        self._joint = self.kf.N > DisturbanceKF.N  # the gains are filter states (autopilot/fan_kf.py)
        self._g = np.ones(2)  # the gains the controller plans with (1: the fit, or not estimated yet)
        # the forces of every tick back to the oldest measurement still to come: the latency and a
        # camera dropout of up to MAX_GAP_S (a measurement after a longer gap is fused with the
        # oldest force kept for what is older; kept 0.32 s, a 0.5 s dropout's first forces were
        # taken as zero and its gains came out at 0.8)
        keep = int(math.ceil((settings.kf.latency_s + MAX_GAP_S) / settings.tick_s)) + 16
        self.forces = ForceHistory(keep=keep)
        self._last_meas: list | None = None  # the last measurement, as floats
        self._bias = np.zeros(3)
        # the target calculation (autopilot/target.py): the stage weights as floats, the radii it
        # keeps to, and the last target's offset (where the next one's search starts)
        self._cost_target = settings.kf.target == "cost"
        self._Q3, self._R2 = np.asarray(self.Q)[:3, :3].tolist(), np.asarray(self.R).tolist()
        self._r_bounds = self._radius_bounds(circle)
        self._offset = (0.0, 0.0)
        self._target_cst = None  # the compiled target's constants (kernels.target_constants), made at its first call
        self.estimate: np.ndarray | None = None  # the state given to the controller last tick
        # a weakened fan (autopilot/damage.py): its gains read off the disturbance each tick, the
        # fault declared (again when weaker), and the circle degraded to one the damaged fans can hold
        self._faults = settings.kf.fan_faults
        self._detector = FanFaultDetector() if self._faults != "off" else None
        self._u_last: tuple[float, float] | None = None  # the force applied since the last tick (N)
        self._t_last = 0.0  # the last tick's time (a degraded circle keeps its phase then)
        self.gains: tuple[float, float] = (1.0, 1.0)
        self.fan_fault: FanFault | None = None
        self.degraded: ReferenceCircle | None = None  # the circle flown instead of the commanded one
        self._ahead = self.PREPARES = inner.PREPARES  # the target moves in prepare() (the Controller contract)
        self._prepared: float | None = None  # the tick prepare() readied (retargeted) for

    @property
    def reference(self) -> ReferenceCircle:
        """The target tracked last tick: the commanded circle with the estimated bias."""
        return self.inner.reference

    @property
    def bias(self) -> np.ndarray:
        return self._bias.copy()

    def _radius_bounds(self, circle: ReferenceCircle) -> tuple[float, float]:
        """The radii a target circle may have: the floor less the radius margin, on the commanded
        circle's side of every fence (common/fences.py): a target across a keep-out would be a
        circle the plans could never settle on."""
        st, p = self.settings, circle.params
        m = st.tuning.radius_margin
        return feasible_radii(circle.rho, st.keepouts, st.inclusion, p.r_min + m, p.r_max - m)

    def set_reference(self, circle: ReferenceCircle) -> None:
        if self.fan_fault is not None and self._faults == "degrade":  # a circle the damaged fans can hold
            self.degraded = degraded_circle(circle, self.fan_fault.gains, self._t_last)
            circle = self.degraded if self.degraded is not None else circle
        self.nominal = circle
        self._r_bounds = self._radius_bounds(circle)
        self._offset = (0.0, 0.0)
        self._target_cst = None  # another circle's vehicle, maybe
        self.inner.set_reference(self._target(self._bias)[0])

    def _target(self, bias) -> tuple[ReferenceCircle, tuple[float, float]]:
        """The target for the whole disturbance ``bias`` and its offset ``(dr, dbeta)`` from the
        commanded circle (``target = "track"``: no offset). The offset is chosen for the polar
        bias ``b`` alone: a push on the floor turns once a lap in the polar frame and has no
        steady state to choose (a target chosen for ``b + T f`` followed it round the lap, 0.125
        off it at 40 s for the push (0.3, -0.2) N; this one balances it quasi-statically, 0.027)."""
        if not bias.any():
            return self.nominal, (0.0, 0.0)
        if not self._cost_target:
            return self.nominal.with_bias(bias), (0.0, 0.0)
        lo, hi = self._r_bounds
        c, gains, max_dr = self.nominal, tuple(self._g.tolist()), self.settings.kf.target_max_dr
        k = self.kf._kernels
        if k is not None:  # compiled (the filter's kernels): the same Gauss-Newton, ~4 us instead of ~49
            off = k.target_offset(*self._compiled_target(k, c), self.kf.x[6:9], gains, self._offset,
                                  *self._offset_bounds(c))
        else:
            off = cost_optimal_target(c, self.kf.x[6:9], self._Q3, self._R2, start=self._offset, r_lo=lo, r_hi=hi,
                                      max_dr=max_dr, gains=gains)
        return c.offset(*off, bias), off

    def _compiled_target(self, k, c: ReferenceCircle) -> tuple:
        """The compiled target's ``(constants, xi, rho)`` for the commanded circle ``c``."""
        if self._target_cst is None:
            self._target_cst = k.target_constants(c.params, self.Q, self.R)
        return self._target_cst, c.xi, c.rho

    def _offset_bounds(self, c: ReferenceCircle) -> tuple[float, float]:
        """The target's radius offset bounds: the radii it may take less ``c.rho``, within ``target_max_dr``."""
        lo, hi = self._r_bounds
        max_dr = self.settings.kf.target_max_dr
        return max(lo - c.rho, -max_dr), min(hi - c.rho, max_dr)

    def _retarget(self) -> None:
        """The filter's target as the reference, if its trim stays within the fans' limits (a bias
        the fans cannot balance is not a target: the last feasible one stays)."""
        k = self.kf._kernels
        if k is not None and self._cost_target:
            # every tick (issue 31): the bias, the gains and the offset in one compiled call, the
            # same numbers as the reference path below (tests/test_kernels.py); the retarget took
            # 44-52 us a tick in flight, 32-34 this way
            c = self.nominal
            band = self.kf.GAIN_BAND if self._joint else (1.0, 1.0)
            b0, b1, b2, gs, gp, dr, db = k.retarget_numbers(self.kf.x, *self._compiled_target(k, c), band, self._g,
                                                            self._joint, True, self._offset, *self._offset_bounds(c))
            bias, off = np.array([b0, b1, b2]), (dr, db)
            if self._joint:
                self._g = np.array([gs, gp])
        else:
            bias, off, (gs, gp) = self.kf.bias, None, self._g_now()
        f_max = self.nominal.params.f_max
        hs, hp = gs * f_max, gp * f_max  # on floats (every tick)
        if self._joint:  # the plans' force bounds: what the fans give at the estimated gains
            qp = getattr(self.inner, "qp", None)  # the RHC's QP (the LQR law has no bounds to move)
            if qp is not None:
                qp.set_fan_limits((hs, hp))
        try:
            if off is None:
                target, off = self._target(bias)
            else:  # (the compiled offset: the circle it gives, as _target makes it)
                target = self.nominal.offset(*off, bias) if (b0 or b1 or b2) else self.nominal
            fs, fp = target.trim_forces
        except InfeasibleReference:
            return
        if 0.0 <= fs <= hs and 0.0 <= fp <= hp:
            self._bias, self._offset = bias, off
            self.inner.set_reference(target)

    def _g_now(self) -> tuple[float, float]:
        """The gains the plans use from now (the joint filter's, clipped: ``model_gains``)."""
        if self._joint:
            self._g = self.kf.model_gains()
        gs, gp = self._g.tolist()
        return gs, gp

    def applied(self, t: float, forces) -> None:
        """The forces really applied from ``t`` on (zero when disarmed), for the predictions."""
        self.forces.add(t, forces)
        self._u_last = (float(forces[0]), float(forces[1]))  # what the fan watch reads the gains against

    def prepare(self, t: float) -> None:
        """Ready the tick at ``t``: the target with the bias fused so far, then the controller's
        own preparation (:meth:`RecedingHorizonController.prepare`); nothing for a controller
        that does not prepare (its target moves in :meth:`step`)."""
        if not self._ahead:
            return
        if self.kf.ready:
            self._retarget()
        self._prepared = t
        self.inner.prepare(t)

    def step(self, t: float, Z) -> ControlOutput:
        Z = np.asarray(Z, dtype=float)
        # on floats from here (the filter's glue runs every tick: numpy's per-call cost on 6 numbers
        # was ~30 us of it)
        z = Z.tolist() if Z.shape == (6,) else None
        if z is None or not (all(map(math.isfinite, z)) and math.isfinite(t)):
            return self.inner.step(t, Z)  # the controller's own fallback for a bad state
        if self._ahead and self.kf.ready and self._prepared != t:
            self._retarget()  # what prepare(t) would have done
        self._prepared = None
        lat = self.settings.kf.latency_s
        kf = self.kf
        if not kf.ready:
            kf.reset(t - lat, Z)
        elif z != self._last_meas:  # a new measurement (lists: the same values, the same one)
            if t - lat > kf.t + 1e-9:
                kf.update(t - lat, Z, self.forces)
        self._last_meas = z
        zh = (kf.propagate(t, self.forces, covariance=False)[0] if t > kf.t + 1e-12 else kf.x)[:6].tolist()
        # the estimate on the measurement's angle branch, as the controller would have got it
        for j in (1, 2):
            zh[j] += _TWO_PI * round((z[j] - zh[j]) / _TWO_PI)
        Zhat = self.estimate = np.array(zh)
        self._t_last = t
        if self._detector is not None and self._u_last is not None:
            self._watch_fans(t, Zhat)
        if not self._ahead:
            self._retarget()
        out = self.inner.step(t, Zhat)
        if self._joint:  # planned in the forces the fans give (v = g u): commanded as u = v / g
            out = out.with_forces(self._g)
        u = fan_forces(out.forces, self.nominal.params.f_max)
        self.forces.add(t, u)
        self._u_last = (float(u[0]), float(u[1]))
        return out

    def _watch_fans(self, t: float, Zhat) -> None:
        """The fans' gains that explain the disturbance now; a fault declared (again when the
        estimate settles weaker: :class:`~.damage.FanFaultDetector`) and, with ``fan_faults =
        "degrade"``, the circle degraded (:func:`~.damage.degraded_circle`) and tracked as it is:
        the disturbance is the fan's, not a push to compromise against (the cost target would
        settle 0.3 m off it)."""
        if self._joint:  # the filter's own gains and their band
            self.gains = self.kf.gains
            fault = self._detector.update(t, self.gains, 0.0, std=self.kf.gain_std,
                                          sigmas=self.settings.kf.gain_sigmas)
        else:
            self.gains, residual = fan_gain_fit(Zhat, self._u_last, self.kf.bias, self.nominal.params)
            fault = self._detector.update(t, self.gains, residual)
        if fault is None:
            return
        self.fan_fault = fault  # declared, or declared again weaker: the circle re-degraded
        if self._faults == "degrade":
            # the damaged circle is flown as it is, not compromised against: the cost target
            # would settle 0.3 m inside it (the weak fan's commanded force costs 1 / g more)
            self._cost_target = False
            self.set_reference(self.nominal)  # degraded, if the damaged fans cannot hold it
