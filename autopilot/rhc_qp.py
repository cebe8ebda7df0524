"""One tick's QP of the RHC, from a nominal to a plan: its model, its bounds, which solver, the plan.

Pure. :class:`RhcQp` holds what the QP is made of for the current circle (the LTI model, the
discrete LQR gain and its Riccati terminal cost ``P_T``, the trim, the bias, the hard solver) and
composes :class:`~rhcflight.autopilot.qp_layout.QpLayout` (the rows and bounds), the structured
solver :class:`~rhcflight.autopilot.riccati_qp.RiccatiQp` (``qp_solver`` riccati or auto; then no
OSQP is set up), or :class:`~rhcflight.autopilot.qp_solvers.OsqpBackend`, and
:class:`~rhcflight.autopilot.qp_solvers.HardSolver` (the solvers) and
:class:`~rhcflight.autopilot.hard_ticks.HardTickPolicy` (which of them takes each QP). A QP is
staged (:meth:`RhcQp.stage`: the reference on its angle branches, the model linearized along the
nominal, the warm start, the bounds, OSQP's matrix) and then solved for an initial error
(:meth:`RhcQp.finish`); the controller's preparation phase stages the next tick's QP ahead.
"""

from __future__ import annotations

import math

import numpy as np

from .hard_ticks import HardTickPolicy
from .plan import NoPlan, Plan
from .prediction import lti_model
from .qp_layout import QpLayout
from .qp_solvers import HardSolver, OsqpBackend
from rhcflight.common.reference import ReferenceCircle
from .synthesis import dlqr

__all__ = ["RhcQp", "Laps", "Solved", "fence_rows", "angle_branches", "trim_rollout"]

_TWO_PI = 2.0 * np.pi
_INV_TWO_PI = 1.0 / _TWO_PI
#: A fence's rows are in the QP at the nodes where the nominal plan passes within this of it, m
#: (a tick's plan moves a few centimetres off the last; the cold plan's scouting and the SQP's
#: line search count every fence on the rollouts: sqp.floor_excess).
FENCE_ACTIVE_M = 0.3


class Laps:
    """The tick's phase times (linearize, update, solve, prepare), read from a clock the caller
    lends (no clock: nothing is timed)."""

    def __init__(self, clock=None):
        self.clock = clock
        self.phases: dict[str, float] = {}
        self._t = 0.0

    def start(self, phases: dict) -> None:
        if self.clock:
            self.phases, self._t = phases, self.clock()

    def lap(self, phase: str) -> None:
        if self.clock:
            now = self.clock()
            self.phases[phase] += now - self._t
            self._t = now


class Solved:
    """How the last QP was solved (the tick's :class:`~rhcflight.autopilot.control.ControlOutput`
    reports it): ``solver`` ("riccati", "ipm", "osqp", "daqp", None: not solved), its
    ``iterations`` (the active set's passes, the interior point's or OSQP's; 0: none ran),
    ``hard``: the hard solver took it."""

    __slots__ = ("solver", "iterations", "hard")

    def __init__(self):
        self.solver, self.iterations, self.hard = None, 0, False


