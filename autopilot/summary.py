"""The flight summary: one schema, and the pure functions that compute its fields.

The schema is section 3 of the design notes. In a one-process flight (``rhc-sim``) every field is
computed here from one log; in a two-process flight the plant fields come from the SITL
(:func:`plant_fields`) and the tracking and controller fields from the autopilot
(:func:`tracking_fields`), and the ground station merges them (:func:`merge`).
"""

from __future__ import annotations

import math

import numpy as np

from .reference import ReferenceCircle, tracking_error
from .vehicle import VehicleParams

__all__ = [
    "SUMMARY_FIELDS",
    "PLANT_FIELDS",
    "TRACKING_FIELDS",
    "CONVERGED_TOL",
    "plant_fields",
    "tracking_fields",
    "compute_stats",
    "merge",
]

#: Every field of the summary, in print order.
SUMMARY_FIELDS = (
    "scenario", "controller", "model", "duration_s", "tick_s", "ticks",
    "r_min", "r_max", "radius_violation_m",
    "force_min_n", "force_max_n", "force_violation_n",
    "raw_saturation_s", "converged_s", "final_error", "cost",
    "compute_ms", "qp_failures", "deadline_misses", "wall_s",
)
#: Fields that only the plant (SITL) can know: it sees the true state at every integration step.
PLANT_FIELDS = ("r_min", "r_max", "radius_violation_m", "force_min_n", "force_max_n", "force_violation_n")
#: Fields the controller (autopilot) computes from what it sees at the ticks.
TRACKING_FIELDS = ("raw_saturation_s", "converged_s", "final_error", "cost", "compute_ms", "qp_failures", "deadline_misses")

#: ``converged_s`` is the earliest time from which ``|e|`` stays below this, to the end.
CONVERGED_TOL = 0.1
#: Tolerance on "outside [0, f_max]" for raw commands: QP solutions meet bounds to ~1e-6 N.
_SATURATION_TOL = 1e-6


def plant_fields(X_steps, forces_applied, p: VehicleParams) -> dict:
    """Plant fields from the true Cartesian states at every integration step.

    Parameters
    ----------
    X_steps : array, shape (n, 6)
        True Cartesian state at every integration step of the flight (initial state included).
    forces_applied : array, shape (k, 2)
        Fan forces really applied, one row per tick.
    """
    X_steps = np.asarray(X_steps, dtype=float)
    r = np.hypot(X_steps[:, 0], X_steps[:, 1])
    F = np.asarray(forces_applied, dtype=float).reshape(-1, 2)
    viol_r = np.maximum(0.0, np.maximum(p.r_min - r, r - p.r_max))
    viol_f = np.maximum(0.0, np.maximum(-F, F - p.f_max))
    return {
        "r_min": float(r.min()),
        "r_max": float(r.max()),
        "radius_violation_m": float(viol_r.max()),
        "force_min_n": float(F.min()) if F.size else 0.0,
        "force_max_n": float(F.max()) if F.size else 0.0,
        "force_violation_n": float(viol_f.max()) if F.size else 0.0,
    }


def compute_stats(compute_s) -> dict:
    """``{"p50", "p99", "max"}`` of per-tick controller times, in ms."""
    c = np.asarray(compute_s, dtype=float) * 1e3
    if c.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    return {"p50": float(np.percentile(c, 50)), "p99": float(np.percentile(c, 99)), "max": float(c.max())}


def tracking_fields(
    t_ticks,
    Z_ticks,
    forces_raw,
    circle: ReferenceCircle | list,
    Q,
    R,
    tick_s: float,
    compute_s,
    qp_failures: int = 0,
    deadline_misses: int = 0,
) -> dict:
    """Tracking and controller fields from what the controller saw and sent at each tick.

    Parameters
    ----------
    t_ticks : array, shape (k,)
        Tick times, s.
    Z_ticks : array, shape (k, 6)
        Polar state at each tick.
    forces_raw : array, shape (k, 2)
        The controller's own command at each tick, before the fans clip it.
    circle : ReferenceCircle or list of them
        The reference in force at each tick (one per tick when it changed mid-flight).
    Q, R : arrays
        Weights of the cost integral.

    Notes
    -----
    ``e = Z - Z_r`` with angle parts wrapped; ``cost = sum_k (e_k'Q e_k + u_k'R u_k) tick``
    (a left Riemann sum of the integral at the ticks, ``u_k`` the clipped force minus trim),
    ``converged_s`` the earliest tick time with ``|e| < 0.1`` from there to the end.
    """
    t = np.asarray(t_ticks, dtype=float)
    Z = np.asarray(Z_ticks, dtype=float).reshape(-1, 6)
    U = np.asarray(forces_raw, dtype=float).reshape(-1, 2)
    circles = circle if isinstance(circle, list) else [circle] * len(t)
    E = np.empty_like(Z)
    trims = np.empty_like(U)
    for k, c in enumerate(circles):  # one entry per tick; circles change rarely
        E[k] = tracking_error(Z[k], c, t[k])
        trims[k] = c.trim_forces
    p = circles[0].params if circles else None
    err = np.linalg.norm(E, axis=1)
    Uc = np.clip(np.nan_to_num(U, nan=0.0), 0.0, p.f_max) if p else U
    Ue = Uc - trims
    Q = np.asarray(Q, dtype=float)
    R = np.asarray(R, dtype=float)
    cost = float(np.sum(np.einsum("ki,ij,kj->k", E, Q, E) + np.einsum("ki,ij,kj->k", Ue, R, Ue)) * tick_s)
    outside = np.any((U < -_SATURATION_TOL) | (U > p.f_max + _SATURATION_TOL) | ~np.isfinite(U), axis=1)
    above = np.nonzero(err >= CONVERGED_TOL)[0]
    if err.size == 0:
        converged = None
    elif above.size == 0:
        converged = float(t[0])
    elif above[-1] == err.size - 1:
        converged = None
    else:
        converged = float(t[above[-1] + 1])
    return {
        "raw_saturation_s": float(np.count_nonzero(outside) * tick_s),
        "converged_s": converged,
        "final_error": float(err[-1]) if err.size else math.nan,
        "cost": cost,
        "compute_ms": compute_stats(compute_s),
        "qp_failures": int(qp_failures),
        "deadline_misses": int(deadline_misses),
    }


def merge(*parts: dict) -> dict:
    """Merge summary parts into one dict in :data:`SUMMARY_FIELDS` order (later parts win)."""
    out: dict = {}
    for part in parts:
        out.update(part)
    ordered = {k: out[k] for k in SUMMARY_FIELDS if k in out}
    ordered.update({k: v for k, v in out.items() if k not in ordered})
    return ordered
