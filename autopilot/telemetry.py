"""The telemetry sample the autopilot publishes every tick (``rhc/<id>/telemetry``): one schema.

JSON object, units in the names, frames as on the MAVLink link (the paper's x, y, theta):

=================  ======================================================================
``t_s``            simulated time of the state, s
``X``              Cartesian state (x m, y m, theta rad, xdot m/s, ydot m/s, thetadot rad/s)
``Z``              polar state (r m, beta rad, theta rad, rdot m/s, betadot rad/s, thetadot rad/s)
``Z_ref``          reference polar state at ``t_s``
``X_ref``          reference Cartesian state at ``t_s``
``forces_n``       fan forces commanded this tick (Fs, Fp), N (zero when disarmed)
``trim_n``         trim forces of the reference (F_sr, F_pr), N
``circle``         the reference: rho m, xi rad/s, beta0 rad
``compute_ms``     controller time, state in to command out, ms
``mode``           ``rhc`` | ``lqr`` | ``fallback_plan`` | ``fallback_lqr`` | ``open_loop``
``qp_status``      OSQP's status (RHC) or null
``slack_m``        largest floor slack of the plan, m
``plan_xy``        predicted path, [[x, y], ...] (RHC) or []
``armed``          bool
``controller``     ``rhc`` | ``lqr``;  ``model``: ``ltv`` | ``lti``
``link``           the sim link's counters: received, sent, malformed, stale, duplicate,
                   invalid, foreign, unsigned (what was dropped, and why)
``X_est``          the estimator's Cartesian state, the one the controller flew (= ``X``
                   without an estimator)
``disturbance_n``  the estimated disturbance as the force and torque that cause it:
                   radial N, tangential N, N m (zeros without an estimator)
``seq``            the sample's number since the autopilot started (1, 2, ...): a gap in it is
                   samples lost on the way (the recorder counts them); 0 from a test
=================  ======================================================================

``Z_ref``, ``X_ref`` and ``trim_n`` are the target the controller tracks: with the estimator, the
commanded circle with the estimated disturbance balanced (its heading offset and trim move).
"""

from __future__ import annotations

import functools

import numpy as np
# orjson encodes the sample every tick: 4 us where json.dumps took 42 (timeit; its 31 plan
# points are most of it); the same JSON text up to the spelling of exponents
import orjson

from rhcflight.common.reference import ReferenceCircle
from rhcflight.common.vehicle import VehicleParams, polar_to_cartesian

__all__ = ["TELEMETRY_FIELDS", "telemetry_sample", "bias_forces", "encode", "decode"]

TELEMETRY_FIELDS = ("t_s", "X", "Z", "Z_ref", "X_ref", "forces_n", "trim_n", "circle", "compute_ms", "mode",
                    "qp_status", "slack_m", "plan_xy", "armed", "controller", "model", "link", "X_est",
                    "disturbance_n", "seq")


def telemetry_sample(t: float, X, Z, circle: ReferenceCircle, forces, out, compute_s: float,
                     armed: bool, controller: str, model: str, link: dict | None = None, *,
                     Z_est=None, bias=None, seq: int = 0, commanded: ReferenceCircle | None = None,
                     fences: tuple = ((), None), compiled: bool = True) -> dict:
    """One sample; ``out`` is the controller's :class:`~rhcflight.autopilot.control.ControlOutput` (or None);
    ``Z_est`` and ``bias`` the estimator's state and disturbance (None without one). ``circle`` is
    the reference the controller tracked (``Z_ref``, ``X_ref``, ``trim_n``: the estimator's target),
    ``commanded`` the circle commanded (the sample's ``circle``; default ``circle``); ``fences``
    the flight's ``(keepouts, inclusion)`` (floor frame, m: the recorder draws them);
    ``compiled``: its numbers by the compiled kernel or the numpy reference (:func:`sample_numbers`)."""
    cmd = circle if commanded is None else commanded
    plan_zs = out.plan if out is not None and out.plan is not None else None
    a = sample_numbers(t, X, Z, circle, forces, plan_zs, Z_est, bias, compiled=compiled)
    n_plan = (len(a) - 37) // 2
    v = a[:37].tolist()
    six, small = v[0:30], v[30:37]
    plan = a[37:].reshape(n_plan, 2).tolist()  # the points as [x, y] lists (a comprehension of slices: 6 us)
    return {
        "t_s": float(t),
        "X": six[0:6],
        "Z": six[6:12],
        "Z_ref": six[12:18],
        "X_ref": six[18:24],
        "forces_n": small[0:2],
        "trim_n": small[2:4],
        "circle": {"rho": cmd.rho, "xi": cmd.xi, "beta0": cmd.beta0},
        "compute_ms": round(compute_s * 1e3, 4),
        "mode": str(out.mode) if out is not None else "open_loop",  # control.Mode (a str)
        "qp_status": out.qp_status if out is not None else None,
        "slack_m": float(out.slack) if out is not None else 0.0,
        "plan_xy": plan,
        "armed": bool(armed),
        "controller": controller,
        "model": model,
        "link": dict(link or {}),
        "X_est": six[24:30],
        "disturbance_n": small[4:7],
        "seq": int(seq),
        "fences": {"keepouts": fences[0], "inclusion": fences[1]},
    }


