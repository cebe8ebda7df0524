"""The flight summary: one schema, and the pure functions that compute its fields.

The schema is section 3 of the design notes. In a one-process flight (``rhc-sim``) every field is
computed here from one log; in a two-process flight the plant fields come from the SITL
(:func:`plant_fields`) and the tracking and controller fields from the autopilot
(:func:`tracking_fields`), and the ground station merges them (:func:`merge`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .fences import clearances

from .reference import ReferenceCircle
from .vehicle import VehicleParams, fan_forces, wrap_angle

__all__ = [
    "SUMMARY_FIELDS",
    "PLANT_FIELDS",
    "TRACKING_FIELDS",
    "CONVERGED_TOL",
    "QuantileSketch",
    "PlantStats",
    "TrackingStats",
    "plant_fields",
    "tracking_errors",
    "tracking_fields",
    "summary_head",
    "realism_fields",
    "merge",
]

#: Every field of the summary, in print order.
SUMMARY_FIELDS = (
    "scenario", "controller", "model", "estimator", "duration_s", "tick_s", "ticks",
    "r_min", "r_max", "radius_violation_m",
    "force_min_n", "force_max_n", "force_violation_n", "fence_clearance_m", "fence_violation_m",
    "raw_saturation_s", "converged_s", "final_error", "cost",
    "target_converged_s", "target_final_error", "target_cost",
    "compute_ms", "qp_failures", "deadline_misses", "wall_s",
)
#: Fields that only the plant (SITL) can know: it sees the true state at every integration step.
PLANT_FIELDS = ("r_min", "r_max", "radius_violation_m", "force_min_n", "force_max_n", "force_violation_n",
                "fence_clearance_m", "fence_violation_m")
#: Fields the controller (autopilot) computes from what it sees at the ticks.
TRACKING_FIELDS = ("raw_saturation_s", "converged_s", "final_error", "cost", "compute_ms", "qp_failures", "deadline_misses")

#: ``converged_s`` is the earliest time from which ``|e|`` stays below this, to the end.
CONVERGED_TOL = 0.1
#: Tolerance on "outside [0, f_max]" for raw commands: QP solutions meet bounds to ~1e-6 N.
_SATURATION_TOL = 1e-6


class QuantileSketch:
    """Percentiles of a stream in bounded memory: a log-spaced histogram, exact min, max and count.

    Bins of 1/100 of a decade from ``lo`` to ``hi`` (values outside are kept in the end bins):
    a percentile is the geometric middle of its bin, within 1.2% of the exact order statistic.
    """

    BINS_PER_DECADE = 100

    def __init__(self, lo: float = 1e-7, hi: float = 1e3):
        self._lo = math.log10(lo)
        self._n_bins = int(round((math.log10(hi) - self._lo) * self.BINS_PER_DECADE))
        self._counts = np.zeros(self._n_bins, dtype=np.int64)
        self.count = 0
        self.min = math.inf
        self.max = -math.inf

    def add(self, values) -> None:
        if isinstance(values, float):  # one value (a round trip, a jitter): no arrays, ~1 us not 19
            if math.isfinite(values):
                i = math.floor((math.log10(max(values, 1e-300)) - self._lo) * self.BINS_PER_DECADE)
                self._counts[min(max(i, 0), self._n_bins - 1)] += 1
                self.count += 1
                self.min, self.max = min(self.min, values), max(self.max, values)
            return
        v = np.asarray(values, dtype=float).ravel()
        v = v[np.isfinite(v)]
        if v.size == 0:
            return
        idx = np.floor((np.log10(np.maximum(v, 1e-300)) - self._lo) * self.BINS_PER_DECADE).astype(np.int64)
        np.add.at(self._counts, np.clip(idx, 0, self._n_bins - 1), 1)
        self.count += v.size
        self.min = min(self.min, float(v.min()))
        self.max = max(self.max, float(v.max()))

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0..100), clamped to the exact [min, max]; NaN when empty."""
        if self.count == 0:
            return math.nan
        rank = max(1, math.ceil(q / 100.0 * self.count))
        i = int(np.searchsorted(np.cumsum(self._counts), rank))
        mid = 10.0 ** (self._lo + (i + 0.5) / self.BINS_PER_DECADE)
        return float(min(max(mid, self.min), self.max))

    def stats_ms(self) -> dict:
        """``{"p50", "p99", "max"}`` in ms of values in s (zeros when empty)."""
        if self.count == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0}
        return {"p50": self.percentile(50) * 1e3, "p99": self.percentile(99) * 1e3, "max": self.max * 1e3}


