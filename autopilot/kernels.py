"""The per-tick numerics compiled: the RHC's RK4 step of eq. 17 and its Jacobians, the estimator's step.

:func:`linearize_nodes` is what the RHC calls each tick: the LTV model and its defects along the
nominal (:func:`rhcflight.autopilot.prediction.linearize_nodes`, compiled). Its RK4 part computes
exactly what :func:`rhcflight.autopilot.prediction.rk4_step` computes for a batch of nodes (the
same stages, the same chain rule), node by node in compiled loops instead of numpy's whole-array
operations, whose per-call overhead dominates at the horizon's 30 nodes (N = 30: 180 us in numpy,
17 us compiled; best of 5 x 2000 calls, timeit). The numpy function stays the reference:
``tests/test_kernels.py`` checks the two agree to rounding, and ``RhcTuning(kernels=
"numpy")`` flies the reference path (``make bench`` compares both).

:func:`lq_factor`, :func:`lq_feedback` and :func:`ipm_solve` are the structured QP solver's
(:mod:`rhcflight.autopilot.riccati_qp`; its loops in :mod:`rhcflight.autopilot.riccati_loops`):
they have no numpy twin, OSQP is their reference (``tests/test_riccati.py``).

:func:`kf_update` (a measurement's steps, innovation and fusion in one call), :func:`target_offset`
(the steady-state target's Gauss-Newton, :mod:`rhcflight.autopilot.target`'s floats the reference),
:func:`plan_of` and :func:`angle_gap` (the structured path's glue around its solve) cut the default
tick's Python (issue 31, second session; each tested equal to what it replaces), and
:func:`sample_numbers` the telemetry sample's (fifth session: bit for bit its numpy twin in
:mod:`rhcflight.autopilot.telemetry`).

:func:`kf_step` and the loops' ``_kf_fuse`` (inside :func:`kf_update`) are the disturbance estimator's covariance step and Kalman
update (:class:`rhcflight.autopilot.estimator.DisturbanceKF`, whose numpy methods stay the
reference, tested equal): the estimator was 37% of the default tick (``make bench``), its step
51 us in numpy and 3.5 us compiled, its update 92 us and 19 us (timeit, 2000 calls).

How they are compiled: the loops are plain Python over floats (:mod:`rhcflight.autopilot.
kernel_loops`), compiled by numba. A process loads them from the extension module numba builds
ahead of time from that file (:mod:`rhcflight.autopilot.kernel_build`, which ``make`` runs:
~20 s once), named by the file's hash, so an edited file is never served by an old build. That
load takes under a millisecond and imports no numba: importing numba and loading its JIT cache
took ~0.55 s of the autopilot's ~1.2 s start-up (issue 15: "<= 1 s once cached"). Without the
built module (not built yet, or numba's ahead-of-time compiler, deprecated upstream, gone) the
same functions run on numba's JIT with its on-disk cache, as before. :data:`BACKEND` says which.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rhcflight.common import compiled
from rhcflight.common.vehicle import VehicleParams

__all__ = ["linearize_nodes", "rk4_rollout", "condense", "costates", "fence_rows", "kf_step", "kf_update", "angle_gap",
           "plan_of", "sample_numbers", "retarget_numbers", "shift_states", "target_constants", "target_offset",
           "ipm_solve", "lq_factor", "lq_feedback", "BACKEND", "aot_path"]

#: The sources of the compiled loops (their hash names the ahead-of-time module).
LOOPS_SOURCE = Path(__file__).with_name("kernel_loops.py")
LOOPS_SOURCES = (LOOPS_SOURCE, LOOPS_SOURCE.with_name("riccati_loops.py"))
STEM = "kernel_loops"


def aot_path() -> Path:
    """Where the ahead-of-time module of the current :mod:`~rhcflight.autopilot.kernel_loops` is
    (or would be): ``__pycache__/kernel_loops_aot_<hash>`` (of it and the structured QP solver's
    :mod:`~rhcflight.autopilot.riccati_loops`) with this interpreter's extension suffix
    (:func:`rhcflight.common.compiled.aot_path`)."""
    return compiled.aot_path(LOOPS_SOURCES, STEM)


# the loaded module: the ahead-of-time build, or kernel_loops under the JIT (numba imported only then)
loops, BACKEND = compiled.load(LOOPS_SOURCES, STEM, "rhcflight.autopilot.kernel_loops")

_NO_BIAS = np.zeros(3)


def linearize_nodes(Zbar, Ubar, Zr, Ur, h: float, p: VehicleParams, bias=None, r_floor: float = 0.0):
    """:func:`rhcflight.autopilot.prediction.linearize_nodes` compiled: the RK4 Jacobians and the
    defects of every node in one call (the numpy reference is a dozen array operations, ~25 us
    a tick of glue around the step itself). Arrays as the reference's, C-contiguous float."""
    # one array type for every call: the types the ahead-of-time module exports (and the JIT's
    # one version: another layout or dtype would compile a new version mid-flight)
    Zbar, Ubar, Zr, Ur = (np.ascontiguousarray(a, dtype=float) for a in (Zbar, Ubar, Zr, Ur))
    N = Ubar.shape[0]
    if Ubar.shape != (N, 2) or Zbar.shape != (N + 1, 6) or Zr.shape != (N + 1, 6) or Ur.shape != (2,):
        raise ValueError(f"linearize_nodes takes Zbar, Zr (N+1, 6), Ubar (N, 2), Ur (2,); got {Zbar.shape}, "
                         f"{Zr.shape}, {Ubar.shape}, {Ur.shape}")
    Zc, Zn = np.empty((N, 6)), np.empty((N, 6))
    Ad, Bd, c = np.empty((N, 6, 6)), np.empty((N, 6, 2)), np.empty((N, 6))
    b = _NO_BIAS if bias is None else np.ascontiguousarray(bias, dtype=float)
    loops._linearize_nodes(Zbar, Ubar, Zr, Ur, float(h), p.m, p.eta, p.psi, p.J, p.r_J, b, float(r_floor), Zc, Zn, Ad, Bd, c)
    return Ad, Bd, c