def fence_rows(Zbar, Zr, fences, r_floor: float, h: float, margin: float, active: float):
    """The fences' rows about the nominal: ``(grad, lo)`` of ``grad . (d_k[0], d_k[1]) + s_k >=
    lo`` for nodes 1..N (:meth:`QpLayout.set_fences`), ``fences`` rows ``(x, y, R, sign)``.

    Notes
    -----
    The clearance ``g = sign (|p - c| - R)`` of the node's position ``p = r (cos beta, sin
    beta)`` linearized about the nominal's ``(r, beta)``: ``g(Zbar) + grad g . (d - dbar) >=
    margin - s`` with ``dbar = Zbar - Zr``, ``grad g = sign n . (dp/dr, dp/dbeta)``, ``n`` the
    unit vector from the centre. The disc is convex, so in the plane the linearization is a
    half-plane tangent to the grown disc: a plan that keeps it keeps the disc to first order
    in ``beta`` (the next tick relinearizes). The plan is kept at its nodes: between two, the
    path (about a chord of ``|v| h``) cuts into a keep-out of radius ``R`` by up to ``(|v| h)^2 /
    (8 R)``, its sagitta, so a keep-out's margin grows by it (4.8 mm into a 0.3 m disc at 1 m/s
    without); a chord stays inside the inclusion circle. A fence the nominal passes farther
    than ``active`` from is not a row this tick (``lo = -inf``: OSQP treats an unbounded row as
    free): its rows kept inactive took OSQP twice the iterations, 107 of 1500 QPs over its cap,
    with two discs off Example 2's path. ``rhcflight.autopilot.kernels.fence_rows`` is the
    compiled twin.
    """
    Zb = Zbar[1:]
    r, beta = np.maximum(Zb[:, 0], r_floor), Zb[:, 1]
    cb, sb = np.cos(beta), np.sin(beta)
    cx, cy, rad, sign = (fences[:, j:j + 1] for j in range(4))
    pc = cx * cb + cy * sb  # the centre along the node's radial direction, (F, N)
    D = np.sqrt(np.maximum(r * r - 2.0 * r * pc + (cx * cx + cy * cy), 1e-18))  # |p - c|
    k = sign / D
    grad = np.empty((len(fences), len(Zb), 2))
    np.multiply(k, r - pc, out=grad[..., 0])
    np.multiply(k * r, cx * sb - cy * cb, out=grad[..., 1])
    g = sign * (D - rad)
    chord2 = (Zb[:, 3] ** 2 + (r * Zb[:, 4]) ** 2) * (h * h)
    sag = np.where(sign > 0, chord2 * (1.0 / (8.0 * rad)), 0.0)
    lo = (margin - g) + sag + grad[..., 0] * (Zb[:, 0] - Zr[1:, 0]) + grad[..., 1] * (Zb[:, 1] - Zr[1:, 1])
    lo[g > active] = -np.inf
    return grad, lo


def angle_branches(angle_cost: str, Zr0: np.ndarray, Zbar: np.ndarray, gap=None):
    """The reference at the nodes on the angle branches of ``angle_cost`` (``settings.angle_cost``).

    Returns ``(Zr, c)``: ``Zr`` with node ``k``'s ``beta`` and ``theta`` moved by ``2 pi m_k``
    and the LTI model's constant ``c_k = -2 pi (m_{k+1} - m_k)`` (eq. 17 is 2 pi-periodic in
    the angles, so its linearization about any branch of the circle is the same ``Ad, Bd``).
    ``gap(Zbar, Zr0)``: the largest angle gap at nodes 1..N, compiled
    (:func:`rhcflight.autopilot.kernels.angle_gap`; None: numpy's).
    """
    if angle_cost != "wrapped":
        return Zr0, None
    if gap is not None and gap(Zbar, Zr0) < np.pi:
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


def trim_rollout(qp: "RhcQp", Z: np.ndarray):
    """A cold start's nominal ``(Zbar, Ubar)`` for ``qp``: the trim forces held from the
    measured state ``Z``.

    Unlike the reference itself, it is a trajectory of eq. 17 that starts where the vehicle is
    (the LTI plan of a far-off start may cut through r = 0, where eq. 17 is singular).
    Sequential over the horizon (no Jacobians), but only on the first tick.
    """
    Ubar = np.tile(qp.Ur, (qp.N, 1))
    return qp.rollout_fn(Z, Ubar, qp.h, qp.params, qp.r_floor, qp.bias), Ubar


class _TickBounds:
    """:class:`RhcQp`'s fans' and floor's bounds: moved by the estimator every tick (the fans' limits
    and the trim, the floor about a target's radius), written to the solver once, lazily."""

    def set_fan_limits(self, f_hi) -> None:
        """Each fan's largest force in the plans from the next tick on, N (``f_max`` times the
        joint filter's estimated gain: the forces the plans use are those the fans give)."""
        try:  # on floats: every tick
            a, b = float(f_hi[0]), float(f_hi[1])
            ok = len(f_hi) == 2 and 0.0 < a < math.inf and 0.0 < b < math.inf
        except (TypeError, ValueError, IndexError):
            ok = False
        if not ok:
            raise ValueError(f"fan limits {f_hi!r} must be two finite forces > 0 N")
        if a != self.f_hi[0] or b != self.f_hi[1]:
            self.f_hi = np.array([a, b])
            self._set_bounds(trim=True, floor=False)

    def set_trim(self, circle: ReferenceCircle) -> None:
        """The circle's phase, bias and trim: the trim the forces are taken about, the force
        bounds in those terms, and the bias the predictions add."""
        self.circle = circle
        self.Ur = np.array(circle.trim_forces)
        self.bias = np.asarray(circle.accel_bias, dtype=float) if circle.biased else None
        # the floor as radius-error bounds about this circle's radius (a steady-state target may
        # sit off the commanded radius on the same path: autopilot/target.py)
        floor = circle.rho != self._floor_rho
        self._floor_rho = circle.rho
        self._set_bounds(trim=True, floor=floor)

    def _set_bounds(self, *, trim: bool, floor: bool) -> None:
        """The fans' bounds about the trim and the floor's moved: written once, at the next
        :meth:`stage` or :meth:`finish` (the estimator moves both every tick, the fans' twice:
        their limits and the trim)."""
        self._pending = (self._pending[0] or trim, self._pending[1] or floor)

    def _flush_bounds(self) -> None:
        if self._pending != (False, False):
            self._write_bounds(*self._pending)
            self._pending = (False, False)

    def _write_bounds(self, trim: bool, floor: bool, layout: bool = False) -> None:
        """Those bounds in the solver's rows: the structured solver's (OSQP's layout marked stale:
        only the hard solver reads it, ``layout``), or OSQP's."""
        p, m, rho, rq = self.params, self.tuning.radius_margin, self._floor_rho, self.riccati
        lay = self.layout if (rq is None or layout) else rq
        if trim:
            lay.set_trim(self.Ur, self.f_hi)
        if floor:
            lay.set_floor(p.r_min + m - rho, p.r_max - m - rho)
        self._layout_stale = rq is not None and not layout