class PlantStats:
    """The plant fields of the summary, accumulated over a flight in constant memory.

    Feed it the true Cartesian states of every integration step and the forces really applied
    (any number of rows at a time); :meth:`fields` gives :data:`PLANT_FIELDS`.
    """

    def __init__(self, p: VehicleParams, keepouts=(), inclusion=None):
        self.p = p
        self.keepouts, self.inclusion = tuple(keepouts), inclusion
        # the least clearance to each keep-out, then to the inclusion circle's edge (common/fences.py)
        self.clear = np.full(len(self.keepouts) + (inclusion is not None), math.inf)
        self.r_min, self.r_max, self.viol_r = math.inf, -math.inf, 0.0
        self.f_min, self.f_max, self.viol_f = math.inf, -math.inf, 0.0
        self.n_forces = 0

    def add_states(self, X_steps) -> None:
        X = np.asarray(X_steps, dtype=float).reshape(-1, 6)
        if X.shape[0] == 0:
            return
        r = np.hypot(X[:, 0], X[:, 1])
        self.r_min, self.r_max = min(self.r_min, float(r.min())), max(self.r_max, float(r.max()))
        self.viol_r = max(self.viol_r, float(np.maximum(self.p.r_min - r, r - self.p.r_max).max()))
        if len(self.clear):
            c = clearances(X[:, 0], X[:, 1], self.keepouts, self.inclusion).min(axis=0)
            np.minimum(self.clear, c, out=self.clear)

    def add_forces(self, forces_applied) -> None:
        F = np.asarray(forces_applied, dtype=float).reshape(-1, 2)
        if F.shape[0] == 0:
            return
        self.f_min, self.f_max = min(self.f_min, float(F.min())), max(self.f_max, float(F.max()))
        self.viol_f = max(self.viol_f, float(np.maximum(-F, F - self.p.f_max).max()))
        self.n_forces += F.shape[0]

    def fields(self) -> dict:
        some = self.n_forces > 0
        return {
            "r_min": self.r_min,
            "r_max": self.r_max,
            "radius_violation_m": max(0.0, self.viol_r),
            "force_min_n": self.f_min if some else 0.0,
            "force_max_n": self.f_max if some else 0.0,
            "force_violation_n": max(0.0, self.viol_f) if some else 0.0,
            "fence_clearance_m": [float(c) for c in self.clear],
            "fence_violation_m": max(0.0, -float(self.clear.min())) if len(self.clear) else 0.0,
        }