def rk4_rollout(Z0, U, h: float, p: VehicleParams, r_floor: float = 0.0, bias=None) -> np.ndarray:
    """:func:`rhcflight.autopilot.prediction.rk4_rollout` compiled: ``U`` (N, 2) or (C, N, 2)
    (one batch dimension at most), ``Z0`` (6,) or, batched, (C, 6); a (6,) start is every plan's.
    The numpy reference's four array calls a step took ~3.9 ms for the scouting's 11 plans of 30
    steps, ~44 us compiled: most of a scouting tick (``docs/results.md``)."""
    U = np.asarray(U, dtype=float)
    Z0 = np.asarray(Z0, dtype=float)
    batched = U.ndim == 3
    if U.ndim not in (2, 3) or U.shape[-1] != 2 or Z0.shape not in ((6,), U.shape[:-2] + (6,)):
        raise ValueError(f"rk4_rollout takes U (N, 2) or (C, N, 2) and Z0 (6,) or (C, 6); got U {U.shape}, "
                         f"Z0 {Z0.shape}")
    U3 = np.ascontiguousarray(U.reshape((-1,) + U.shape[-2:]))
    C, N = U3.shape[0], U3.shape[1]
    Z = np.empty((C, N + 1, 6))
    loops._rk4_rollout(np.ascontiguousarray(np.broadcast_to(Z0, (C, 6))), U3, float(h), p.m, p.eta, p.psi, p.J,
                       p.r_J, _bias(bias), float(r_floor), Z)
    return Z if batched else Z[0]


_NO_PLAN, _NO_STATE = np.empty((0, 6)), np.zeros(6)


def sample_numbers(t: float, X, Z, circle, forces, plan, Z_est=None, bias=None) -> np.ndarray:
    """:func:`rhcflight.autopilot.telemetry.sample_numbers` compiled (one call where its numpy twin
    made eight small arrays, their concatenation and the rounding: ~15 us hot, ~4 here, timeit)."""
    plan = _NO_PLAN if plan is None else np.ascontiguousarray(plan, dtype=float)
    out = np.empty(37 + 2 * plan.shape[0])
    fs, fp = circle.trim_forces
    p = circle.params
    ze = _NO_STATE if Z_est is None else np.ascontiguousarray(Z_est, dtype=float)
    loops._sample_numbers(np.ascontiguousarray(X, dtype=float), np.ascontiguousarray(Z, dtype=float), ze,
                          np.ascontiguousarray(forces, dtype=float), _bias(bias), float(t), circle.rho, circle.xi,
                          circle.beta0, circle.theta0, float(fs), float(fp), p.m, p.J, float(Z_est is not None),
                          float(bias is not None), plan, out)
    return out


def _bias(bias) -> np.ndarray:
    return _NO_BIAS if bias is None else np.ascontiguousarray(bias, dtype=float)


