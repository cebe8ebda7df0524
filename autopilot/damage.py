"""A weakened fan: its gain estimated from the filter's disturbance, the fault declared, the circle
degraded to one the damaged vehicle can hold (issue 27, part). Pure.

The filter (:class:`~rhcflight.autopilot.estimator.DisturbanceKF`) estimates an additive
disturbance ``d`` (polar accelerations). A fan whose true force is ``g`` times the commanded
``u`` adds ``B_i u_i (g_i - 1)`` to the accelerations, ``B_i`` the fan's column of eq. 17's
input matrix (each fan pushes along the heading and turns the vehicle its own way: the two
columns differ in the heading row's sign). :func:`fan_gain_fit` explains ``d`` by the two gains
in least squares (two unknowns, three equations) and says how much is left unexplained.

Notes
-----
This is a two-stage estimator, not a joint filter: the gains are read off the filter's
disturbance at each tick, so they inherit its dynamics (about a second to settle after a step)
and its prior (the bias's random walk). A disturbance that is not a fan (a push on the floor, a
heavier vehicle) leaves a residual or moves both gains alike; :class:`FanFaultDetector` declares
a fault only for one fan clearly weaker than the other with little left unexplained.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rhcflight.common.reference import DEFAULT_TRIM_MARGIN, InfeasibleReference, ReferenceCircle, check_reference
from rhcflight.common.vehicle import VehicleParams

__all__ = ["fan_gain_fit", "FanFault", "FanFaultDetector", "degraded_circle", "fault_fields", "fault_text",
           "WORSE_BY", "WEAK_GAIN", "GAIN_SPLIT",
           "RESIDUAL_MAX", "HOLD_S"]

#: A fan is weak below this gain ...
WEAK_GAIN = 0.75
#: ... when the other one is this much stronger (a heavier vehicle lowers both alike) ...
GAIN_SPLIT = 0.2
#: ... the fit leaves at most this fraction of the disturbance unexplained ...
RESIDUAL_MAX = 0.25
#: ... and all this holds this long, simulated s.
HOLD_S = 0.5
#: After the fault, a weak gain estimated this much lower (held for HOLD_S) degrades the circle
#: again: read while the weak fan saturates, the first estimate is high (0.66 for a true 0.6, 0.61
#: for 0.5) and its circle still out of the fan's reach; on the slower circle it settles (0.59, 0.50).
WORSE_BY = 0.03


def fan_gain_fit(Z, forces, disturbance, p: VehicleParams) -> tuple[tuple[float, float], float]:
    """``((g_s, g_p), residual)``: the fans' gains that explain the disturbance ``d`` (polar
    accelerations) at the state ``Z`` with the applied ``forces`` (N), and the fraction of ``|d|``
    they leave unexplained (0 when ``d`` is zero).

    Notes
    -----
    With ``c, s = cos, sin(theta - beta)`` the fans' columns of eq. 17 are
    ``b_s = (c / m, s / (m r), r_J / J)`` and ``b_p = (c / m, s / (m r), -r_J / J)``; the fit is
    ``min |d - b_s u_s dg_s - b_p u_p dg_p|``, ``g = 1 + dg`` (the 2 x 2 normal equations).
    """
    r, beta, theta = float(Z[0]), float(Z[1]), float(Z[2])
    c, s = math.cos(theta - beta), math.sin(theta - beta)
    us, up = float(forces[0]), float(forces[1])
    col = (c / p.m, s / (p.m * max(r, 0.1)), p.r_J / p.J)
    a = (col[0] * us, col[1] * us, col[2] * us)
    b = (col[0] * up, col[1] * up, -col[2] * up)
    d = [float(v) for v in disturbance]
    norm_d = math.sqrt(sum(v * v for v in d))
    if norm_d == 0.0:
        return (1.0, 1.0), 0.0
    aa, bb, ab = sum(x * x for x in a), sum(x * x for x in b), sum(x * y for x, y in zip(a, b))
    ad, bd = sum(x * y for x, y in zip(a, d)), sum(x * y for x, y in zip(b, d))
    det = aa * bb - ab * ab
    if det <= 1e-12 * max(aa * bb, 1e-300):
        return (1.0, 1.0), 1.0  # a fan idle: nothing to read its gain from
    ds, dp = (bb * ad - ab * bd) / det, (aa * bd - ab * ad) / det
    res = math.sqrt(sum((di - ai * ds - bi * dp) ** 2 for di, ai, bi in zip(d, a, b)))
    return (1.0 + ds, 1.0 + dp), res / norm_d


@dataclass(frozen=True)
class FanFault:
    """A fan fault: weak since ``t_s`` (the start of the hold), first declared at ``declared_s``;
    ``gains`` the latest estimate declared (at ``updated_s``: a weaker one declares it again)."""

    t_s: float
    declared_s: float
    gains: tuple[float, float]
    updated_s: float = 0.0

    @property
    def side(self) -> str:
        return "starboard" if self.gains[0] < self.gains[1] else "port"

    def describe(self) -> str:
        gs, gp = self.gains
        return f"{self.side} fan at {min(gs, gp):.2f} of its gain (starboard {gs:.2f}, port {gp:.2f})"


class FanFaultDetector:
    """Declares a fan fault once: one fan below :data:`WEAK_GAIN`, the other at least
    :data:`GAIN_SPLIT` above it, the fit's residual below :data:`RESIDUAL_MAX`, all for
    :data:`HOLD_S`; :meth:`update` returns the :class:`FanFault` on the tick it is declared."""

    def __init__(self):
        self.fault: FanFault | None = None
        self._since: float | None = None

    def update(self, t: float, gains: tuple[float, float], residual: float, std=None,
               sigmas: float = 3.0) -> FanFault | None:
        """The fault when it is declared, and again (its gains lower) when the weak fan's estimate
        has fallen by :data:`WORSE_BY` more, held for :data:`HOLD_S`; else None. With the gains'
        standard deviations ``std`` (the joint filter's), the weak gain must also have left its
        band: ``1 - g > sigmas std``."""
        lo, hi = min(gains), max(gains)
        weak = int(gains[1] < gains[0])
        banded = std is None or 1.0 - lo > sigmas * float(std[weak])
        if self.fault is not None:
            worse = lo < min(self.fault.gains) - WORSE_BY and residual < RESIDUAL_MAX
        else:
            worse = lo < WEAK_GAIN and hi - lo > GAIN_SPLIT and residual < RESIDUAL_MAX and banded
        if worse:
            self._since = t if self._since is None else self._since
            if t - self._since >= HOLD_S - 1e-9:
                first = self.fault
                g = (float(gains[0]), float(gains[1]))
                self.fault = (FanFault(self._since, t, g, t) if first is None
                              else FanFault(first.t_s, first.declared_s, g, t))
                self._since = None
                return self.fault
        else:
            self._since = None
        return None


def degraded_circle(circle: ReferenceCircle, gains, t: float, margin: float = DEFAULT_TRIM_MARGIN,
                    step: float = 0.01) -> ReferenceCircle | None:
    """The circle a vehicle with fan ``gains`` flies instead of ``circle`` from ``t``: the same
    radius and direction at the largest rate ``|xi'| <= |xi|`` (in steps of ``step`` of it) whose
    trim, commanded through the damaged fans (``trim / g``, each gain at most 1), is within the
    trim margin of the fans' range; None when ``circle`` itself is (nothing to degrade) or when no
    rate is.

    The rule: keep the radius (the floor and the fences were checked for it) and slow down, since
    the trim forces fall with the rate; the reference point keeps its phase at ``t``."""
    g = [max(min(float(v), 1.0), 1e-3) for v in gains]  # a fan stronger than the model: not counted on

    def fits(c: ReferenceCircle) -> bool:
        f_max, (fs, fp) = c.params.f_max, c.trim_forces
        cmd = (fs / g[0], fp / g[1])
        return all(margin * f_max <= u <= (1.0 - margin) * f_max for u in cmd)

    if fits(circle):
        return None
    for k in range(int(round(1.0 / step)) - 1, 0, -1):
        c = circle.retarget(circle.rho, circle.xi * k * step, t)
        if fits(c):
            try:
                return check_reference(c)
            except InfeasibleReference:
                continue
    return None


def fault_fields(ctrl) -> dict:
    """The summary's ``fan_fault`` of a controller that watches its fans (empty: none declared):
    when it was declared, the gains estimated then, and the circle flown instead, if any."""
    fault = getattr(ctrl, "fan_fault", None)
    if fault is None:
        return {}
    deg = getattr(ctrl, "degraded", None)
    return {"fan_fault": {"weak_since_s": fault.t_s, "declared_s": fault.declared_s, "gains": list(fault.gains),
                          "updated_s": fault.updated_s, "side": fault.side,
                          "degraded": None if deg is None else {"rho": deg.rho, "xi": deg.xi}}}


def fault_text(fault: FanFault, deg: ReferenceCircle | None) -> str:
    """The operator's line (STATUSTEXT) for a declared fault."""
    then = (f": circle degraded to rho={deg.rho:g} m xi={deg.xi:.3f} rad/s (its trim within the damaged fans' reach)"
            if deg is not None else ": the circle is within the damaged fans' reach")
    return f"fan fault: {fault.describe()} since t={fault.t_s:.2f} s{then}"
