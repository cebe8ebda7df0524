r"""Keep-out discs and the inclusion circle on the floor: their geometry and the one feasibility rule.

Pure (numpy). A keep-out is a disc ``(x, y, radius)`` in the floor frame (m) the vehicle must stay
out of; the inclusion circle ``(x, y, radius)`` one it must stay inside (a smaller safe area
than the wall's ``r_max``). The controller keeps them at every plan node
(:mod:`rhcflight.autopilot.rhc_qp`, linearized about the plan as the floor is), the SITL and the
summary record the clearance to each (:class:`rhcflight.common.summary.PlantStats`), and every
entry point checks a circle against them here (:func:`check_circle_against_fences`).

Notes
-----
The clearance of a point ``p`` to a keep-out ``(c, R)`` is ``|p - c| - R``; to the inclusion
circle ``R - |p - c|`` (both > 0 outside the region to avoid). The reference circle of radius
``rho`` about the origin comes closest to a disc centred at distance ``|c|`` from it at
``| rho - |c| |``: it crosses the keep-out when that is below ``R`` and leaves the inclusion
circle when ``rho + |c| > R``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MAX_FENCES", "FENCE_MARGIN_M", "check_fences", "check_circle_against_fences", "check_start_outside",
           "clearances", "fence_excess", "feasible_radii"]

#: Keep-outs a flight may carry (each adds a row per plan node to the QP).
MAX_FENCES = 8
#: The least clearance a commanded circle must keep from every keep-out and the inclusion
#: circle's edge, m (the vehicle settles on the circle; a plan is checked at its nodes only).
FENCE_MARGIN_M = 0.05


def check_fences(keepouts, inclusion) -> None:
    """ValueError naming the disc and the rule unless each is ``(x, y, radius)`` with a positive
    finite radius, and there are at most :data:`MAX_FENCES` keep-outs."""
    if len(keepouts) > MAX_FENCES:
        raise ValueError(f"{len(keepouts)} keep-outs: at most {MAX_FENCES} (each adds a row per plan node)")
    named = [(f"keepout {i} {tuple(k)!r}", k) for i, k in enumerate(keepouts)]
    if inclusion is not None:
        named.append((f"inclusion {tuple(inclusion)!r}", inclusion))
    for name, (x, y, r) in named:
        if not all(map(math.isfinite, (x, y, r))):
            raise ValueError(f"{name}: x, y and radius must be finite")
        if r <= 0.0:
            raise ValueError(f"{name}: radius={r:g} m must be > 0")


def clearances(x, y, keepouts, inclusion=None) -> np.ndarray:
    """Clearance of the points ``(x, y)`` to each keep-out, then the inclusion circle's edge, m:
    shape ``(..., K [+ 1])`` (< 0 inside a keep-out or outside the inclusion circle)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    out = [np.hypot(x - cx, y - cy) - r for cx, cy, r in keepouts]
    if inclusion is not None:
        cx, cy, r = inclusion
        out.append(r - np.hypot(x - cx, y - cy))
    return np.stack(out, axis=-1) if out else np.zeros(x.shape + (0,))


def fence_excess(r, beta, keepouts, inclusion, margin: float) -> np.ndarray:
    """How far the polar points ``(r, beta)`` lie inside a keep-out (or outside the inclusion
    circle) grown by ``margin``, m: the worst of them per point, 0 when clear."""
    r = np.asarray(r, dtype=float)
    if not keepouts and inclusion is None:
        return np.zeros(r.shape)
    c = clearances(r * np.cos(beta), r * np.sin(beta), keepouts, inclusion)
    return np.maximum(0.0, (margin - c).max(axis=-1))


def check_circle_against_fences(rho: float, keepouts, inclusion, margin: float = FENCE_MARGIN_M) -> None:
    """InfeasibleReference-style ValueError naming the fence unless the circle of radius ``rho``
    about the origin keeps ``margin`` from every keep-out and inside the inclusion circle."""
    from .reference import InfeasibleReference

    for i, (cx, cy, r) in enumerate(keepouts):
        gap = abs(rho - math.hypot(cx, cy)) - r
        if gap < margin:
            how = f"passes {gap:.3g} m from its edge" if gap >= 0.0 else f"runs {-gap:.3g} m into it"
            raise InfeasibleReference(
                f"rho={rho:g} m: the circle {how} (keepout {i}: x={cx:g}, y={cy:g}, radius={r:g} m); it must keep "
                f"at least {margin:g} m from every keep-out")
    if inclusion is not None:
        cx, cy, r = inclusion
        gap = r - (rho + math.hypot(cx, cy))
        if gap < margin:
            raise InfeasibleReference(
                f"rho={rho:g} m: the circle reaches {rho + math.hypot(cx, cy):.3g} m from the centre of the inclusion "
                f"circle (x={cx:g}, y={cy:g}, radius={r:g} m); it must stay {margin:g} m inside it")


def feasible_radii(rho: float, keepouts, inclusion, lo: float, hi: float,
                   margin: float = FENCE_MARGIN_M) -> tuple[float, float]:
    """The radii in ``[lo, hi]`` a circle about the origin may have on the side of every keep-out
    that the circle of radius ``rho`` is on, and inside the inclusion circle: the rule of
    :func:`check_circle_against_fences` as an interval (empty: ``lo``, ``lo``)."""
    for cx, cy, r in keepouts:
        c = math.hypot(cx, cy)
        if rho < c:
            hi = min(hi, c - r - margin)
        else:
            lo = max(lo, c + r + margin)
    if inclusion is not None:
        cx, cy, r = inclusion
        hi = min(hi, r - math.hypot(cx, cy) - margin)
    return lo, max(lo, hi)


def check_start_outside(x: float, y: float, keepouts, inclusion) -> None:
    """ValueError naming the fence when the point ``(x, y)`` (the vehicle) is inside a keep-out or
    outside the inclusion circle."""
    c = clearances(x, y, keepouts, inclusion)
    for i, (cx, cy, r) in enumerate(keepouts):
        if c[i] < 0.0:
            raise ValueError(f"the vehicle at ({x:.3g}, {y:.3g}) m is inside keepout {i} (x={cx:g}, y={cy:g}, "
                             f"radius={r:g} m)")
    if inclusion is not None and c[-1] < 0.0:
        raise ValueError(f"the vehicle at ({x:.3g}, {y:.3g}) m is outside the inclusion circle {tuple(inclusion)!r}")