def condense(Ad, Bd, c, e0):
    """:func:`rhcflight.autopilot.condensed.condense` compiled (the hard ticks'; 30 small matrix
    products in numpy, ~0.2-0.45 ms)."""
    Ad, Bd, c, e0 = (np.ascontiguousarray(a, dtype=float) for a in (Ad, Bd, c, e0))
    N = Ad.shape[0]
    G, h = np.zeros((N, 6, 2 * N)), np.empty((N, 6))
    loops._condense(Ad, Bd, c, e0, G, h)
    return G.reshape(N, 6, N, 2), h


def costates(Ad, d, Qd, P_T, phi):
    """:func:`rhcflight.autopilot.condensed.costates` compiled: ``(mu, y0)``."""
    Ad, d, Qd, P_T, phi = (np.ascontiguousarray(a, dtype=float) for a in (Ad, d, Qd, P_T, phi))
    N = Ad.shape[0]
    mu, y0 = np.empty((N, 6)), np.empty(6)
    loops._costates(Ad, d, Qd, P_T, phi, mu, y0)
    return mu, y0


def fence_rows(Zbar, Zr, fences, r_floor: float, h: float, margin: float, active: float):
    """:func:`rhcflight.autopilot.rhc_qp.fence_rows` compiled: ``(grad, lo)`` (the numpy
    reference is ~25 small array operations, 35 us a tick with three fences)."""
    Zbar, Zr, fences = (np.ascontiguousarray(a, dtype=float) for a in (Zbar, Zr, fences))
    n, N = fences.shape[0], Zbar.shape[0] - 1
    grad, lo = np.empty((n, N, 2)), np.empty((n, N))
    loops._fence_rows(Zbar, Zr, fences, float(r_floor), float(h), float(margin), float(active), grad, lo)
    return grad, lo


def kf_step(x, P, u, h: float, p: VehicleParams, accel_std: float, bias_rate: float, force_rate: float,
            theta_scale: float, gain_rate: float = 0.0):
    """:meth:`rhcflight.autopilot.estimator.DisturbanceKF.step` with the covariance, compiled:
    ``(x_next, P_next)``; with 13 states, :meth:`rhcflight.autopilot.fan_kf.FanGainKF.step`."""
    n = len(x)
    xn, Pn = np.empty(n), np.empty((n, n))
    loops._kf_step(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(P, dtype=float), float(u[0]), float(u[1]),
             float(h), p.m, p.eta, p.psi, p.J, p.r_J, float(accel_std), float(bias_rate), float(force_rate),
             float(theta_scale), float(gain_rate), xn, Pn)
    return xn, Pn


def kf_update(x, P, pieces, Z, p: VehicleParams, accel_std: float, bias_rate: float, force_rate: float,
              theta_scale: float, gain_rate: float, pos_std: float, angle_std: float, vel_std: float):
    """:meth:`rhcflight.autopilot.estimator.DisturbanceKF.update` compiled, in one call (its steps,
    the wrapped innovation, the measurement variances, the fusion; one call where a step and a
    fusion each paid ~4 us of wrapper): ``(x, P)`` after predicting through ``pieces`` (``(u, h)``
    pairs, :meth:`ForceHistory.segments`) and fusing the measurement ``Z`` of the first 6 states."""
    n = len(x)
    U = np.array([u for u, _ in pieces], dtype=float).reshape(-1, 2)
    H = np.array([h for _, h in pieces], dtype=float)
    xn, Pn = np.empty(n), np.empty((n, n))
    loops._kf_update(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(P, dtype=float), U, H, p.m, p.eta,
                     p.psi, p.J, p.r_J, float(accel_std), float(bias_rate), float(force_rate), float(theta_scale),
                     float(gain_rate), np.ascontiguousarray(Z, dtype=float), float(pos_std), float(angle_std),
                     float(vel_std), xn, Pn)
    return xn, Pn


def angle_gap(Zbar, Zr) -> float:
    """The plan's largest angle gap to the reference at nodes 1..N, compiled (one call where the
    slices, the difference and its maximum took ~5 us a tick)."""
    return loops._angle_gap(Zbar, Zr)


def plan_of(Zr, d, Z, Ur, v, f_hi, S):
    """:meth:`rhcflight.autopilot.rhc_qp.RhcQp._plan`'s arithmetic compiled (one call where its
    five array operations and a reduction took ~12 us a tick): ``(Zplan, Uplan, slack)``."""
    Zplan, Uplan = np.empty(Zr.shape), np.empty(v.shape)
    slack = loops._plan_of(Zr, d, Z, Ur, v, f_hi, S, Zplan, Uplan)
    return Zplan, Uplan, slack


