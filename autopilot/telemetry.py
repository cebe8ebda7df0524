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
from typing import NamedTuple

import numpy as np
# orjson encodes the sample every tick: 4 us where json.dumps took 42 (timeit; its 31 plan
# points are most of it); the same JSON text up to the spelling of exponents
import orjson

from rhcflight.common.reference import ReferenceCircle
from rhcflight.common.vehicle import VehicleParams, polar_to_cartesian

__all__ = ["TELEMETRY_FIELDS", "SampleParts", "telemetry_sample", "sample_parts", "sample_of", "bias_forces",
           "encode", "decode"]

TELEMETRY_FIELDS = ("t_s", "X", "Z", "Z_ref", "X_ref", "forces_n", "trim_n", "circle", "compute_ms", "mode",
                    "qp_status", "slack_m", "plan_xy", "armed", "controller", "model", "link", "X_est",
                    "disturbance_n", "seq")


class SampleParts(NamedTuple):
    """A sample's numbers before their rounding, the Cartesian conversions and the JSON: what the
    control loop hands the ground service, which makes the sample (:func:`sample_of`) off the
    loop's path (a lockstep tick: ~10 us here where the whole sample took ~60).

    ``numbers`` (float64 bytes: a numpy array took 10 us of the tick to pickle, its bytes 1.5):
    ``X`` (6), ``Z`` (6), ``Z_ref`` (6), the estimate (6: ``Z_est`` when ``estimated``, else
    ``X``), the forces (2), the trim (2), the disturbance (3), then the plan's ``r`` and ``beta``
    (``n_plan`` each). ``scalars``: ``(t_s, compute_s, mode, qp_status, slack_m,
    armed, seq, rho, xi, beta0)`` (the commanded circle's last three)."""

    numbers: bytes
    estimated: bool
    n_plan: int
    scalars: tuple
    link: dict


def sample_parts(t: float, X, Z, circle: ReferenceCircle, forces, out, compute_s: float, armed: bool,
                 link: dict | None = None, *, Z_est=None, bias=None, seq: int = 0,
                 commanded: ReferenceCircle | None = None) -> SampleParts:
    """The :class:`SampleParts` of one tick (the arguments as :func:`telemetry_sample`'s)."""
    cmd = circle if commanded is None else commanded
    dist = (0.0, 0.0, 0.0) if bias is None else bias_forces(bias, float(Z_est[0]), circle.params)
    parts = [np.asarray(X, dtype=float), np.asarray(Z, dtype=float), circle.state(t),
             np.asarray(X if Z_est is None else Z_est, dtype=float), np.asarray(forces, dtype=float),
             circle.trim_forces, dist]
    n_plan = 0
    if out is not None and out.plan is not None:
        n_plan = len(out.plan)
        parts += [out.plan[:, 0], out.plan[:, 1]]
    scalars = (float(t), compute_s, str(out.mode) if out is not None else "open_loop",  # control.Mode (a str)
               out.qp_status if out is not None else None, float(out.slack) if out is not None else 0.0,
               bool(armed), int(seq), cmd.rho, cmd.xi, cmd.beta0)
    return SampleParts(np.concatenate(parts).tobytes(), Z_est is not None, n_plan, scalars, dict(link or {}))


def sample_of(parts: SampleParts, controller: str, model: str, fences: tuple = ((), None)) -> dict:
    """The sample (the module's schema) of :func:`sample_parts`' numbers; ``controller``, ``model``
    and ``fences`` (``(keepouts, inclusion)``, floor frame, m: the recorder draws them) are the
    flight's settings."""
    a, n_plan = np.frombuffer(parts.numbers), parts.n_plan
    est = a[18:24]
    # every number in one array, rounded in one pass (rint(x 10^d) / 10^d per element, numpy's own
    # round; issue 15's profile: 83 us, then 107, then 64), the plan's x, y only
    pieces = [a[0:18], polar_to_cartesian(a[12:18]), polar_to_cartesian(est) if parts.estimated else est, a[24:31]]
    if n_plan:
        r, b = a[31:31 + n_plan], a[31 + n_plan:31 + 2 * n_plan]
        xy = np.empty((n_plan, 2))
        np.multiply(r, np.cos(b), out=xy[:, 0])
        np.multiply(r, np.sin(b), out=xy[:, 1])
        pieces.append(xy.ravel())
    scale = _scales(n_plan)
    v = np.rint(np.concatenate(pieces) * scale) / scale
    six, small = v[:30].tolist(), v[30:37].tolist()
    plan = v[37:].reshape(n_plan, 2).tolist()  # the points as [x, y] lists (a comprehension of slices: 6 us)
    t, compute_s, mode, qp_status, slack, armed, seq, rho, xi, beta0 = parts.scalars
    return {
        "t_s": t,
        "X": six[0:6],
        "Z": six[6:12],
        "Z_ref": six[12:18],
        "X_ref": six[18:24],
        "forces_n": small[0:2],
        "trim_n": small[2:4],
        "circle": {"rho": rho, "xi": xi, "beta0": beta0},
        "compute_ms": round(compute_s * 1e3, 4),
        "mode": mode,
        "qp_status": qp_status,
        "slack_m": slack,
        "plan_xy": plan,
        "armed": armed,
        "controller": controller,
        "model": model,
        "link": parts.link,
        "X_est": six[24:30],
        "disturbance_n": small[4:7],
        "seq": seq,
        "fences": {"keepouts": fences[0], "inclusion": fences[1]},
    }


def telemetry_sample(t: float, X, Z, circle: ReferenceCircle, forces, out, compute_s: float,
                     armed: bool, controller: str, model: str, link: dict | None = None, *,
                     Z_est=None, bias=None, seq: int = 0, commanded: ReferenceCircle | None = None,
                     fences: tuple = ((), None)) -> dict:
    """One sample; ``out`` is the controller's :class:`~rhcflight.autopilot.control.ControlOutput` (or None);
    ``Z_est`` and ``bias`` the estimator's state and disturbance (None without one). ``circle`` is
    the reference the controller tracked (``Z_ref``, ``X_ref``, ``trim_n``: the estimator's target),
    ``commanded`` the circle commanded (the sample's ``circle``; default ``circle``); ``fences``
    the flight's ``(keepouts, inclusion)`` (floor frame, m: the recorder draws them)."""
    parts = sample_parts(t, X, Z, circle, forces, out, compute_s, armed, link, Z_est=Z_est, bias=bias, seq=seq,
                         commanded=commanded)
    return sample_of(parts, controller, model, fences)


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