class TrackingStats:
    """The tracking and controller fields, accumulated tick by tick in constant memory.

    Parameters
    ----------
    Q, R : arrays
        Weights of the cost integral (:meth:`set_weights` changes them from the next tick on).
    tick_s : float
    f_max : float
        The fans' limit (the cost counts the force the fans can give; saturation is measured
        against it).

    Notes
    -----
    ``e = Z - Z_r`` with angle parts wrapped; ``cost = sum_k (e_k'Q e_k + u_k'R u_k) tick`` (a
    left Riemann sum of the integral at the ticks, ``u_k`` the clipped force minus trim);
    ``converged_s`` the earliest tick time with ``|e| < 0.1`` from there to the end; the
    compute percentiles from a :class:`QuantileSketch`.
    """

    #: Ticks :meth:`add_tick` buffers before it accumulates them in one vectorized chunk. Small:
    #: the chunk's arithmetic runs inside the tick that fills it, and with the estimator every
    #: tick has a circle of its own (one error and trim each): 512 ticks took 11 ms, a missed
    #: deadline every 5.12 s at 100 Hz; 32 take 0.8 ms.
    CHUNK = 32

    def __init__(self, Q, R, tick_s: float, f_max: float):
        self.Q, self.R = np.asarray(Q, dtype=float), np.asarray(R, dtype=float)
        self.tick_s, self.f_max = tick_s, f_max
        self._ticks = 0
        self.cost = 0.0
        self.saturated = 0
        self._final_error = math.nan
        self._from: float | None = None  # time since which |e| < tol (None: not below it now)
        self.compute = QuantileSketch()
        self.qp_failures = 0
        # add_tick's bounded buffer: one tuple a tick on the control loop's path (four element
        # writes into arrays took ~4 us of it in flight), the arrays and arithmetic once per chunk
        self._buf: list = []

    def set_weights(self, Q, R) -> None:
        """New cost weights from the next tick on (the ticks buffered so far keep the old ones)."""
        self._flush()
        self.Q, self.R = np.asarray(Q, dtype=float), np.asarray(R, dtype=float)

    def add_tick(self, t: float, Z, forces_raw, circle: ReferenceCircle, compute_s: float,
                 qp_failed: bool = False) -> None:
        """One tick: polar state ``Z`` at ``t`` against ``circle``, the raw command, compute (s)."""
        buf = self._buf
        buf.append((t, Z, forces_raw, circle, compute_s))  # (Z and forces: the tick's own, never changed)
        self.qp_failures += int(qp_failed)
        if len(buf) == self.CHUNK:
            self._flush()

    def _flush(self) -> None:
        if self._buf:
            t, Z, U, circles, c = zip(*self._buf)
            self._buf = []
            t = np.array(t, dtype=float)
            E, trims = tracking_errors(np.array(Z, dtype=float), circles, t)
            self.add(t, E, np.array(U, dtype=float), trims, np.array(c, dtype=float))

    @property
    def ticks(self) -> int:
        return self._ticks + len(self._buf)

    def add(self, t, E, forces_raw, trims, compute_s, qp_failures: int = 0) -> None:
        """Ticks at times ``t`` with wrapped errors ``E``, raw commands and trims (N), compute (s)."""
        t = np.asarray(t, dtype=float).ravel()
        if t.size == 0:
            return
        E = np.asarray(E, dtype=float).reshape(-1, 6)
        U = np.asarray(forces_raw, dtype=float).reshape(-1, 2)
        Ue = fan_forces(U, self.f_max) - np.asarray(trims, dtype=float).reshape(-1, 2)
        err = np.linalg.norm(E, axis=1)
        self.cost += float(np.sum(np.einsum("ki,ij,kj->k", E, self.Q, E) + np.einsum("ki,ij,kj->k", Ue, self.R, Ue))
                           * self.tick_s)
        outside = np.any((U < -_SATURATION_TOL) | (U > self.f_max + _SATURATION_TOL) | ~np.isfinite(U), axis=1)
        self.saturated += int(np.count_nonzero(outside))
        above = np.nonzero(err >= CONVERGED_TOL)[0]
        if above.size:
            j = int(above[-1])
            self._from = float(t[j + 1]) if j + 1 < t.size else None
        elif self._from is None:
            self._from = float(t[0])
        self._final_error = float(err[-1])
        self._ticks += t.size
        self.compute.add(compute_s)
        self.qp_failures += int(qp_failures)

    def fields(self, deadline_misses: int = 0) -> dict:
        self._flush()
        return {
            "raw_saturation_s": float(self.saturated * self.tick_s),
            "converged_s": self._from,
            "final_error": self._final_error,
            "cost": self.cost,
            "compute_ms": self.compute.stats_ms(),
            "qp_failures": self.qp_failures,
            "deadline_misses": int(deadline_misses),
        }