def target_constants(p: VehicleParams, Q, R) -> np.ndarray:
    """The constants of :func:`target_offset`: the vehicle's, ``Q``'s ``(r, beta, theta)`` block and
    ``R``, row by row (made once per controller)."""
    return np.array([p.m, p.eta, p.psi, p.J, p.r_J, *np.asarray(Q, dtype=float)[:3, :3].ravel(),
                     *np.asarray(R, dtype=float).ravel()])


def target_offset(cst, xi: float, rho: float, bias, gains, start, lo: float, hi: float, steps: int = 2):
    """:func:`rhcflight.autopilot.target.cost_optimal_target`, compiled (~4 us a call instead of ~49):
    ``(dr, dbeta)`` for the circle ``(rho, xi)`` under ``bias`` with fans of ``gains``, Gauss-Newton
    from ``start`` with ``dr`` in ``[lo, hi]`` (the offset's bounds: the radii less ``rho``, within
    ``max_dr``). ``cst`` from :func:`target_constants`."""
    out = np.empty(2)
    loops._target_offset(cst, float(xi), float(rho), float(bias[0]), float(bias[1]), float(bias[2]), float(gains[0]),
                         float(gains[1]), float(start[0]), float(start[1]), float(lo), float(hi), float(steps), out)
    return float(out[0]), float(out[1])


def retarget_numbers(x, cst, xi: float, rho: float, gain_band, gains, joint: bool, cost: bool, start, lo: float,
                     hi: float, steps: int = 2) -> list:
    """The filter's retarget's numbers in one call (``OffsetFreeController._retarget``: the bias,
    the gains, the target's offset, where ``estimator.total_bias``, ``FanGainKF.model_gains`` and
    :func:`target_offset` took three calls and their conversions): ``[b_r, b_beta, b_theta, g_s,
    g_p, dr, dbeta]`` (floats; the offset 0 without ``cost`` or a bias). ``gain_band`` the joint
    filter's clip, ``gains`` the gains otherwise; ``cst`` from :func:`target_constants`."""
    out = np.empty(7)
    loops._retarget_numbers(np.ascontiguousarray(x, dtype=float), cst, float(xi), float(rho), float(gain_band[0]),
                            float(gain_band[1]), float(gains[0]), float(gains[1]), float(joint), float(cost),
                            float(start[0]), float(start[1]), float(lo), float(hi), float(steps), out)
    return out.tolist()


def shift_states(Z, lo, w) -> np.ndarray:
    """:class:`rhcflight.autopilot.plan.StoredPlan`'s interpolation compiled: ``(len(w), 6)`` states,
    row ``k`` ``(1 - w[k]) Z[lo[k]] + w[k] Z[lo[k] + 1]`` (``lo`` as floats)."""
    out = np.empty((len(w), 6))
    loops._shift_states(np.ascontiguousarray(Z, dtype=float), lo, w, out)
    return out


def ipm_solve(Ad, Bd, c, e0, Q, R, PT, qs, w, NC, NB, NA, UB, UA, X, U, S, tol, max_it, mu0) -> int:
    """The structured interior point (:mod:`rhcflight.autopilot.riccati_loops`), compiled: the
    iterations, or -1; ``X``, ``U``, ``S`` hold the start and then the solution. The arrays as
    :class:`rhcflight.autopilot.riccati_qp.RiccatiQp` keeps them (C order, float64)."""
    return loops._ipm_solve(Ad, Bd, c, e0, Q, R, PT, float(qs), float(w), NC, NB, NA, UB, UA, X, U, S,
                            float(tol), int(max_it), float(mu0))


def lq_factor(Ad, Bd, c, Q, R, PT, UB, UH, FIX, P, PV, KG, KF) -> None:
    """The structured solver's Riccati recursion for a working set of the forces
    (:mod:`rhcflight.autopilot.riccati_loops`), compiled, into ``P``, ``PV``, ``KG``, ``KF``."""
    loops._lq_factor(Ad, Bd, c, Q, R, PT, UB, UH, FIX, P, PV, KG, KF)


def lq_feedback(Ad, Bd, c, e0, Q, R, PT, NC, NB, NA, UB, UH, FIX, WN, w, P, PV, KG, KF, X, U, S, max_it) -> int:
    """The active set over the forces and the node rows from that factorization, compiled: the
    passes, or -1 (unsettled), -2 (the interior point's QP)."""
    return loops._lq_feedback(Ad, Bd, c, e0, Q, R, PT, NC, NB, NA, UB, UH, FIX, WN, float(w), P, PV, KG, KF, X, U, S,
                              int(max_it))
