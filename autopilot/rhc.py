"""The receding-horizon controller: a linear MPC on OSQP that keeps the fan and floor constraints.

Each tick the controller solves, for the polar error ``d_k = Z_k - Z_r(t + k h)`` and the force
error ``v_k = U_k - U_r``,

.. math::
    \\min \\sum_{k=0}^{N-1} (d_k' Q_d d_k + v_k' R_d v_k) + d_N' P_T d_N + \\sum_{k=1}^{N} w s_k + \\epsilon s_k^2

subject to ``d_0 = e(t)``, the prediction model ``d_{k+1} = A_k d_k + B_k v_k + c_k``, the fan
limits ``0 <= U_r + v_k <= f_max``, the floor ``r_min - s_k <= rho + d_k[0] <= r_max + s_k`` on
every predicted state (soft, exact L1 penalty, so the QP is always feasible), ``s_k >= 0``, and an
optional force-rate limit. ``Q_d = Q h``, ``R_d = R h`` (the integral cost over a step) and
``P_T`` is the DARE solution of the discretized linearization, so that with no active constraint
the first move of the ``lti`` model is the discrete LQR move.

Prediction models (see :mod:`rhcflight.autopilot.prediction`):

- ``lti``: ``A_k, B_k`` constant (eq. 20 discretized), ``c_k = 0`` - the paper's specification;
- ``ltv``: eq. 17 re-linearized each tick along the previous plan shifted by one tick (one SQP
  real-time iteration): ``A_k, B_k`` the Jacobians of the RK4 step at the nominal ``(Zbar_k,
  Ubar_k)`` and ``c_k`` its defect, all nodes at once.

The OSQP problem is built once with a fixed sparsity pattern (every block entry stored, zeros
too) and only its values and bounds change per tick, warm-started from the shifted plan.

Preparation and feedback (Diehl's real-time iteration): everything of the next tick's QP but its
initial state depends only on the plan just made, so :meth:`RecedingHorizonController.prepare`
builds it while the vehicle flies (the nominal shifted, every node linearized about it, node 0
about the predicted state, the model put into OSQP with its refactorization), and the next
:meth:`~RecedingHorizonController.step` only sets ``d_0 = e(t)`` and solves. A step that finds
nothing prepared for its time and reference prepares first, so a flight is the same (to rounding,
~1e-13 N) whether the caller prepares or not; only the first tick, the ``update_s`` scheme and a
state off the predicted angle branches go without, with node 0 linearized about the measured
state.

OSQP is capped at a few dozen iterations (a typical tick takes ~10): the few QPs it does not
finish are condensed onto the forces and solved exactly by DAQP's active-set method
(:mod:`rhcflight.autopilot.condensed`), which bounds every tick's time by an iteration count, so
lockstep runs stay deterministic. When neither solves (or OSQP hits its time limit, or the state
is not finite), the controller falls back to the previous plan shifted, then, once that is used
up, to the saturated discrete LQR law; every fallback tick is flagged (``qp_failed``).

References
----------
Murray, Dunbar, Olfati-Saber, Cremean (eq. 2 with the LQR weights and terminal cost); M. Diehl
et al., "Real-time optimization for large scale nonlinear processes" (real-time iteration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from .condensed import CondensedQp, condense, costates
from .control import ControlOutput, design_cost
from .prediction import linearize_nodes, lti_model, rk4_rollout
from .reference import ReferenceCircle
from .vehicle import wrap_angle, wrap_angle_float
from .scenario import ControllerSettings
from .synthesis import dlqr

__all__ = ["RhcTuning", "RecedingHorizonController"]

_SOLVED = osqp.SolverStatus.OSQP_SOLVED
#: OSQP statuses the hard solver takes over from: the iteration cap and inaccurate answers (a time
#: limit is the controller's budget, not OSQP's difficulty: that tick falls back at once).
_HARD = frozenset(int(s) for s in (osqp.SolverStatus.OSQP_MAX_ITER_REACHED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE))
_OSQP_INFTY = osqp.constant("OSQP_INFTY")
_TWO_PI = 2.0 * np.pi
_INV_TWO_PI = 1.0 / _TWO_PI
_LINE_SEARCH = np.array([1.0, 0.5, 0.25, 0.125])


@dataclass(frozen=True)
class RhcTuning:
    """Numerical knobs of the RHC (defaults chosen on Examples 1 and 2 and the sweep).

    Attributes
    ----------
    slack_weight : float
        L1 penalty per metre of predicted floor violation per node. Exact (the soft constraint
        holds whenever a feasible plan exists) once it exceeds the constraint's multiplier
        (~6 measured on the sweep's hard ticks). Much larger weights are not safer: they
        slow OSQP's convergence (1e3 left 89 iteration-cap fallbacks in the 200-flight sweep).
    slack_quadratic : float
        Small quadratic term on the slack, keeps the QP strictly convex.
    radius_margin : float
        Tightening of the floor constraint, m: the plan is checked only at its nodes, the
        plant between them.
    eps_abs, eps_rel : OSQP tolerances.
    max_iter : int
        OSQP's iteration cap. A typical tick takes 5-15 iterations; the few that need hundreds
        (30-90 ms at 4000) are handed to ``hard_solver`` instead, which bounds the tick's time
        deterministically (an iteration count, not a clock). Not lower: Example 2 has ticks that
        take 35-55 (30 or 45 sent them to DAQP, ~0.7 ms each: its p99 tick went 0.42 -> 1.3-1.5
        ms, the LTI model's p50 0.36 -> 1.1-1.4 ms).
    hard_solver : {"daqp", None}
        What solves a QP OSQP did not finish: DAQP's dual active-set method on the condensed QP
        (:mod:`rhcflight.autopilot.condensed`), or None (the tick falls back to the previous plan).
    hard_hold : int
        After a QP OSQP did not finish and the hard solver did, the next ``hard_hold`` QPs (one a
        tick once flying) go to the hard solver at once (per-tick plans; not the ``update_s``
        scheme's SQP): hard ticks come in stretches (a far-off start, a floor constraint coming
        active), and OSQP spent its whole cap on each first (60 iterations: ~0.9 ms of a 1.6 ms
        tick). OSQP then resumes from the hard solver's multipliers (:meth:`_osqp_duals`). Not
        with a time budget (real time): the budget is OSQP's timer, and a tick that skipped OSQP
        would not keep it (with a budget every tick tries OSQP first, as before).
    retry_iter : int
        OSQP's cap on the tick after a hold (the retry): if OSQP does not finish it within these
        iterations, the hard solver takes the tick and the next hold is twice as long (up to
        ``hard_hold_max``). Long hard stretches (sweep #92: 165 hard ticks) made every retry
        spend the full cap and then DAQP: the sweep's slowest ticks (2.8-3.4 ms of CPU).
    hard_hold_max : int
        The longest hold, ticks.
    check_termination : int
        OSQP checks its termination criteria every this many iterations. 5: Example 2's ticks
        take 8.1 iterations on average where 10 took 11.3 (a check costs less than the
        iterations it saves; tick p50 0.343 -> 0.313 ms, interleaved runs of ``make bench``'s
        N = 30 flight).
    scaling : int
        OSQP's Ruiz equilibration passes, redone at every matrix update (each tick of the LTV
        model): 0 turns scaling off.
    cold_iterations : int
        SQP iterations on the first tick (no previous plan to linearize along).
    update_iterations : int
        SQP iterations per new plan when plans are made only every ``update_s`` (the ticks in
        between have the time; one real-time iteration per second would not converge).
        A cap: the iterations stop once the plan moves by at most ``sqp_tol``.
    sqp_tol : float
        SQP convergence: largest change of any planned force between iterations, N.
    kernels : {"compiled", "numpy"}
        The per-tick linearization compiled (:mod:`rhcflight.autopilot.kernels`) or the numpy
        reference (:func:`rhcflight.autopilot.prediction.linearize_nodes`); they agree to rounding.
    """

    slack_weight: float = 1e2
    slack_quadratic: float = 1.0
    radius_margin: float = 0.005
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 60
    hard_solver: str | None = "daqp"
    hard_hold: int = 10
    retry_iter: int = 30
    hard_hold_max: int = 80
    check_termination: int = 5
    scaling: int = 1
    cold_iterations: int = 5
    update_iterations: int = 30
    sqp_tol: float = 1e-3
    kernels: str = "compiled"

    def __post_init__(self):
        if self.kernels not in ("compiled", "numpy"):
            raise ValueError(f"kernels={self.kernels!r} must be 'compiled' or 'numpy'")
        if self.hard_solver not in ("daqp", None):
            raise ValueError(f"hard_solver={self.hard_solver!r} must be 'daqp' or None")
        if self.max_iter < 1 or self.retry_iter < 1:
            raise ValueError(f"max_iter={self.max_iter} and retry_iter={self.retry_iter} must be >= 1")
        if not 0 <= self.hard_hold <= self.hard_hold_max:
            raise ValueError(f"hard_hold={self.hard_hold} must be in [0, hard_hold_max={self.hard_hold_max}]")


@dataclass(slots=True)
class _Prepared:
    """The next tick's QP but its initial state (:meth:`RecedingHorizonController.prepare`);
    read, never changed (not frozen: a frozen dataclass's ``__init__`` costs 3x, every tick)."""

    t: float  # the tick it is for, s (set_reference drops it: it is about the current reference)
    ref0: np.ndarray  # the reference at node 0, on the predicted branches
    Zbar0: np.ndarray  # node 0 of the nominal: the predicted state
    Zr: np.ndarray  # the reference nodes on the plan's branches
    lin: tuple  # (Ad, Bd, c) of the staged model
    u_fixed: np.ndarray | None
    seconds: float  # what preparing took (with a clock)
    phases: dict  # its linearize / update times (with a clock)


class RecedingHorizonController:
    """Receding-horizon tracking of a reference circle; ``step(t, Z) -> ControlOutput``.

    Parameters
    ----------
    circle : ReferenceCircle
    settings : ControllerSettings
        Horizon, prediction step, model, weights (or a gain K), rate limit, time budget.
    tuning : RhcTuning
    clock : callable, optional
        A clock (s) the caller lends for profiling; the controller never reads one itself. When
        given, ``phase_s`` holds the last tick's linearize / update / solve times (its
        preparation's included) and ``prepare``, the time of the preparation it used (0: none).
    """

    #: It builds each tick's QP ahead (:meth:`prepare`): an estimator moves its target there.
    PREPARES = True

    def __init__(self, circle: ReferenceCircle, settings: ControllerSettings, tuning: RhcTuning = RhcTuning(),
                 clock=None):
        if settings.controller != "rhc":
            raise ValueError(f"settings.controller={settings.controller!r}; the RHC needs 'rhc'")
        self.settings = settings
        self.tuning = tuning
        self._clock = clock
        self.phase_s: dict[str, float] = {}
        self.params = circle.params
        self.N = N = settings.n_pred
        self.h = settings.dt_pred_s
        self.Q, self.R = design_cost(settings, circle)
        self.Qd, self.Rd = self.Q * self.h, self.R * self.h
        self._qd = np.ascontiguousarray(np.diag(self.Qd))
        self._rate = settings.force_rate_limit
        self._nx, self._nu, self._ns = 6 * (N + 1), 2 * N, N
        self._plan_t0: float | None = None  # time of node 0 of the stored plan
        self._plan_Z: np.ndarray | None = None  # (N + 1, 6) absolute polar states
        self._plan_U: np.ndarray | None = None  # (N, 2) absolute forces
        self._u_prev: np.ndarray | None = None
        self._e_prev: np.ndarray | None = None  # last initial error (continuous angle cost)
        self._plan_slack = 0.0
        self._shift_offset, self._shift = None, None  # _shift_map's last offset and map
        self._replan = False  # set by a new circle: plan at the next tick, not at the next update
        self._prep: _Prepared | None = None  # the next tick's QP, built by prepare()
        self._phases: dict[str, float] = {}  # where _lap accumulates (the tick's or prepare's)
        self._r_floor = 0.5 * circle.params.r_min
        if tuning.kernels == "compiled":
            from . import kernels  # numba: imported only where it is used

            self._linearize_nodes, self._condense, self._costates = (kernels.linearize_nodes, kernels.condense,
                                                                     kernels.costates)
            # its first call loads (or compiles) the kernel, ~0.3 s: paid here, not by the first tick
            kernels.linearize_nodes(np.ones((2, 6)), np.zeros((1, 2)), np.ones((2, 6)), np.zeros(2), self.h, self.params)
            kernels.condense(np.ones((1, 6, 6)), np.ones((1, 6, 2)), np.zeros((1, 6)), np.zeros(6))
            kernels.costates(np.ones((1, 6, 6)), np.ones((2, 6)), np.ones(6), np.eye(6), np.zeros(1))
        else:
            self._linearize_nodes, self._condense, self._costates = linearize_nodes, condense, costates
        self._build_pattern()
        self._set_circle(circle)
        self._setup_solver()
        self.hard_ticks = 0  # QPs OSQP did not finish and the hard solver did
        self._hard_hold = 0  # ticks still to go straight to the hard solver
        self._hold_len = tuning.hard_hold  # the next hold's length (doubled by a retry OSQP did not finish)
        self._retry = False  # the next OSQP solve is a hold's retry (capped at retry_iter)
        self._max_iter = tuning.max_iter  # OSQP's cap outside retries (set_solver_limits changes it)
        # a time budget is OSQP's (its own timer): a tick may skip OSQP only when there is none
        self._budgeted = settings.time_budget_s is not None

    # ------------------------------------------------------------------ set-up (once)
    def _build_pattern(self) -> None:
        """Sparsity patterns of P and A with a map from our block order to OSQP's CSC order."""
        N, nx, nu, ns = self.N, self._nx, self._nu, self._ns
        n = nx + nu + ns
        iv = nx + 2 * np.arange(N)  # first column of v_k
        is_ = nx + nu + np.arange(N)  # column of s_{k+1}

        # --- cost: Qd blocks and the dense upper triangle of P_T (stored even where zero)
        pr, pc = [], []
        for k in range(N):
            pr += list(6 * k + np.arange(6)); pc += list(6 * k + np.arange(6))
        iu, ju = np.triu_indices(6)
        self._PT_iu, self._PT_ju = iu, ju
        pr += list(6 * N + iu); pc += list(6 * N + ju)
        for k in range(N):
            pr += [iv[k], iv[k], iv[k] + 1]; pc += [iv[k], iv[k] + 1, iv[k] + 1]
        pr += list(is_); pc += list(is_)
        self._P_rows, self._P_cols, self._P_shape = np.array(pr), np.array(pc), (n, n)

        # --- constraints
        rows, cols = [], []
        static_vals = []
        r = 0
        # initial state: d_0 = e(t)
        rows += list(range(6)); cols += list(range(6)); static_vals += [1.0] * 6
        r = 6
        self._row_dyn = r
        # dynamics, static +I on d_{k+1}
        for k in range(N):
            rows += list(r + 6 * k + np.arange(6)); cols += list(6 * (k + 1) + np.arange(6)); static_vals += [1.0] * 6
        r += 6 * N
        self._row_force = r
        rows += list(r + np.arange(2 * N)); cols += list(nx + np.arange(2 * N)); static_vals += [1.0] * (2 * N)
        r += 2 * N
        self._row_rlo = r
        for k in range(N):
            rows += [r + k, r + k]; cols += [6 * (k + 1), is_[k]]; static_vals += [1.0, 1.0]
        r += N
        self._row_rhi = r
        for k in range(N):
            rows += [r + k, r + k]; cols += [6 * (k + 1), is_[k]]; static_vals += [1.0, -1.0]
        r += N
        self._row_slack = r
        rows += list(r + np.arange(N)); cols += list(is_); static_vals += [1.0] * N
        r += N
        self._row_rate = r
        if self._rate is not None:
            rows += [r, r + 1]; cols += [iv[0], iv[0] + 1]; static_vals += [1.0, 1.0]
            for k in range(N - 1):
                for j in range(2):
                    rows += [r + 2 + 2 * k + j] * 2; cols += [iv[k] + j, iv[k + 1] + j]; static_vals += [-1.0, 1.0]
            r += 2 * N
        self._m = r
        # dynamic entries: -A_k on d_k, -B_k on v_k, every entry stored
        kk, ii, jj = np.meshgrid(np.arange(N), np.arange(6), np.arange(6), indexing="ij")
        rows += list((self._row_dyn + 6 * kk + ii).ravel()); cols += list((6 * kk + jj).ravel())
        kk, ii, jj = np.meshgrid(np.arange(N), np.arange(6), np.arange(2), indexing="ij")
        rows += list((self._row_dyn + 6 * kk + ii).ravel()); cols += list((iv[kk] + jj).ravel())
        self._A_static = np.array(static_vals)
        self._A_rows, self._A_cols = np.array(rows), np.array(cols)
        self._A_perm = self._csc_perm(self._A_rows, self._A_cols, (self._m, n))
        self._P_perm = self._csc_perm(self._P_rows, self._P_cols, (n, n))

    @staticmethod
    def _csc_perm(rows, cols, shape) -> np.ndarray:
        """Index array ``perm`` with ``csc.data == values[perm]`` for values in COO order."""
        ids = np.arange(1, len(rows) + 1, dtype=float)  # ids from 1: no entry is a zero
        M = sp.coo_matrix((ids, (rows, cols)), shape=shape).tocsc()
        if M.nnz != len(rows):
            raise RuntimeError("duplicate entries in the QP pattern")  # a bug in _build_pattern
        M.sort_indices()
        return M.data.astype(np.int64) - 1

    def _csc(self, rows, cols, shape, values, perm) -> sp.csc_matrix:
        M = sp.coo_matrix((np.arange(1, len(rows) + 1, dtype=float), (rows, cols)), shape=shape).tocsc()
        M.sort_indices()
        M.data = values[perm]
        return M

    def _P_values(self) -> np.ndarray:
        N = self.N
        t = self.tuning
        return np.concatenate([
            np.tile(np.diag(self.Qd), N),
            self.P_T[self._PT_iu, self._PT_ju],
            np.tile([self.Rd[0, 0], self.Rd[0, 1], self.Rd[1, 1]], N),
            np.full(N, t.slack_quadratic),
        ])

    def _A_values(self, Ad, Bd) -> np.ndarray:
        return np.concatenate([self._A_static, -np.broadcast_to(Ad, (self.N, 6, 6)).ravel(),
                               -np.broadcast_to(Bd, (self.N, 6, 2)).ravel()])

    def _A_x(self, Ad, Bd) -> np.ndarray:
        """:meth:`_A_values` in OSQP's order, built in buffers kept for it (every LTV tick)."""
        v = self._A_buf
        k = len(self._A_static)
        np.negative(Ad, out=v[k:k + 36 * self.N].reshape(self.N, 6, 6))
        np.negative(Bd, out=v[k + 36 * self.N:].reshape(self.N, 6, 2))
        return np.take(v, self._A_perm, out=self._A_out)

    def _set_circle(self, circle: ReferenceCircle) -> None:
        if circle.params != self.params:
            raise ValueError("a new reference must be for the same vehicle parameters")
        self._e_prev = None  # a new path: the continuous error starts again from its wrapped value
        self._rate_dir = np.array([0.0, circle.xi, circle.xi, 0.0, 0.0, 0.0])
        self._node_offsets = np.outer(self.h * np.arange(self.N + 1), self._rate_dir)
        self.Ad_lti, self.Bd_lti = lti_model(circle, self.h)
        self.K_d, self.P_T = dlqr(self.Ad_lti, self.Bd_lti, self.Qd, self.Rd)
        if self.tuning.hard_solver == "daqp":
            # built here, not at the first hard tick (daqp's import alone took 57 ms of a sweep's tick)
            self._condensed = CondensedQp(self.Qd, self.Rd, self.P_T, self.tuning.slack_weight,
                                          self.tuning.slack_quadratic, self.N)
        p, N, tn = self.params, self.N, self.tuning
        # bounds that change only with the circle
        self._l = np.zeros(self._m)
        self._u = np.zeros(self._m)
        self._set_trim(circle)
        lo = slice(self._row_rlo, self._row_rlo + N)
        hi = slice(self._row_rhi, self._row_rhi + N)
        self._l[lo], self._u[lo] = p.r_min + tn.radius_margin - circle.rho, np.inf
        self._l[hi], self._u[hi] = -np.inf, p.r_max - tn.radius_margin - circle.rho
        s = slice(self._row_slack, self._row_slack + N)
        self._l[s], self._u[s] = 0.0, np.inf
        if self._rate is not None:
            d = self._rate * self.h / self.settings.tick_s
            rr = slice(self._row_rate + 2, self._row_rate + 2 * N)
            self._l[rr], self._u[rr] = -d, d

    def _set_trim(self, circle: ReferenceCircle) -> None:
        """The circle's phase, bias and trim: its reference point, the trim the forces are taken
        about, the force bounds in those terms, and the bias the predictions add."""
        self.circle = circle
        self._Ur = np.array(circle.trim_forces)
        self._ref0 = circle.state(0.0)
        self._bias = np.asarray(circle.accel_bias, dtype=float) if circle.biased else None
        f = slice(self._row_force, self._row_force + 2 * self.N)
        self._l[f].reshape(self.N, 2)[:] = -self._Ur  # views: every node's rows at once
        self._u[f].reshape(self.N, 2)[:] = self.params.f_max - self._Ur

    def _setup_solver(self) -> None:
        n = self._nx + self._nu + self._ns
        q = np.zeros(n)
        q[self._nx + self._nu:] = self.tuning.slack_weight
        self._q = q
        P = self._csc(self._P_rows, self._P_cols, self._P_shape, self._P_values(), self._P_perm)
        A = self._csc(self._A_rows, self._A_cols, (self._m, n), self._A_values(self.Ad_lti, self.Bd_lti), self._A_perm)
        t = self.tuning
        kw = dict(eps_abs=t.eps_abs, eps_rel=t.eps_rel, max_iter=t.max_iter, check_termination=t.check_termination, scaling=t.scaling,
                  polishing=False,
                  warm_starting=True, verbose=False)
        if self.settings.time_budget_s is not None:
            kw["time_limit"] = self.settings.time_budget_s
        self._solver = osqp.OSQP()
        self._solver.setup(P, q, A, self._l, self._u, **kw)
        # Per tick the extension object itself is driven (update_data_*, warm_start, solve): the
        # Python wrapper's update and solve add clipping, a derivative cache and a namespace of
        # every info field per call, which the RHC does not use (issue 15's profile: 6% of the
        # tick). This is osqp 1.x's layout (pinned <2 in pyproject.toml).
        self._ext = self._solver._solver
        self._lb, self._ub = np.empty_like(self._l), np.empty_like(self._u)
        self._x0 = np.zeros(n)
        self._A_buf = self._A_values(self.Ad_lti, self.Bd_lti)
        self._A_out = np.empty_like(self._A_buf)

    def set_solver_limits(self, *, max_iter: int | None = None, time_budget_s: float | None = None) -> None:
        """Change OSQP's iteration cap or time budget (s) from the next solve on."""
        kw = {}
        if max_iter is not None:
            if int(max_iter) < 1:
                raise ValueError(f"max_iter={max_iter} must be >= 1")
            kw["max_iter"] = self._max_iter = int(max_iter)
        if time_budget_s is not None:
            if not (np.isfinite(time_budget_s) and time_budget_s > 0):
                raise ValueError(f"time_budget_s={time_budget_s} s must be finite and > 0")
            kw["time_limit"] = float(time_budget_s)
            self._budgeted = True
        if kw:
            self._solver.update_settings(**kw)

    # ------------------------------------------------------------------ per tick
    @property
    def reference(self) -> ReferenceCircle:
        """The circle tracked (the error of the summary is taken against it)."""
        return self.circle

    def applied(self, t: float, forces) -> None:
        """The forces really applied from ``t`` on: the plans do not need them."""

    def set_reference(self, circle: ReferenceCircle) -> None:
        """Track ``circle`` from the next step on; the stored plan stays the nominal."""
        c = self.circle
        self._prep = None  # prepared about the old reference
        if circle.same_path(c):
            # Only the phase moved (fleet alignment does this every tick) or the bias (the
            # estimator, every tick): the nominal model and terminal cost stay; the error is taken
            # against the new point, the forces about the new trim, and the predictions add the
            # bias. (The LTI model and P_T stay the unbiased circle's: the bias is small, and the
            # LTV model relinearizes along the biased predictions anyway.)
            if circle.accel_bias == c.accel_bias:
                self.circle = circle
                self._ref0 = circle.state(0.0)
            else:
                self._set_trim(circle)
            return
        self._set_circle(circle)
        self._replan = True  # a new circle takes effect at the next tick, even between updates
        self._solver.update(Px=self._P_values()[self._P_perm], l=self._l, u=self._u)
        if self.settings.model == "lti":
            self._solver.update(Ax=self._A_values(self.Ad_lti, self.Bd_lti)[self._A_perm])

    def _nominal(self, t: float, Z: np.ndarray, Zr: np.ndarray):
        """The previous plan shifted to this tick's nodes (or the reference and trim)."""
        if self._plan_Z is None:
            return self._rollout(Z)
        Zbar, Ubar = self._shifted(t)
        # keep the plan's angles on the measured branch (a whole turn apart, or none: usually none)
        for j in (1, 2):
            m = round((Z[j] - Zbar[0, j]) * _INV_TWO_PI)
            if m:
                Zbar[:, j] += _TWO_PI * m
        Zbar[0] = Z
        return Zbar, Ubar

    def _shifted(self, t: float):
        """The stored plan at the nodes of a plan starting at ``t``: states interpolated
        linearly (extrapolated past its end), each node's force the one of the old interval it
        starts in."""
        idx, M = self._shift_map((t - self._plan_t0) / self.h)
        return M @ self._plan_Z, self._plan_U[idx[:self.N]]

    def _shift_map(self, offset: float):
        """Old-plan node indices of the new nodes, ``offset`` old steps on, and the interpolation
        as a matrix (``Zbar = M @ plan``: one product, where indexing and blending the plan took
        ~10-18 us a tick). The same offset every tick once flying (a tick after the last plan),
        so it is kept. (The offset comes from float times: ticks apart by the same tick differ by
        ~1e-15 in it, which moves the weights by as little; 1e-12 tells the same shift from
        another.)"""
        if self._shift_offset is None or abs(offset - self._shift_offset) > 1e-12:
            n = self.N + 1
            s = offset + np.arange(n)  # new nodes in old-plan step units
            idx = np.clip(np.floor(s + 1e-9).astype(int), 0, self.N - 1)
            w = s - idx  # > 1 on the tail: extrapolate the last segment
            M = np.zeros((n, n))
            M[np.arange(n), idx] = 1.0 - w
            M[np.arange(n), idx + 1] += w
            self._shift_offset, self._shift = offset, (idx, M)
        return self._shift

    def _rollout(self, Z: np.ndarray):
        """Cold-start nominal: the trim forces held from the measured state.

        Unlike the reference itself, it is a trajectory of eq. 17 that starts where the vehicle
        is (the LTI plan of a far-off start may cut through r = 0, where eq. 17 is singular).
        Sequential over the horizon (no Jacobians), but only on the first tick.
        """
        Ubar = np.tile(self._Ur, (self.N, 1))
        return rk4_rollout(Z, Ubar, self.h, self.params, self._r_floor, self._bias), Ubar

    def _linearize(self, Zr, Zbar, Ubar):
        """``(A_k, B_k, c_k)`` along the nominal ``(Zbar, Ubar)`` (LTV), all nodes at once."""
        # no closer to r = 0 than r_floor: eq. 17 is singular there (1/r terms)
        return self._linearize_nodes(Zbar, Ubar, Zr, self._Ur, self.h, self.params, self._bias, self._r_floor)

    def _initial_error(self, Z: np.ndarray, t: float) -> np.ndarray:
        """``e(t)`` of the state ``Z`` (:meth:`_error`), remembered as the last one."""
        e = self._error(Z, t)
        self._e_prev = e
        return e

    def _error(self, Z: np.ndarray, t: float) -> np.ndarray:
        """The error of ``Z`` at ``t``: wrapped to ``(-pi, pi]``, or (``continuous``) on the branch
        of the last initial error."""
        # tracking_error(Z, circle, t), without building the reference through circle.state
        e = Z - (self._ref0 + t * self._rate_dir)
        e[1] = wrap_angle_float(float(e[1]))
        e[2] = wrap_angle_float(float(e[2]))
        if self.settings.angle_cost == "continuous" and self._e_prev is not None:
            # The unwrapped error of a continuous flight: angles move far less than pi per tick.
            e[1:3] += _TWO_PI * np.round((self._e_prev[1:3] - e[1:3]) / _TWO_PI)
        return e

    def _held(self, t: float) -> ControlOutput | None:
        """Between updates (``update_s``), the stored plan's force for the interval ``t`` is in."""
        update_s = self.settings.update_s
        if update_s is None or self._plan_t0 is None:
            return None
        if self._replan or t - self._plan_t0 >= update_s - 1e-9:
            self._replan = False
            return None
        k = int(np.floor((t - self._plan_t0) / self.h + 1e-9))
        if not 0 <= k < self.N:
            return None
        forces = self._plan_U[k].copy()
        self._u_prev = forces
        return ControlOutput(forces=forces, mode="rhc", qp_status="plan held", slack=self._plan_slack,
                             plan=self._plan_Z, plan_forces=self._plan_U)

    def step(self, t: float, Z) -> ControlOutput:
        """Plan from the polar state ``Z`` measured at time ``t``; return the first move.

        With ``update_s`` set, a new plan is made only every ``update_s`` seconds (by the
        globalized SQP of :meth:`_converge`); the ticks in between fly the stored plan's
        piecewise-constant forces.
        """
        Z = np.asarray(Z, dtype=float)
        if Z.shape != (6,):
            raise ValueError(f"state has shape {Z.shape}; the polar state has shape (6,)")
        if not (np.isfinite(Z).all() and math.isfinite(t)):
            # A NaN never reaches the solver: fly the fallback instead.
            return self._fallback(t, None, "non-finite state")
        # Every tick, the held ones too: the continuous error is unwrapped against the last one,
        # and between updates the angles move by more than pi (Example 2's heading turns ~3 rad
        # in its first second; unwrapped once a second, the error fell on the wrong turn).
        e0 = self._initial_error(Z, t)
        held = self._held(t)
        if held is not None:
            return held
        prep = self._prep
        fits = prep is not None and self._fits(prep, t, Z, e0)
        if not fits:
            self.prepare(t)  # not prepared (or for another tick): prepared now, as the caller would have
            prep = self._prep
            fits = prep is not None and self._fits(prep, t, Z, e0)
        self._prep = None
        if self._clock:
            self._t_phase = self._clock()
            self.phase_s = self._phases = {"linearize": 0.0, "update": 0.0, "solve": 0.0, "prepare": 0.0}
        if fits:
            if self._clock:  # the tick's phases: its preparation's and its own
                self.phase_s.update(prepare=prep.seconds, linearize=prep.phases["linearize"],
                                    update=prep.phases["update"])
            planned = self._finish(Z, e0, prep.Zr, prep.lin, prep.u_fixed)
            return self._adopt(t, planned, e0)
        Zr0 = (Z - e0) + self._node_offsets
        Zbar, Ubar = self._nominal(t, Z, Zr0)
        u_fixed = self._continuity_force(e0) if self.settings.force_continuity else None
        ltv = self.settings.model == "ltv"
        if ltv and self.settings.update_s is not None:
            planned = self._converge(Z, e0, Zr0, Ubar, u_fixed)
        else:
            iterations = self.tuning.cold_iterations if (ltv and self._plan_Z is None) else 1
            for _ in range(iterations):  # one real-time iteration per tick once warm
                planned = self._solve_qp(Z, e0, Zr0, Zbar, Ubar, u_fixed)
                if isinstance(planned, str):
                    break
                Zbar, Ubar, _ = planned
        return self._adopt(t, planned, e0)

    def _adopt(self, t: float, planned, e0) -> ControlOutput:
        """The plan made at ``t`` stored and its first move returned (or the fallback's)."""
        if isinstance(planned, str):
            return self._fallback(t, e0, planned)
        Zbar, Ubar, slack = planned
        self._plan_t0, self._plan_Z, self._plan_U, self._plan_slack = t, Zbar, Ubar, slack
        forces = Ubar[0].copy()
        self._u_prev = forces
        return ControlOutput(forces=forces, mode="rhc", qp_status="solved", slack=slack,
                             plan=Zbar, plan_forces=Ubar)

    def prepare(self, t: float) -> None:
        """Build the QP of the tick at ``t`` but its initial state (the preparation phase).

        Only after a plan made each tick (not between ``update_s`` updates, nor before the
        first plan); the next :meth:`step` uses it if its time is ``t``, the reference has not
        changed and the state lies on the predicted angle branches, and else builds its QP
        itself. The result of a flight does not depend on whether the caller prepares (to
        rounding, ~1e-13 N: tests/test_rhc.py): a step that finds nothing prepared for it
        prepares first (and goes unprepared only when the state is off the predicted branches).

        Notes
        -----
        The nominal is the last plan shifted to ``t``'s nodes, node 0 included: the state the
        plan predicts for ``t``, ``Zbar_0``, takes the place of the measured one as node 0's
        linearization point (the real-time iteration's initial-value embedding), and ``d_0 =
        e(t)`` still holds exactly. The reference nodes are taken on ``Zbar_0``'s angle branches.
        """
        self._prep = None
        if self._plan_Z is None or self.settings.update_s is not None:
            return
        if self._clock:
            c0 = self._t_phase = self._clock()
            self._phases = {"linearize": 0.0, "update": 0.0, "solve": 0.0}
        Zbar, Ubar = self._shifted(t)
        e = self._error(Zbar[0], t)  # the predicted state's (the last initial error stays the last)
        Zr0 = (Zbar[0] - e) + self._node_offsets
        u_fixed = self._continuity_force(e) if self.settings.force_continuity else None
        Zr, lin = self._stage(Zr0, Zbar, Ubar, u_fixed)
        seconds = self._clock() - c0 if self._clock else 0.0
        self._prep = _Prepared(t, Zr0[0].copy(), Zbar[0].copy(), Zr, lin, u_fixed, seconds,
                               self._phases if self._clock else {})

    def _fits(self, prep: "_Prepared", t: float, Z: np.ndarray, e0: np.ndarray) -> bool:
        """The prepared QP is this tick's: the same time (a new reference drops it), and the
        measured state on the predicted angle branches (of the reference and of the plan; else
        its nodes would be a turn off the state's)."""
        # the very time (the caller computes it as the step's will be): a prepared QP is the
        # step's own one only then, so preparing ahead or not flies the same
        if t != prep.t:
            return False
        # on floats (numpy scalars' arithmetic is ~5x slower)
        z, e, r, zb = Z[1:3].tolist(), e0[1:3].tolist(), prep.ref0[1:3].tolist(), prep.Zbar0[1:3].tolist()
        for j in (0, 1):
            if round((z[j] - e[j] - r[j]) * _INV_TWO_PI) or round((z[j] - zb[j]) * _INV_TWO_PI):
                return False
        return True

    def _continuity_force(self, e0: np.ndarray) -> np.ndarray:
        """The force a new plan must start with (``force_continuity``): the one applied when the
        update comes; before anything was flown, the saturated discrete LQR force, as the paper
        sets "the initial force values in the first optimization to be approximately equal to the
        initial values of the LQR forces"."""
        return self._u_prev if self._u_prev is not None else self._lqr_law(e0)

    def _lqr_law(self, e: np.ndarray) -> np.ndarray:
        """The saturated discrete LQR force for the error ``e``."""
        return np.clip(self._Ur + self.K_d @ e, 0.0, self.params.f_max)

    def _lqr_forces(self, Z: np.ndarray, Zr: np.ndarray) -> np.ndarray:
        """The saturated discrete LQR closed loop flown over the horizon from ``Z`` (a start for
        :meth:`_converge`): its forces, shape ``(N, 2)``. Sequential, but only on a cold start."""
        U = np.empty((self.N, 2))
        z = Z
        for k in range(self.N):
            d = z - Zr[k]
            if self.settings.angle_cost == "wrapped":
                d[1:3] = wrap_angle(d[1:3])
            U[k] = self._lqr_law(d)
            z = rk4_rollout(z, U[k:k + 1], self.h, self.params, self._r_floor, self._bias)[1]
        return U

    def _lap(self, phase: str) -> None:
        if self._clock:
            now = self._clock()
            self._phases[phase] += now - self._t_phase
            self._t_phase = now

    def _solve_qp(self, Z, e0, Zr0, Zbar, Ubar, u_fixed):
        """One QP about the nominal ``(Zbar, Ubar)``: ``(Zplan, Uplan, slack)`` or OSQP's status."""
        Zr, lin = self._stage(Zr0, Zbar, Ubar, u_fixed)
        return self._finish(Z, e0, Zr, lin, u_fixed)

    def _stage(self, Zr0, Zbar, Ubar, u_fixed):
        """The QP about the nominal ``(Zbar, Ubar)`` but its initial state: the reference nodes
        ``Zr`` on their branches, the model ``lin``, the warm start, the bounds and OSQP's matrix."""
        ltv = self.settings.model == "ltv"
        Zr, lti_c = self._branches(Zr0, Zbar)
        lin = self._linearize(Zr, Zbar, Ubar) if ltv else (None, None, lti_c)
        x0 = self._x0  # the warm start: the nominal as errors, no slack
        np.subtract(Zbar, Zr, out=x0[:self._nx].reshape(-1, 6))
        np.subtract(Ubar, self._Ur, out=x0[self._nx:self._nx + self._nu].reshape(-1, 2))
        self._lap("linearize")
        self._set_bounds(lin, u_fixed)
        if lin[0] is not None:  # LTV: the model's values change per tick (LTI: never)
            self._ext.update_data_mat(P_x=None, P_i=None, A_x=self._A_x(lin[0], lin[1]), A_i=None)
        self._lap("update")
        return Zr, lin

    def _finish(self, Z, e0, Zr, lin, u_fixed):
        """The staged QP (:meth:`_stage`) with ``d_0 = e0``, solved: ``(Zplan, Uplan, slack)``
        or OSQP's status."""
        self._l[:6] = self._u[:6] = e0
        self._x0[:6] = e0
        if self._hard_hold > 0 and self.settings.update_s is None and not self._budgeted:
            # a hard stretch: this tick goes to the hard solver at once (OSQP would spend its
            # whole iteration cap first, half of such a tick)
            self._hard_hold -= 1
            x = self._solve_hard(e0, lin)
            self._lap("solve")
            if x is not None:
                self.hard_ticks += 1
                self._retry = self._hard_hold == 0
                return self._plan_of(x, Z, Zr, u_fixed)
        self._update()
        self._lap("update")
        ext = self._ext
        retry, self._retry = self._retry, False
        if retry:  # the hold is over: OSQP again, but only a typical tick's iterations
            self._solver.update_settings(max_iter=min(self._max_iter, self.tuning.retry_iter))
        ext.solve()
        if retry:
            self._solver.update_settings(max_iter=self._max_iter)
        self._lap("solve")
        info, x = ext.info, ext.solution.x
        if info.status_val != _SOLVED or not math.isfinite(np.add.reduce(x)):  # a sum: NaN or inf if any is
            hard = self.tuning.hard_solver and info.status_val in _HARD
            x = self._solve_hard(e0, lin) if hard else None
            self._lap("solve")
            if x is None:
                return info.status
            self.hard_ticks += 1
            # a stretch goes on: hold twice as long; a new one: the first hold
            tn = self.tuning
            self._hold_len = min(2 * self._hold_len, tn.hard_hold_max) if retry else tn.hard_hold
            self._hard_hold = self._hold_len
        return self._plan_of(x, Z, Zr, u_fixed)

    def _plan_of(self, x, Z, Zr, u_fixed):
        """``(Zplan, Uplan, slack)`` of a QP solution ``x`` (OSQP's layout)."""
        d = x[: self._nx].reshape(self.N + 1, 6)
        v = x[self._nx: self._nx + self._nu].reshape(self.N, 2)
        Zplan = Zr + d
        Zplan[0] = Z
        # Project solver-tolerance excursions (~eps_abs) back onto the fan limits (the ufuncs: np.clip's
        # wrapper is ~10x their cost on 60 numbers).
        Uplan = np.minimum(np.maximum(self._Ur + v, 0.0), self.params.f_max)
        if u_fixed is not None:
            Uplan[0] = u_fixed  # exact, not to the solver's tolerance
        return Zplan, Uplan, max(0.0, float(x[self._nx + self._nu:].max()))

    def _solve_hard(self, e0, lin):
        """The QP just put into OSQP, condensed and solved by DAQP: OSQP's ``x`` layout, or None."""
        N = self.N
        Ad, Bd, c = lin
        if Ad is None:  # LTI: one model for every node
            Ad, Bd = np.broadcast_to(self.Ad_lti, (N, 6, 6)), np.broadcast_to(self.Bd_lti, (N, 6, 2))
        if c is None:
            c = np.zeros((N, 6))
        G, h = self._condense(Ad, Bd, c, e0)
        l, u = self._l, self._u
        f = slice(self._row_force, self._row_force + 2 * N)
        rate = None
        if self._rate is not None:
            r = self._row_rate
            rate = (l[r:r + 2], u[r:r + 2], u[r + 2])
        vs = self._condensed.solve(G, h, l[f], u[f], l[self._row_rlo], u[self._row_rhi], rate)
        if vs is None:
            return None
        v, s = vs
        x = np.concatenate([e0, (G.reshape(6 * N, 2 * N) @ v + h.ravel()), v, s])
        # OSQP resumes from this solution's multipliers: from those of its own unfinished solve,
        # the next ticks met its tolerances up to 0.03 N off the optimum, or failed again
        self._ext.warm_start(x, self._osqp_duals(x, Ad, self._condensed.multipliers))
        return x

    def _osqp_duals(self, x, Ad, lam) -> np.ndarray:
        """OSQP's multipliers ``y`` (its rows' order) of the sparse QP at the solution ``x``, from
        the condensed QP's ``lam`` (DAQP's: the force and slack bounds, the floor rows, the rate
        rows; the same multipliers, elimination leaves them as they are).

        Notes
        -----
        The equality rows' multipliers follow from stationarity in the states, backwards from
        ``d_N`` (:func:`rhcflight.autopilot.condensed.costates`). Signs as OSQP's and DAQP's: < 0
        on an active lower bound.
        """
        N = self.N
        y = np.zeros(self._m)
        nv = 2 * N
        y[self._row_force:self._row_force + nv] = lam[:nv]
        y[self._row_slack:self._row_slack + N] = lam[nv:nv + N]
        lo, hi = lam[nv + N:nv + 2 * N], lam[nv + 2 * N:nv + 3 * N]
        y[self._row_rlo:self._row_rlo + N] = lo
        y[self._row_rhi:self._row_rhi + N] = hi
        if self._rate is not None:
            y[self._row_rate:self._row_rate + nv] = lam[nv + 3 * N:]
        # the floor rows act on d_{k+1}[0]
        mu, y[:6] = self._costates(Ad, x[:self._nx].reshape(N + 1, 6), self._qd, self.P_T, lo + hi)
        y[self._row_dyn:self._row_dyn + 6 * N] = mu.ravel()
        return y

    def _plan_cost(self, Zs: np.ndarray, Us: np.ndarray, Zr0: np.ndarray) -> np.ndarray:
        """The QP's objective evaluated on nonlinear rollouts ``Zs (..., N+1, 6)``, ``Us (..., N, 2)``."""
        d = Zs - Zr0
        if self.settings.angle_cost == "wrapped":
            d[..., 1:3] = wrap_angle(d[..., 1:3])
        v = Us - self._Ur
        tn = self.tuning
        s = self._floor_excess(Zs[..., 1:, 0])
        return (np.einsum("...ki,i,...ki->...", d[..., :-1, :], np.diag(self.Qd), d[..., :-1, :])
                + np.einsum("...ki,ij,...kj->...", v, self.Rd, v)
                + np.einsum("...i,ij,...j->...", d[..., -1, :], self.P_T, d[..., -1, :])
                + (tn.slack_weight * s + tn.slack_quadratic * s * s).sum(axis=-1))

    def _floor_excess(self, r: np.ndarray) -> np.ndarray:
        """How far predicted radii ``r`` lie outside the tightened floor, m (the QP's slack)."""
        p, margin = self.params, self.tuning.radius_margin
        return np.maximum(0.0, np.maximum(p.r_min + margin - r, r - p.r_max + margin))

    def _converge(self, Z, e0, Zr0, Ubar, u_fixed):
        """A new plan by SQP iterated to convergence, globalized for the long open-loop stretch.

        Single shooting: the nominal is always the nonlinear rollout of the planned forces, so
        the plan flown between updates has no defects; each QP step is taken with a backtracking
        line search (the best of steps 1, 1/2, 1/4, 1/8, batched in one rollout) on the objective
        evaluated on the rollout, and the iterations stop once no step lowers it or the forces
        move by less than ``sqp_tol``. Full steps alone diverge from far-off starts such as
        Example 2. The problem is not convex: it is solved from two starts and the better local
        optimum is kept. Warm, the starts are the previous plan shifted and the trim forces held;
        cold, the trim held and the saturated LQR closed loop (the paper seeds its first
        optimization with the LQR's forces). From Example 2's start the trim's local optimum turns
        the heading the long way round (+3 rad, the short way is -3): with continuous angle errors
        that leaves the heading a turn off the reference's, and the flight never converges.
        """
        if self._plan_U is None:
            starts = [Ubar, self._lqr_forces(Z, Zr0)]
        else:
            starts = [Ubar, np.tile(self._Ur, (self.N, 1))]
        best = None
        for U0 in starts:
            planned = self._descend(Z, e0, Zr0, U0, u_fixed)
            if isinstance(planned, str):
                return planned
            if best is None or planned[2] < best[2]:
                best = planned
        Zbar, Ubar, _ = best
        return Zbar, Ubar, float(self._floor_excess(Zbar[1:, 0]).max())

    def _descend(self, Z, e0, Zr0, Ubar, u_fixed):
        """Line-searched SQP from the forces ``Ubar``: ``(Zplan, Uplan, J)`` or OSQP's status."""
        Ubar = np.array(Ubar, dtype=float)
        if u_fixed is not None:
            Ubar[0] = u_fixed
        Zbar = rk4_rollout(Z, Ubar, self.h, self.params, self._r_floor, self._bias)
        J = float(self._plan_cost(Zbar, Ubar, Zr0))
        steps = _LINE_SEARCH[:, None, None]
        for _ in range(self.tuning.update_iterations):
            planned = self._solve_qp(Z, e0, Zr0, Zbar, Ubar, u_fixed)
            if isinstance(planned, str):
                return planned
            Utry = Ubar + steps * (planned[1] - Ubar)
            Ztry = rk4_rollout(Z, Utry, self.h, self.params, self._r_floor, self._bias)
            Jtry = self._plan_cost(Ztry, Utry, Zr0)
            i = int(np.argmin(Jtry))
            self._lap("linearize")
            if not Jtry[i] < J:
                break  # no step lowers the objective: converged (or stalled) here
            moved = float(np.abs(Utry[i] - Ubar).max())
            Zbar, Ubar, J = Ztry[i], Utry[i], float(Jtry[i])
            if moved <= self.tuning.sqp_tol:
                break
        return Zbar, Ubar, J

    def _branches(self, Zr0: np.ndarray, Zbar: np.ndarray):
        """The reference at the nodes on the angle branches of :attr:`settings.angle_cost`.

        Returns ``(Zr, c)``: ``Zr`` with node ``k``'s ``beta`` and ``theta`` moved by ``2 pi m_k``
        and the LTI model's constant ``c_k = -2 pi (m_{k+1} - m_k)`` (eq. 17 is 2 pi-periodic in
        the angles, so its linearization about any branch of the circle is the same ``Ad, Bd``).
        """
        if self.settings.angle_cost != "wrapped":
            return Zr0, None
        # Each node's reference angles on the 2 pi branch nearest the nominal plan's: every node
        # is scored on its wrapped error (the summary's metric), so a plan may let the beta error
        # pass -pi and meet the reference from the near side instead of chasing it round.
        d = Zbar[1:, 1:3] - Zr0[1:, 1:3]
        if np.abs(d).max() < np.pi:  # the common case: the whole plan on the first node's branch (m = 0)
            return Zr0, None
        m = np.rint(d * _INV_TWO_PI)
        if not m.any():
            return Zr0, None
        shift = np.zeros_like(Zr0)
        shift[1:, 1:3] = _TWO_PI * m
        return Zr0 + shift, -(shift[1:] - shift[:-1])

    def _set_bounds(self, lin, u_fixed=None) -> None:
        """This tick's bounds into ``_l``, ``_u`` but the initial error's: the defects, the first
        force (fixed, or the fans' range) and the rate limit."""
        N = self.N
        l, u = self._l, self._u
        dyn = slice(self._row_dyn, self._row_dyn + 6 * N)
        f0 = slice(self._row_force, self._row_force + 2)
        if u_fixed is not None:
            l[f0] = u[f0] = u_fixed - self._Ur
        else:
            l[f0], u[f0] = -self._Ur, self.params.f_max - self._Ur
        if self._rate is not None:
            r = self._row_rate
            if self._u_prev is None:  # nothing flown yet: no rate to limit
                l[r:r + 2], u[r:r + 2] = -np.inf, np.inf
            else:
                dv = self._u_prev - self._Ur
                l[r:r + 2], u[r:r + 2] = dv - self._rate, dv + self._rate
        c = lin[2]
        l[dyn] = u[dyn] = 0.0 if c is None else c.ravel()

    def _update(self) -> None:
        """Put this tick's bounds into OSQP (its matrix is in since :meth:`_stage`) and warm-start
        it (its multipliers are the last solve's, OSQP's or the hard solver's)."""
        # OSQP's infinity is 1e30 (the wrapper's clipping, done here into our own buffers)
        np.maximum(self._l, -_OSQP_INFTY, out=self._lb)
        np.minimum(self._u, _OSQP_INFTY, out=self._ub)
        ext = self._ext
        ext.update_data_vec(q=None, l=self._lb, u=self._ub)
        # after the matrix: a matrix update rescales, and the warm start is scaled by the new scaling
        ext.warm_start(self._x0, None)

    def _fallback(self, t: float, e0, status: str) -> ControlOutput:
        """Previous plan shifted while it lasts, then the saturated discrete LQR law."""
        p = self.params
        if self._plan_Z is not None:
            k = int(np.floor((t - self._plan_t0) / self.h + 1e-9))
            if 0 <= k < self.N:
                forces = self._plan_U[k].copy()
                self._u_prev = forces
                return ControlOutput(forces=forces, mode="fallback_plan", qp_status=status,
                                     plan=self._plan_Z, plan_forces=self._plan_U, qp_failed=True)
        if e0 is None:  # no usable state and no plan left: command the trim, clipped
            forces = np.clip(self._Ur, 0.0, p.f_max)
        else:
            forces = self._lqr_law(e0)
        self._u_prev = forces
        return ControlOutput(forces=forces, mode="fallback_lqr", qp_status=status, qp_failed=True)