class RhcQp(_TickBounds):
    """The RHC's QP for ``settings`` (see the module docstring).

    Parameters
    ----------
    circle : ReferenceCircle
    settings : ControllerSettings
    tuning : RhcTuning
    Qd, Rd : ndarray
        The stage weights over a prediction step.
    kernels : tuple
        ``(linearize_nodes, condense, costates, fence_rows)``: compiled or the numpy references.
    laps : Laps
    """

    def __init__(self, circle: ReferenceCircle, settings, tuning, Qd, Rd, kernels, laps: Laps):
        self.settings, self.tuning, self.Qd, self.Rd = settings, tuning, Qd, Rd
        self.params = circle.params
        # each fan's largest force in the plans: f_max, or what a damaged fan gives (set_fan_limits)
        self.f_hi = np.full(2, circle.params.f_max)
        self.N, self.h = settings.n_pred, settings.dt_pred_s
        self.rate = settings.force_rate_limit
        self._linearize_nodes, self._condense, self._costates, self._fence_fn, self.rollout_fn = kernels
        self.laps = laps
        self.r_floor = 0.5 * circle.params.r_min  # eq. 17 is singular at r = 0 (1/r terms): no closer
        Qd = np.asarray(Qd, dtype=float)
        # the fences (common/fences.py): each keep-out's and the inclusion circle's (x, y, R, sign),
        # sign +1 to stay out of the disc, -1 to stay in
        self.fences = np.array([(x, y, r, 1.0) for x, y, r in settings.keepouts]
                               + ([(*settings.inclusion, -1.0)] if settings.inclusion is not None else []),
                               dtype=float).reshape(-1, 4)
        self.layout = QpLayout(self.N, self.rate is not None, full_q=bool(np.any(Qd != np.diag(np.diag(Qd)))),
                               n_fence=len(self.fences))
        #: the structured solver (qp_solver riccati, or auto without a rate limit), else None: OSQP
        self.riccati, self._gap = None, None
        if tuning.qp_solver == "riccati" or (tuning.qp_solver == "auto" and self.rate is None):
            from . import kernels  # the compiled loops (the solver has no numpy twin: OSQP is its reference)
            from .riccati_qp import RiccatiQp

            self._plan_fn, self._gap = kernels.plan_of, kernels.angle_gap  # compiled glue (this solver's path)
            self.riccati = RiccatiQp(self.N, len(self.fences), Qd, Rd, np.eye(6), tuning.slack_weight,
                                     tuning.slack_quadratic, tuning.ipm_tol, tuning.ipm_max_iter, kernels)
        self._zero_c = np.zeros((self.N, 6))
        self._tick_rows = (None, None, None)  # the staged QP's defects, fixed first move, last force
        self._nominal = None  # its nominal (Zbar, Ubar, Zr): the interior point's start
        self._layout_stale = False  # the layout's trim and floor behind the structured solver's
        self._pending = (False, False)  # the fans' and the floor's bounds moved, not yet written

        self.set_circle(circle)
        lay = self.layout
        if lay.n_fence:
            # the fences' rows along the reference before OSQP's set-up, so that its scaling (at
            # set-up) sees values like the ticks' rather than zeros (measured: the same iterations
            # either way, the flights equal to 1e-9)
            Zr = circle.state(self.h * np.arange(self.N + 1))
            lay.set_fences(*self._fence_rows(Zr, Zr))
        self.osqp = None
        if self.riccati is None:
            q = np.zeros(lay.n)
            q[lay.nx + lay.nu:] = tuning.slack_weight
            self.osqp = OsqpBackend(lay, self._P_values(), lay.A_values(self.Ad_lti, self.Bd_lti), q,
                                    max_iter=tuning.max_iter, eps_abs=tuning.eps_abs, eps_rel=tuning.eps_rel,
                                    check_termination=tuning.check_termination, scaling=tuning.scaling,
                                    time_limit=settings.time_budget_s)
        self.x0 = np.zeros(lay.n)  # the warm start: the nominal as errors, no slack
        # its errors and force errors as (N + 1, 6), (N, 2) views (the structured solver's buffers)
        self._XU = (self.x0[:lay.nx].reshape(self.N + 1, 6), self.x0[lay.nx:lay.nx + lay.nu].reshape(self.N, 2))
        self.policy = HardTickPolicy(tuning.hard_hold, tuning.hard_hold_max, tuning.retry_iter)
        self.solved = Solved()
        self.hard_ticks = 0  # QPs OSQP did not finish and the hard solver did
        # a time budget is OSQP's (its own timer): a tick may skip OSQP only when there is none
        self.budgeted = settings.time_budget_s is not None

    # ------------------------------------------------------------------ the circle
    def set_circle(self, circle: ReferenceCircle) -> None:
        """A new path: its LTI model, the discrete LQR and ``P_T``, the hard solver, the bounds."""
        if circle.params != self.params:
            raise ValueError("a new reference must be for the same vehicle parameters")
        self.Ad_lti, self.Bd_lti = lti_model(circle, self.h)
        tn = self.tuning
        self.K_d, P_T = dlqr(self.Ad_lti, self.Bd_lti, self.Qd, self.Rd)
        self.P_T = P_T * tn.terminal_scale
        if self.riccati is not None:
            self.riccati.set_terminal(self.P_T)
            # the LTI model as every node's (the compiled solver takes C-ordered arrays)
            self._lti_nodes = (np.ascontiguousarray(np.broadcast_to(self.Ad_lti, (self.N, 6, 6))),
                               np.ascontiguousarray(np.broadcast_to(self.Bd_lti, (self.N, 6, 2))))
        self.hard = (HardSolver(self.layout, self.Qd, self.Rd, self.P_T, tn.slack_weight, tn.slack_quadratic,
                                self._condense, self._costates) if tn.hard_solver == "daqp" else None)
        lay, p = self.layout, self.params
        lay.l[:] = 0.0  # every row but the circle's is the tick's (set_tick, set_initial)
        lay.u[:] = 0.0
        self._floor_rho = None
        self.set_trim(circle)
        self._flush_bounds()  # OSQP's set-up and reload read them
        if self.rate is not None:
            lay.set_rate_steps(self.rate * self.h / self.settings.tick_s)

    def set_solver_limits(self, *, max_iter: int | None = None, time_budget_s: float | None = None) -> None:
        """Change OSQP's iteration cap or time budget (s) from the next solve on."""
        if max_iter is not None and int(max_iter) < 1:
            raise ValueError(f"max_iter={max_iter} must be >= 1")
        if time_budget_s is not None:
            if not (np.isfinite(time_budget_s) and time_budget_s > 0):
                raise ValueError(f"time_budget_s={time_budget_s} s must be finite and > 0")
            self.budgeted = True
        if self.osqp is not None:  # the structured solver's time is bounded by its iteration caps
            self.osqp.set_limits(max_iter=max_iter, time_limit=time_budget_s)

    def reload(self) -> None:
        """OSQP told of a new circle's cost and bounds (and of its LTI model)."""
        lay = self.layout
        if self.osqp is None:
            return  # the structured solver reads them at each solve
        self.osqp.update_cost(lay.P_osqp(self._P_values()), lay.l, lay.u)
        if self.settings.model == "lti":
            self.osqp.update_constraints(lay.A_osqp(lay.A_values(self.Ad_lti, self.Bd_lti)))

    def _P_values(self) -> np.ndarray:
        return self.layout.P_values(self.Qd, self.Rd, self.P_T, self.tuning.slack_quadratic)

    def lqr_law(self, e: np.ndarray) -> np.ndarray:
        """The saturated discrete LQR force for the error ``e``."""
        return np.clip(self.Ur + self.K_d @ e, 0.0, self.f_hi)

    # ------------------------------------------------------------------ a QP
    def branches(self, Zr0: np.ndarray, Zbar: np.ndarray):
        """:func:`angle_branches` for this QP's ``angle_cost``."""
        return angle_branches(self.settings.angle_cost, Zr0, Zbar)

    def stage(self, Zr0, Zbar, Ubar, u_fixed, u_prev):
        """The QP about the nominal ``(Zbar, Ubar)`` but its initial state: returns the reference
        nodes ``Zr`` on their branches and the model ``lin`` = ``(Ad, Bd, c)`` (LTV: one per
        node; LTI: ``(None, None, c)``); the warm start, the bounds and OSQP's matrix are set."""
        self._flush_bounds()
        ltv = self.settings.model == "ltv"
        Zr, lti_c = angle_branches(self.settings.angle_cost, Zr0, Zbar, self._gap)
        lin = (self._linearize_nodes(Zbar, Ubar, Zr, self.Ur, self.h, self.params, self.bias, self.r_floor)
               if ltv else (None, None, lti_c))
        lay, x0, rq = self.layout, self.x0, self.riccati
        if rq is None:
            np.subtract(Zbar, Zr, out=x0[:lay.nx].reshape(-1, 6))
            np.subtract(Ubar, self.Ur, out=x0[lay.nx:lay.nx + lay.nu].reshape(-1, 2))
        self.laps.lap("linearize")
        if rq is not None:  # the structured solver's rows; OSQP's layout only if the hard solver runs
            self._tick_rows, self._nominal = (lin[2], u_fixed, u_prev), (Zbar, Ubar, Zr)
            rq.set_tick(u_fixed, self.Ur, self.rate, u_prev)
            if lay.n_fence:
                rows = self._fence_rows(Zbar, Zr)
                lay.set_fences(*rows)
                rq.set_fences(*rows)
            if lin[0] is None:  # LTI: every node's model, once per circle (the loops take C-ordered arrays)
                lin = (*self._lti_nodes, lin[2] if lin[2] is not None else self._zero_c)
            elif lin[2] is None:
                lin = (lin[0], lin[1], self._zero_c)
            rq.factor(*lin)  # the Riccati recursion ahead: the feedback is then a forward pass
            self.laps.lap("update")
            return Zr, lin
        lay.set_tick(lin[2], self.Ur, self.f_hi, u_fixed, self.rate, u_prev)
        if lay.n_fence:
            lay.set_fences(*self._fence_rows(Zbar, Zr))
        if lin[0] is not None:  # LTV: the model's values change per tick (LTI: never, but for the fences')
            self.osqp.update_model(lay.A_x(lin[0], lin[1]))
        elif lay.n_fence:
            self.osqp.update_model(lay.A_x(self.Ad_lti, self.Bd_lti))
        self.laps.lap("update")
        return Zr, lin

    def _fence_rows(self, Zbar, Zr):
        """The fences' rows about the nominal (:func:`fence_rows`, compiled or the reference)."""
        return self._fence_fn(Zbar, Zr, self.fences, self.r_floor, self.h, self.tuning.radius_margin, FENCE_ACTIVE_M)


    def finish(self, Z, e0, Zr, lin, u_fixed, may_hold: bool) -> Plan | NoPlan:
        """The staged QP with ``d_0 = e0``, solved (the hard-tick policy says by which solver);
        ``may_hold``: this QP may skip OSQP (a per-tick plan)."""
        self._flush_bounds()  # bounds moved since the stage (a target that kept the tick's trim)
        s, policy = self.solved, self.policy
        s.solver, s.iterations, s.hard = None, 0, False
        if self.riccati is not None:  # (it sets d_0 itself; OSQP's layout only for the hard solver)
            return self._finish_riccati(Z, e0, Zr, lin, u_fixed)
        self.layout.set_initial(e0)
        self.x0[:6] = e0
        if policy.route(may_hold and not self.budgeted):
            # a hard stretch: this tick goes to the hard solver at once (OSQP would spend its
            # whole iteration cap first, half of such a tick)
            x = self._solve_hard(e0, lin)
            self.laps.lap("solve")
            if x is not None:
                self.hard_ticks += 1
                policy.held_solved()
                s.solver, s.hard = "daqp", True
                return self._plan_of(x, Z, Zr, u_fixed)
        self.osqp.update_bounds(self.x0)
        self.laps.lap("update")
        res = self.osqp.solve(policy.osqp_started(self.osqp.max_iter))
        self.laps.lap("solve")
        s.solver, s.iterations = "osqp", res.iterations
        x = res.x
        if not res.ok:
            x = self._solve_hard(e0, lin) if (self.hard is not None and res.hard) else None
            self.laps.lap("solve")
            if x is None:
                s.solver = None
                return NoPlan(res.status)
            self.hard_ticks += 1
            policy.hard_solved_after_osqp()
            s.solver, s.hard = "daqp", True
        return self._plan_of(x, Z, Zr, u_fixed)

    def _finish_riccati(self, Z, e0, Zr, lin, u_fixed) -> Plan | NoPlan:
        """The staged QP on the structured solver (into ``x0``'s buffers; its interior point from
        the staged nominal); what it does not solve, the hard solver, if any (not under a time
        budget). ``lin`` holds every node's model (stage made it so)."""
        lay, rq, s = self.layout, self.riccati, self.solved
        X, U = self._XU
        out = rq.solve(*lin, e0, X, U, warm=self._warm_start)
        self.laps.lap("solve")
        if out is not None:
            s.solver, s.iterations = ("ipm", rq.iterations) if rq.iterations else ("riccati", rq.passes)
            Zplan, Uplan, slack = self._plan_fn(Zr, out[0], np.ascontiguousarray(Z, dtype=float), self.Ur, out[1],
                                               self.f_hi, out[2])  # _plan's arithmetic, compiled
            if u_fixed is not None:
                Uplan[0] = u_fixed
            return Plan(Zplan, Uplan, slack)
        x = None
        if self.hard is not None and not self.budgeted:  # the condensed QP's bounds in OSQP's layout first
            self._write_bounds(self._layout_stale, self._layout_stale, layout=True)
            c, u_fix, u_prev = self._tick_rows
            lay.set_initial(e0)
            lay.set_tick(c, self.Ur, self.f_hi, u_fixed=u_fix, rate=self.rate, u_prev=u_prev)
            x = self._solve_hard(e0, lin)
        self.laps.lap("solve")
        if x is None:
            return NoPlan(f"the structured solver did not converge ({rq.iterations} interior-point iterations)")
        self.hard_ticks += 1
        s.solver, s.hard = "daqp", True
        return self._plan_of(x, Z, Zr, u_fixed)

    def _warm_start(self, X, U) -> None:
        """The staged nominal as errors (the interior point's start, the structured solver's)."""
        Zbar, Ubar, Zr = self._nominal
        np.subtract(Zbar, Zr, out=X)
        np.subtract(Ubar, self.Ur, out=U)

    def _plan_of(self, x, Z, Zr, u_fixed) -> Plan:
        """The plan of a QP solution ``x`` (OSQP's layout)."""
        return self._plan(*self.layout.split(x), Z, Zr, u_fixed)

    def _plan(self, d, v, slack, Z, Zr, u_fixed) -> Plan:
        """The plan of a QP solution: errors ``d``, force errors ``v``, slacks."""
        Zplan = Zr + d
        Zplan[0] = Z
        # Project solver-tolerance excursions (~eps_abs) back onto the fan limits (the ufuncs: np.clip's
        # wrapper is ~10x their cost on 60 numbers).
        Uplan = np.minimum(np.maximum(self.Ur + v, 0.0), self.f_hi)
        if u_fixed is not None:
            Uplan[0] = u_fixed  # exact, not to the solver's tolerance
        return Plan(Zplan, Uplan, max(0.0, float(slack.max())))

    def _solve_hard(self, e0, lin):
        """The QP just staged, condensed and solved by DAQP: OSQP's ``x`` layout, or None. OSQP
        resumes from this solution's multipliers: from those of its own unfinished solve, the next
        ticks met its tolerances up to 0.03 N off the optimum, or failed again."""
        N = self.N
        Ad, Bd, c = lin
        if Ad is None:  # LTI: one model for every node
            Ad, Bd = np.broadcast_to(self.Ad_lti, (N, 6, 6)), np.broadcast_to(self.Bd_lti, (N, 6, 2))
        if c is None:
            c = np.zeros((N, 6))
        xy = self.hard.solve(e0, Ad, Bd, c, self.rate is not None)
        if xy is None:
            return None
        if self.osqp is not None:
            self.osqp.warm_start(*xy)
        return xy[0]