def plant_fields(X_steps, forces_applied, p: VehicleParams, keepouts=(), inclusion=None) -> dict:
    """Plant fields of a whole flight at once (:class:`PlantStats` fed in one chunk).

    Parameters
    ----------
    X_steps : array, shape (n, 6)
        True Cartesian state at every integration step of the flight (initial state included).
    forces_applied : array, shape (k, 2)
        Fan forces really applied, one row per tick.
    """
    stats = PlantStats(p, keepouts, inclusion)
    stats.add_states(X_steps)
    stats.add_forces(forces_applied)
    return stats.fields()


def tracking_errors(Z_ticks, circles: list, t_ticks) -> tuple[np.ndarray, np.ndarray]:
    """``(E, trims)``: wrapped errors and trim forces at each tick (one circle per tick).

    Each tick's reference is its circle's :meth:`~ReferenceCircle.state` at its time, taken for
    all ticks in one vector operation from the circles' constants (the estimator's target is a
    circle of its own every tick: one :func:`tracking_error` a tick took ~10 us in flight); the
    same numbers as :func:`tracking_error` (the same operations, Python's ``%`` being numpy's)."""
    Z = np.asarray(Z_ticks, dtype=float).reshape(-1, 6)
    t = np.asarray(t_ticks, dtype=float).reshape(-1)
    if len(circles) != len(Z) or len(t) != len(Z):
        raise ValueError(f"tracking_errors takes one circle and one time per tick: {len(Z)} states, "
                         f"{len(circles)} circles, {len(t)} times")
    rows, last = [], None
    for c in circles:
        if c is not last:  # (a run of ticks on one circle: its constants once)
            row, last = (c.rho, c.xi, c.beta0, c.theta0, *c.trim_forces), c
        rows.append(row)
    cst = np.array(rows, dtype=float).reshape(-1, 6)  # (one array of the rows: a row write each took ~1 us)
    b = cst[:, 1] * t  # state(t): [rho, xi t + beta0, xi t + theta0, 0, xi, xi]
    E = Z.copy()
    E[:, 0] -= cst[:, 0]
    E[:, 1] -= b + cst[:, 2]
    E[:, 2] -= b + cst[:, 3]
    E[:, 4] -= cst[:, 1]
    E[:, 5] -= cst[:, 1]
    E[:, 1] = wrap_angle(E[:, 1])
    E[:, 2] = wrap_angle(E[:, 2])
    return E, cst[:, 4:6].copy()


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
    """Tracking and controller fields of a whole flight at once (:class:`TrackingStats`, one chunk).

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
    """
    t = np.asarray(t_ticks, dtype=float)
    circles = circle if isinstance(circle, list) else [circle] * len(t)
    f_max = circles[0].params.f_max if circles else math.inf
    stats = TrackingStats(Q, R, tick_s, f_max)
    E, trims = tracking_errors(Z_ticks, circles, t)
    stats.add(t, E, forces_raw, trims, compute_s, qp_failures)
    return stats.fields(deadline_misses)


def summary_head(scenario, settings, ticks: int, *, controller: bool = True) -> dict:
    """The summary's head fields (scenario, controller, model, duration, tick, ticks).

    ``controller=False`` for the SITL's part, which knows the plant and the tick, not the controller.
    """
    head = {"scenario": scenario.name}
    if controller:
        head["controller"] = settings.controller
        head["model"] = settings.model if settings.controller == "rhc" else None
        head["estimator"] = settings.estimator
    head.update(duration_s=scenario.duration_s, tick_s=settings.tick_s, ticks=int(ticks))
    return head


def realism_fields(spec) -> dict:
    """The summary's record of a mismatched plant (``plant``) and a real sensor (``sensor``):
    nothing when both are ideal."""
    out = {}
    if spec.plant.mismatched:
        out["plant"] = dataclasses.asdict(spec.plant)
    if not spec.sensor.ideal:
        out["sensor"] = dataclasses.asdict(spec.sensor)
    return out


def merge(*parts: dict) -> dict:
    """Merge summary parts into one dict in :data:`SUMMARY_FIELDS` order (later parts win)."""
    out: dict = {}
    for part in parts:
        out.update(part)
    ordered = {k: out[k] for k in SUMMARY_FIELDS if k in out}
    ordered.update({k: v for k, v in out.items() if k not in ordered})
    return ordered