def sample_numbers(t: float, X, Z, circle: ReferenceCircle, forces, plan, Z_est=None, bias=None, *,
                   compiled: bool = True) -> np.ndarray:
    """A sample's numbers, rounded, in one array: ``X``, ``Z``, ``Z_ref``, ``X_ref``, ``X_est`` (30
    state values, 7 decimals), ``forces_n``, ``trim_n``, ``disturbance_n`` (7, 6 decimals), then the
    plan's ``x, y`` (5 decimals: 0.01 mm); ``plan`` the plan's polar states (None: none).

    ``compiled``: one call of :func:`rhcflight.autopilot.kernels.sample_numbers` (the sample is
    built every tick: its numpy twin below, the reference, takes ~15 us hot, the kernel ~4, and
    the whole sample went from 23 to 12 us hot, ~16-21 us less in flight;
    ``tests/test_kernels.py`` checks the two equal, bit for bit)."""
    if compiled:
        from . import kernels  # numba's module: imported where it is used (the ground's decode needs none of it)

        return kernels.sample_numbers(t, X, Z, circle, forces, plan, Z_est, bias)
    Zr = circle.state(float(t))
    # every number in one array, rounded in one pass (rint(x 10^d) / 10^d per element, numpy's own round)
    X = np.asarray(X, dtype=float)
    X_est = X if Z_est is None else polar_to_cartesian(Z_est)
    dist = (0.0, 0.0, 0.0) if bias is None else bias_forces(bias, float(Z_est[0]), circle.params)
    parts = [X, np.asarray(Z, dtype=float), Zr, polar_to_cartesian(Zr), X_est, np.asarray(forces, dtype=float),
             circle.trim_forces, dist]
    n_plan = 0
    if plan is not None:
        r, b = plan[:, 0], plan[:, 1]
        n_plan = len(r)
        xy = np.empty((n_plan, 2))
        np.multiply(r, np.cos(b), out=xy[:, 0])
        np.multiply(r, np.sin(b), out=xy[:, 1])
        parts.append(xy.ravel())
    scale = _scales(n_plan)
    return np.rint(np.concatenate(parts) * scale) / scale


@functools.lru_cache(maxsize=8)
def _scales(n_plan: int) -> np.ndarray:
    """The rounding of each number of a sample: 7 decimals for the 30 state values, 6 for the 7
    forces, 5 for the plan's points (0.01 mm)."""
    return np.concatenate([np.full(30, 1e7), np.full(7, 1e6), np.full(2 * n_plan, 1e5)])


def bias_forces(bias, r: float, p: VehicleParams) -> np.ndarray:
    """A bias of eq. 17 (polar accelerations) as the force and torque that cause it: radial N,
    tangential N (at radius ``r``), N m."""
    b = np.asarray(bias, dtype=float)
    return np.array([p.m * b[0], p.m * r * b[1], p.J * b[2]])


def encode(sample: dict) -> bytes:
    """The sample as compact JSON (numpy scalars and arrays as numbers and lists)."""
    return orjson.dumps(sample, option=orjson.OPT_SERIALIZE_NUMPY)


def decode(payload: bytes) -> dict:
    d = orjson.loads(payload)  # its JSONDecodeError is json's, a ValueError
    missing = [k for k in TELEMETRY_FIELDS if k not in d]
    if missing:
        raise ValueError(f"telemetry sample lacks {missing}")
    return d
