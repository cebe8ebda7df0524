"""The receding-horizon controller: a linear MPC that keeps the fan and floor constraints.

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

Where a plan commits to a way round (the first tick, a new circle, the first plan after a
fallback) the LTV controller scouts (:mod:`rhcflight.autopilot.scout`): candidate plans that
turn the heading and go round the obstacle each way, each refined by this QP, the best kept.

The QP's solver (``tuning.qp_solver``): by default the structured one
(:mod:`rhcflight.autopilot.riccati_qp`): an active set over the forces, each pass one Riccati
recursion, exact where no floor or fence row binds (nearly every tick), and an interior point
whose Newton steps are Riccati recursions where one does; OSQP stays selectable (``osqp``, and
``auto``'s with a force-rate limit) and is the reference the structured solver is tested against.
On OSQP, the rest of this paragraph: OSQP is capped at a few dozen iterations (a typical tick takes ~10): the few QPs it does not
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

from . import scout, sqp
from .condensed import condense, costates
from .control import ControlOutput, Mode, design_cost
from .hard_ticks import HardState
from .plan import NoPlan, Plan, StoredPlan
from .prediction import linearize_nodes, rk4_rollout
from rhcflight.common.reference import ReferenceCircle
from .rhc_qp import Laps, RhcQp, fence_rows, trim_rollout
from rhcflight.common.settings import ControllerSettings
from rhcflight.common.vehicle import wrap_angle_float

__all__ = ["RecedingHorizonController", "HardState"]

_TWO_PI = 2.0 * np.pi
_INV_TWO_PI = 1.0 / _TWO_PI


@dataclass(slots=True)
class _Prepared:
    """The next tick's QP but its initial state (:meth:`RecedingHorizonController.prepare`);
    read, never changed (not frozen: a frozen dataclass's ``__init__`` costs 3x, every tick)."""

    t: float  # the tick it is for, s (set_reference drops it: it is about the current reference)
    ref0: list  # the reference's angles (beta, theta) at node 0, on the predicted branches
    Zbar0: list  # node 0 of the nominal's angles: the predicted state's
    Zr: np.ndarray  # the reference nodes on the plan's branches
    lin: tuple  # (Ad, Bd, c) of the staged model
    u_fixed: np.ndarray | None
    seconds: float  # what preparing took (with a clock)
    phases: dict  # its linearize / update times (with a clock)

    def fits(self, t: float, Z: np.ndarray, e0: np.ndarray) -> bool:
        """The prepared QP is this tick's: the same time (a new reference drops it), and the
        measured state on the predicted angle branches (of the reference and of the plan; else
        its nodes would be a turn off the state's)."""
        # the very time (the caller computes it as the step's will be): a prepared QP is the
        # step's own one only then, so preparing ahead or not flies the same
        if t != self.t:
            return False
        # on floats (numpy scalars' arithmetic is ~5x slower)
        z, e, r, zb = Z[1:3].tolist(), e0[1:3].tolist(), self.ref0, self.Zbar0
        for j in (0, 1):
            if round((z[j] - e[j] - r[j]) * _INV_TWO_PI) or round((z[j] - zb[j]) * _INV_TWO_PI):
                return False
        return True


def _kernel_functions(kind: str, h: float, params) -> tuple:
    """``(linearize_nodes, condense, costates, fence_rows, rk4_rollout)``: compiled (loaded, or
    compiled, and called once here, ~0.3 s, so that the first tick does not pay it) or the numpy
    reference."""
    if kind != "compiled":
        return linearize_nodes, condense, costates, fence_rows, rk4_rollout
    from . import kernels  # numba: imported only where it is used

    kernels.linearize_nodes(np.ones((2, 6)), np.zeros((1, 2)), np.ones((2, 6)), np.zeros(2), h, params)
    kernels.condense(np.ones((1, 6, 6)), np.ones((1, 6, 2)), np.zeros((1, 6)), np.zeros(6))
    kernels.costates(np.ones((1, 6, 6)), np.ones((2, 6)), np.eye(6), np.eye(6), np.zeros((1, 6)))
    kernels.fence_rows(np.ones((2, 6)), np.ones((2, 6)), np.ones((1, 4)), 0.1, h, 0.0, 1.0)
    kernels.rk4_rollout(np.ones(6), np.zeros((1, 2)), h, params)
    return kernels.linearize_nodes, kernels.condense, kernels.costates, kernels.fence_rows, kernels.rk4_rollout


def _shift_function(kind: str):
    """The stored plan's interpolation: compiled (``kernels.shift_states``) or None (numpy's product)."""
    if kind != "compiled":
        return None
    from . import kernels

    return kernels.shift_states


class RecedingHorizonController:
    """Receding-horizon tracking of a reference circle; ``step(t, Z) -> ControlOutput``.

    It composes the tick's QP (:class:`~rhcflight.autopilot.rhc_qp.RhcQp`: the layout, OSQP, the
    hard solver and the hard-tick policy), the ``update_s`` scheme's SQP
    (:mod:`rhcflight.autopilot.sqp`) and the stored plan the next tick's nominal comes from.

    Parameters
    ----------
    circle : ReferenceCircle
    settings : ControllerSettings
        Horizon, prediction step, model, weights (or a gain K), rate limit, time budget; its
        ``tuning`` (:class:`~rhcflight.common.settings.RhcTuning`) the numerics.
    clock : callable, optional
        A clock (s) the caller lends for profiling; the controller never reads one itself. When
        given, ``phase_s`` holds the last tick's linearize / update / solve times (its
        preparation's included) and ``prepare``, the time of the preparation it used (0: none).
    """

    #: It builds each tick's QP ahead (:meth:`prepare`): an estimator moves its target there.
    PREPARES = True

    def __init__(self, circle: ReferenceCircle, settings: ControllerSettings, clock=None):
        if settings.controller != "rhc":
            raise ValueError(f"settings.controller={settings.controller!r}; the RHC needs 'rhc'")
        self.settings, self.tuning = settings, settings.tuning
        tuning = settings.tuning
        self.laps = Laps(clock)
        self.phase_s: dict[str, float] = {}
        self.params = circle.params
        self.N = settings.n_pred
        self.h = settings.dt_pred_s
        self.Q, self.R = design_cost(settings, circle)
        self.Qd, self.Rd = self.Q * self.h, self.R * self.h
        self.plan = StoredPlan(self.N, self.h, shift_fn=_shift_function(tuning.kernels))
        self._u_prev: np.ndarray | None = None
        self._e_prev: np.ndarray | None = None  # last initial error (continuous angle cost)
        self._replan = False  # set by a new circle: plan at the next tick, not at the next update
        self._prep: _Prepared | None = None  # the next tick's QP, built by prepare()
        self._scout = True  # the next plan commits to a way round: compare candidates (scout.py)
        self.scouted: dict | None = None  # what the last scouting saw
        self._scouted_at = -math.inf  # when it last scouted or checked the way round
        fns = _kernel_functions(tuning.kernels, self.h, self.params)
        self._set_path(circle)
        self.qp = RhcQp(circle, settings, tuning, self.Qd, self.Rd, fns, self.laps)
        self._ref0 = circle.state(0.0)

    # ------------------------------------------------------------------ what it tracks, how
    @property
    def circle(self) -> ReferenceCircle:
        return self.qp.circle

    @property
    def reference(self) -> ReferenceCircle:
        """The circle tracked (the error of the summary is taken against it)."""
        return self.qp.circle

    @property
    def K_d(self) -> np.ndarray:
        """The discrete LQR gain of the circle's linearization (the fallback's law)."""
        return self.qp.K_d

    @property
    def P_T(self) -> np.ndarray:
        """The terminal cost: the DARE solution of the discretized linearization."""
        return self.qp.P_T

    @property
    def lti(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Ad, Bd)``: the circle's discretized linearization (eq. 20)."""
        return self.qp.Ad_lti, self.qp.Bd_lti

    @property
    def hard_ticks(self) -> int:
        """QPs OSQP did not finish and the hard solver did."""
        return self.qp.hard_ticks

    def set_solver_limits(self, *, max_iter: int | None = None, time_budget_s: float | None = None) -> None:
        """Change OSQP's iteration cap or time budget (s) from the next solve on."""
        self.qp.set_solver_limits(max_iter=max_iter, time_budget_s=time_budget_s)

    def applied(self, t: float, forces) -> None:
        """The forces really applied from ``t`` on: the plans do not need them."""

    def _set_path(self, circle: ReferenceCircle) -> None:
        self._e_prev = None  # a new path: the continuous error starts again from its wrapped value
        self._rate_dir = np.array([0.0, circle.xi, circle.xi, 0.0, 0.0, 0.0])
        self._node_offsets = np.outer(self.h * np.arange(self.N + 1), self._rate_dir)

    def set_reference(self, circle: ReferenceCircle) -> None:
        """Track ``circle`` from the next step on; the stored plan stays the nominal."""
        qp, c = self.qp, self.qp.circle
        self._prep = None  # prepared about the old reference
        if circle.same_path(c):
            # Only the phase moved (fleet alignment does this every tick) or the bias (the
            # estimator, every tick): the nominal model and terminal cost stay; the error is taken
            # against the new point, the forces about the new trim, and the predictions add the
            # bias. (The LTI model and P_T stay the unbiased circle's: the bias is small, and the
            # LTV model relinearizes along the biased predictions anyway.)
            if circle.accel_bias == c.accel_bias:
                qp.circle = circle
            else:
                qp.set_trim(circle)
            self._ref0 = circle.state(0.0)
            return
        self._set_path(circle)
        qp.set_circle(circle)
        self._ref0 = circle.state(0.0)
        self._replan = True  # a new circle takes effect at the next tick, even between updates
        self._scout = True
        qp.reload()

    # ------------------------------------------------------------------ nominals
    def _nominal(self, t: float, Z: np.ndarray):
        """The previous plan shifted to this tick's nodes (or, cold, the trim held from ``Z``)."""
        return trim_rollout(self.qp, Z) if self.plan.empty else self.plan.nominal(t, Z)

    # ------------------------------------------------------------------ errors
    def error(self, Z: np.ndarray, t: float) -> np.ndarray:
        """The error of ``Z`` at ``t`` that a plan starts from: wrapped to ``(-pi, pi]``, or
        (``continuous``) on the branch of the last initial error."""
        # tracking_error(Z, circle, t) without circle.state, on floats (the arrays' operations, 3x cheaper)
        z, r, (_, b, th, _, _, _) = Z.tolist(), self._ref0.tolist(), self._rate_dir.tolist()
        e1, e2 = wrap_angle_float(z[1] - (r[1] + t * b)), wrap_angle_float(z[2] - (r[2] + t * th))
        if self.settings.angle_cost == "continuous" and self._e_prev is not None:
            # The unwrapped error of a continuous flight: angles move far less than pi per tick.
            p1, p2 = self._e_prev[1:3].tolist()
            e1, e2 = e1 + _TWO_PI * round((p1 - e1) / _TWO_PI), e2 + _TWO_PI * round((p2 - e2) / _TWO_PI)
        return np.array([z[0] - r[0], e1, e2, z[3] - r[3], z[4] - r[4], z[5] - r[5]])

    def _continuity_force(self, e0: np.ndarray) -> np.ndarray:
        """The force a new plan must start with (``force_continuity``): the one applied when the
        update comes; before anything was flown, the saturated discrete LQR force, as the paper
        sets "the initial force values in the first optimization to be approximately equal to the
        initial values of the LQR forces"."""
        return self._u_prev if self._u_prev is not None else self.qp.lqr_law(e0)

    # ------------------------------------------------------------------ a tick
    def step(self, t: float, Z) -> ControlOutput:
        """Plan from the polar state ``Z`` measured at time ``t``; return the first move.

        With ``update_s`` set, a new plan is made only every ``update_s`` seconds (by the
        line-searched SQP of :mod:`rhcflight.autopilot.sqp`); the ticks in between fly the stored
        plan's piecewise-constant forces.
        """
        Z = np.asarray(Z, dtype=float)
        if Z.shape != (6,):
            raise ValueError(f"state has shape {Z.shape}; the polar state has shape (6,)")
        if not (all(map(math.isfinite, Z.tolist())) and math.isfinite(t)):  # (on floats: every tick)
            # A NaN never reaches the solver: fly the fallback instead.
            return self._fallback(t, None, "non-finite state")
        # Every tick, the held ones too: the continuous error is unwrapped against the last one,
        # and between updates the angles move by more than pi (Example 2's heading turns ~3 rad
        # in its first second; unwrapped once a second, the error fell on the wrong turn).
        e0 = self._e_prev = self.error(Z, t)
        held = self._held(t)
        if held is not None:
            return held
        prep = self._prep
        fits = prep is not None and prep.fits(t, Z, e0)
        if not fits:
            self.prepare(t)  # not prepared (or for another tick): prepared now, as the caller would have
            prep = self._prep
            fits = prep is not None and prep.fits(t, Z, e0)
        self._prep = None
        laps = self.laps
        if laps.clock:
            self.phase_s = {"linearize": 0.0, "update": 0.0, "solve": 0.0, "prepare": 0.0}
            laps.start(self.phase_s)
        may_hold = self.settings.update_s is None
        if fits and not self._scouting():
            if laps.clock:  # the tick's phases: its preparation's and its own
                self.phase_s.update(prepare=prep.seconds, linearize=prep.phases["linearize"],
                                    update=prep.phases["update"])
            planned = self.qp.finish(Z, e0, prep.Zr, prep.lin, prep.u_fixed, may_hold)
            return self._adopt(t, planned, e0)
        Zr0 = (Z - e0) + self._node_offsets
        Zbar, Ubar = self._nominal(t, Z)
        u_fixed = self._continuity_force(e0) if self.settings.force_continuity else None
        ltv = self.settings.model == "ltv"
        if ltv and not may_hold:
            planned = sqp.converge(self._problem(), Z, e0, Zr0, Ubar, u_fixed, self.plan.U, laps.lap)
        elif self._scouting():
            self._scout, self._scouted_at, tn = False, t, self.tuning
            planned, self.scouted = scout.scout(self._problem(), self.qp.K_d, Z, e0, Zr0, u_fixed,
                                                None if self.plan.empty else Ubar, tn.cold_iterations)
        else:
            iterations = self.tuning.cold_iterations if (ltv and self.plan.empty) else 1
            for _ in range(iterations):  # one real-time iteration per tick once warm
                planned = self._solve_qp(Z, e0, Zr0, Zbar, Ubar, u_fixed)
                if not planned.ok:
                    break
                Zbar, Ubar = planned.Z, planned.U
        return self._adopt(t, planned, e0)

    def _scouting(self) -> bool:
        """This tick compares candidate plans (scout.py); not with a time budget (real time)."""
        st = self.settings
        return self._scout and self.tuning.scout == "on" and st.model == "ltv" and st.time_budget_s is None

    def _check_way_round(self, t: float, planned: Plan, e0) -> None:
        """Every ``scout_period_s``: a plan far above the CLF's prediction scouts next tick."""
        tn = self.tuning
        if tn.scout == "on" and tn.scout_ratio is not None and t - self._scouted_at >= tn.scout_period_s - 1e-9:
            self._scouted_at, Zr = t, (planned.Z[0] - e0) + self._node_offsets
            self._scout = scout.far_from_the_clf(planned, Zr, self.Qd, self.Rd, self.qp.P_T, self.qp.Ur, tn.scout_ratio)

    def _solve_qp(self, Z, e0, Zr0, Zbar, Ubar, u_fixed) -> Plan | NoPlan:
        """One QP about the nominal ``(Zbar, Ubar)``."""
        Zr, lin = self.qp.stage(Zr0, Zbar, Ubar, u_fixed, self._u_prev)
        return self.qp.finish(Z, e0, Zr, lin, u_fixed, self.settings.update_s is None)

    def _problem(self) -> sqp.PlanProblem:
        qp, tn = self.qp, self.tuning
        return sqp.PlanProblem(self.N, self.h, self.params, qp.r_floor, qp.bias, self.Qd, self.Rd, qp.P_T, qp.Ur,
                               tn.slack_weight, tn.slack_quadratic, tn.radius_margin,
                               self.settings.angle_cost == "wrapped", tn.update_iterations, tn.sqp_tol,
                               self._solve_qp, qp.lqr_law, self.settings.keepouts, self.settings.inclusion, qp.f_hi,
                               qp.rollout_fn)

    def _held(self, t: float) -> ControlOutput | None:
        """Between updates (``update_s``), the stored plan's force for the interval ``t`` is in."""
        update_s, plan = self.settings.update_s, self.plan
        if update_s is None or plan.empty:
            return None
        if self._replan or t - plan.t0 >= update_s - 1e-9:
            self._replan = False
            return None
        k = plan.interval(t)
        if k is None:
            return None
        forces = plan.U[k].copy()
        self._u_prev = forces
        return ControlOutput(forces=forces, mode=Mode.RHC, qp_status="plan held", slack=plan.slack,
                             plan=plan.Z, plan_forces=plan.U, hold=self.qp.policy.state.value)

    def _adopt(self, t: float, planned: Plan | NoPlan, e0) -> ControlOutput:
        """The plan made at ``t`` stored and its first move returned (or the fallback's)."""
        if not planned.ok:
            return self._fallback(t, e0, planned.status)
        Zbar, Ubar, slack = planned
        self.plan.store(t, planned)
        self._check_way_round(t, planned, e0)
        forces = Ubar[0].copy()
        self._u_prev = forces
        s = self.qp.solved
        return ControlOutput.solved(forces, slack, Zbar, Ubar, s.solver, s.iterations, s.hard, self.qp.policy.state.value)

    def prepare(self, t: float) -> None:
        """Build the QP of the tick at ``t`` but its initial state (the preparation phase).

        Only after a plan made each tick (not between ``update_s`` updates, nor before the
        first plan); the next :meth:`step` uses it if its time is ``t``, the reference has not
        changed and the state lies on the predicted angle branches, and else builds its QP
        itself. The result of a flight does not depend on whether the caller prepares (to
        rounding, ~1e-13 N: tests/test_rhc.py): a step that finds nothing prepared for it
        prepares first (and goes unprepared only when the state is off the predicted branches).

        The nominal is the last plan shifted to ``t``'s nodes, its predicted state ``Zbar_0`` node
        0's linearization point (the initial-value embedding; ``d_0 = e(t)`` still holds exactly).
        """
        self._prep = None
        if self.plan.empty or self.settings.update_s is not None:
            return
        laps = self.laps
        if laps.clock:
            c0 = laps.clock()
            laps.start({"linearize": 0.0, "update": 0.0, "solve": 0.0})
        Zbar, Ubar = self.plan.shifted(t)
        e = self.error(Zbar[0], t)  # the predicted state's (the last initial error stays the last)
        Zr0 = (Zbar[0] - e) + self._node_offsets
        u_fixed = self._continuity_force(e) if self.settings.force_continuity else None
        Zr, lin = self.qp.stage(Zr0, Zbar, Ubar, u_fixed, self._u_prev)
        seconds = laps.clock() - c0 if laps.clock else 0.0
        self._prep = _Prepared(t, Zr0[0, 1:3].tolist(), Zbar[0, 1:3].tolist(), Zr, lin, u_fixed, seconds,
                               laps.phases if laps.clock else {})

    @property
    def prepared_for(self) -> float | None:
        """The tick time the QP prepared ahead is for (None: nothing prepared)."""
        return self._prep.t if self._prep is not None else None

    def _fallback(self, t: float, e0, status: str) -> ControlOutput:
        """Previous plan shifted while it lasts, then the saturated discrete LQR law."""
        plan = self.plan
        self._scout = True  # the next plan starts afresh
        hold = self.qp.policy.state.value
        k = plan.interval(t)
        if k is not None:
            forces = plan.U[k].copy()
            self._u_prev = forces
            return ControlOutput(forces=forces, mode=Mode.FALLBACK_PLAN, qp_status=status, plan=plan.Z,
                                 plan_forces=plan.U, qp_failed=True, hold=hold)
        if e0 is None:  # no usable state and no plan left: command the trim, clipped
            forces = np.clip(self.qp.Ur, 0.0, self.qp.f_hi)
        else:
            forces = self.qp.lqr_law(e0)
        self._u_prev = forces
        return ControlOutput(forces=forces, mode=Mode.FALLBACK_LQR, qp_status=status, qp_failed=True, hold=hold)
