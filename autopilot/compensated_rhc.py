r"""The RHC from a dynamic compensator (issue 28): the compensator's state feedback gives the cost by
inverse optimality on the augmented sampled system, its observer and extra dynamics run on the
nonlinear flight. Pure (no I/O, no clock).

Notes
-----
:func:`~rhcflight.autopilot.compensator.observer_form` gives ``u = K_c z`` on ``z = (e_hat, q)``,
with ``q' = A_q q + B_q e_hat`` (the compensator's extra dynamics) and, when only an output is
measured, the observer gain ``K_f``. The plan's model is the augmented linearization about the
circle sampled at the prediction step ``h`` (zero-order hold on the forces; ``e`` and ``q``
evolve together over the step):

.. math:: z_{j+1} = A_z z_j + B_z u_j.

Its cost comes from :func:`~rhcflight.autopilot.synthesis.synthesize_discrete_cost`: ``(Q_z,
R_z, P_z)`` for which ``u = K_c z`` is the discrete LQR law of that model. The QP (OSQP, set up
once; only the initial state's rows change each tick) is

.. math:: \min \sum_{j<N} z_j' Q_z z_j + u_j' R_z u_j + z_N' P_z z_N + \sum_j (w s_j + s_j^2)

subject to the model, the fans ``0 <= U_r + u_j <= f_max`` and the floor ``r_min + m <= rho +
e_{r,j} <= r_max - m`` softened by ``s_j >= 0`` at nodes 1..N. While no constraint is active its
first move is ``K_c z_0``: the RHC flies the compensator (``tests/test_compensator.py``, to 1e-6
over 10 s on the linearized plant), and where the fans or the floor bind it plans around them.

Each tick :class:`CompensatorState` brings ``z`` up to date from the measurement: with the state
measured, ``e_hat`` is the measured error and ``q`` steps by the zero-order hold of its dynamics on
``e_hat`` over the tick; with an output measured, the observer is run on eq. 17 itself (the
paper's "extend the observer to the constrained nonlinear system"): ``Z_hat`` predicted by an RK4
step with the forces applied, corrected by ``tick K_f (y - C e_hat)``. ``model="linear"`` steps the
observer as the compensator itself sampled (``y`` held over a tick: exactly what the given
compensator does in a sampled loop, in the observer's coordinates), for the equivalence test.

The cost the summary reports stays the flight's (``q_diag``, ``r_diag``): the synthesized ``Q_z``
weighs states that other controllers do not have.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .compensator import Compensator, CompensatorError, observer_form
from .control import ControlOutput, Mode
from .plan import Plan, StoredPlan
from .prediction import linearize_nodes, rk4_rollout, rk4_step
from .qp_solvers import FixedQp

#: A linearization entry past this is a nominal gone astray (:meth:`CompensatorRHC._ltv`).
ASTRAY_JACOBIAN = 10.0
from .synthesis import NotOptimalError, synthesize_discrete_cost, zoh
from rhcflight.common.reference import ReferenceCircle, linearize_polar, tracking_error
from rhcflight.common.scenario import ControllerSettings

__all__ = ["CompensatorRHC", "CompensatorState", "SLACK_FACTOR"]

#: The floor slack's weight over the tuning's (``slack_weight``), for the synthesized cost.
SLACK_FACTOR = 10.0


class CompensatorState:
    """The compensator's state in flight: ``e_hat`` (the observer's, or the measured error) and
    ``q`` (the extra dynamics), brought to each tick by :meth:`update` (module notes)."""

    def __init__(self, form, A, B, circle: ReferenceCircle, tick_s: float, model: str = "nonlinear"):
        self.form, self.circle, self.tick, self.model = form, circle, tick_s, model
        nq = form.n_extra
        self._q_step = None
        if nq and form.Kf is None:  # q' = Aq q + Bq e_hat
            self._q_step = zoh(form.Aq, form.Bq, tick_s)
        elif nq:  # the Youla states: q' = Aq q + Bq e_hat + Bqu u (+ Kf_q nu), e_hat and u held
            self._q_step = zoh(form.Aq, np.hstack([form.Bq, form.Bqu]), tick_s)
        if form.Kf is not None:  # model="linear": the compensator itself sampled (its input y held over a tick)
            Az, Bz = form.augmented(A, B)
            Ca = np.hstack([form.C, np.zeros((form.C.shape[0], nq))])
            Dy = np.zeros((2, Ca.shape[0])) if form.Dy is None else form.Dy
            self._obs_step = zoh(Az + Bz @ (form.Kc - Dy @ Ca) - form.Kf @ Ca, Bz @ Dy + form.Kf, tick_s)
        self.q = np.zeros(nq)
        self.Zhat: np.ndarray | None = None  # the observer's polar state (output measured)
        self.e_hat: np.ndarray | None = None
        self.nu = np.zeros(form.C.shape[0])  # the innovation y - C e_hat now (output measured)
        self._t: float | None = None
        self._u = np.zeros(2)  # the force about the trim applied since the last update
        self.hold_q = False  # the extra dynamics frozen over the next tick (a constraint binds: anti-windup)

    def applied(self, u_about_trim) -> None:
        self._u = np.asarray(u_about_trim, dtype=float).copy()

    def z(self) -> np.ndarray:
        return np.concatenate([self.e_hat, self.q])

    def update(self, t: float, Z) -> np.ndarray:
        """``z`` at ``t`` from the measured polar state ``Z``."""
        e = tracking_error(Z, self.circle, t)
        form = self.form
        if self._t is None:  # the first tick: the estimate starts at the measurement, q at rest
            self._t, self.e_hat, self._e_prev = t, e.copy(), e
            if form.Kf is not None:
                self.Zhat = np.asarray(Z, dtype=float).copy()
            return self.z()
        if form.Kf is None:
            if self._q_step is not None and not self.hold_q:  # q over the tick from the e_hat it saw (held)
                Phi, Gam = self._q_step
                self.q = Phi @ self.q + Gam @ self.e_hat
            self.e_hat = e
        elif self.model == "linear":
            Phi, Gam = self._obs_step
            y = form.C @ self._e_prev  # the last tick's measurement, held over the tick
            xa = Phi @ self.z() + Gam @ y
            self.e_hat, self.q = xa[:6], xa[6:]
        else:
            nu = form.C @ (self._e_prev - self.e_hat)  # the last tick's innovation
            if self._q_step is not None and not self.hold_q:  # the Youla states, as the observer's
                Phi, Gam = self._q_step
                self.q = Phi @ self.q + Gam @ np.concatenate([self.e_hat, self._u]) + self.tick * (form.Kf[6:] @ nu)
            Zn = rk4_step(self.Zhat, np.asarray(self.circle.trim_forces) + self._u, self.tick, self.circle.params)[0]
            self.Zhat = Zn + self.tick * (form.Kf[:6] @ nu)
            self.e_hat = tracking_error(self.Zhat, self.circle, t)
        if form.Kf is not None:
            self.nu = form.C @ (e - self.e_hat)
        self._t, self._e_prev = t, e
        return self.z()


def _constraint_entries(N: int, nz: int):
    """``(rows, cols, n_dyn)`` of the QP's constraint entries in the order their values are kept:
    the dynamics' block rows (``+I`` on ``z_{j+1}``, a dense ``-Az_j`` on ``z_j`` for ``j >= 1``, a
    dense ``-Bz_j`` on ``u_j``; ``n_dyn`` of them), the fans, the floor's high then low rows (``e_r``
    and the slack), ``s >= 0``. Variables: ``z_1..z_N``, ``u_0..u_{N-1}``, ``s_1..s_N``."""
    iu, isl = N * nz, N * nz + 2 * N
    rows, cols = [], []
    zz = np.meshgrid(np.arange(nz), np.arange(nz), indexing="ij")
    zu = np.meshgrid(np.arange(nz), np.arange(2), indexing="ij")
    for j in range(N):  # z_{j+1} - Az_j z_j - Bz_j u_j = c_j (z_0's term moves to the right)
        r0 = j * nz
        rows += list(range(r0, r0 + nz))
        cols += list(range(r0, r0 + nz))
        if j:
            rows += list(r0 + zz[0].ravel())
            cols += list((j - 1) * nz + zz[1].ravel())
        rows += list(r0 + zu[0].ravel())
        cols += list(iu + 2 * j + zu[1].ravel())
    n_dyn, m0 = len(rows), N * nz
    for j in range(N):
        rows += [m0 + 2 * j, m0 + 2 * j + 1]
        cols += [iu + 2 * j, iu + 2 * j + 1]
    for k in (0, 1):
        for j in range(N):
            rows += [m0 + 2 * N + k * N + j] * 2
            cols += [j * nz, isl + j]
    rows += [m0 + 4 * N + j for j in range(N)]
    cols += [isl + j for j in range(N)]
    return np.array(rows), np.array(cols), n_dyn


class CompensatorRHC:
    """The RHC whose specification is a dynamic compensator (module notes); the
    :class:`~rhcflight.autopilot.control.Controller` shape.

    Parameters
    ----------
    circle : ReferenceCircle
    settings : ControllerSettings
        Its ``n_pred``, ``dt_pred_s``, ``tick_s``, ``tuning`` (slack weights, radius margin, OSQP
        tolerances) and ``Q``, ``R`` (the summary's cost).
    comp : Compensator
    model : str
        ``"nonlinear"`` (flight) or ``"linear"``: how the compensator's state is stepped.

    Raises
    ------
    CompensatorError
        The compensator fails a check (dimensions, stabilizing, the realization's conditions) or
        its state feedback is optimal for no quadratic cost of the sampled augmented system.
    """

    PREPARES = False
    #: nominals found astray and replaced by the cold one (:meth:`_ltv`)
    astray = 0

    def __init__(self, circle: ReferenceCircle, settings: ControllerSettings, comp: Compensator,
                 model: str = "nonlinear"):
        self.settings, self.comp, self.model = settings, comp, model
        self.Q, self.R = settings.Q, settings.R  # the summary's cost: the flight's
        self.N, self.h = settings.n_pred, settings.dt_pred_s
        self._build(circle)

    def _build(self, circle: ReferenceCircle) -> None:
        A, B = linearize_polar(circle)
        self.form = observer_form(self.comp, A, B)
        Az, Bz = self.form.augmented(A, B)
        self.Ad, self.Bd = zoh(Az, Bz, self.h)
        try:
            syn = synthesize_discrete_cost(self.Ad, self.Bd, self.form.Kc)
        except NotOptimalError as exc:
            raise CompensatorError(f"the compensator's state feedback has no cost: {exc}") from exc
        # the scale is free (the SDP fixes R <= I): the flight's own over a step (R h), so that the
        # floor's slack weight means what it means in the RHC of a static gain (at R <= I it was
        # ten times weaker against the tracking cost, and plans cut the floor by 3-8 cm)
        scale = np.linalg.eigvalsh(np.asarray(self.settings.R) * self.h).max() / np.linalg.eigvalsh(syn.R).max()
        self.Qz, self.Rz, self.Pz = scale * syn.Q, scale * syn.R, scale * syn.P_T
        self.circle = circle
        self.Ur = np.array(circle.trim_forces)
        self.state = CompensatorState(self.form, A, B, circle, self.settings.tick_s, self.model)
        self.plan = StoredPlan(self.N, self.h)  # the last plan: the next tick's nominal
        self._setup_qp()

    # ------------------------------------------------------------------ the QP, set up once
    def _setup_qp(self) -> None:
        """The QP's matrices (module notes), every model block stored dense so that a tick only
        replaces values (``FixedQp.solve(..., Ax=)``): the plant's rows relinearized along the
        nominal (``model="nonlinear"``) or the augmented LTI model's throughout (``"linear"``)."""
        N, nz = self.N, self.Ad.shape[0]
        tn, p = self.settings.tuning, self.circle.params
        self._nz, self._iu = nz, N * nz
        isl = N * nz + 2 * N
        P = sp.block_diag([sp.kron(sp.eye(N - 1), self.Qz), self.Pz, sp.kron(sp.eye(N), self.Rz),
                           tn.slack_quadratic * sp.eye(N)], format="csc")
        q = np.zeros(isl + N)
        # the floor's L1 penalty must exceed its multiplier, which grows with the synthesized cost:
        # at the tuning's weight the LQI's plans on Example 2 took 2 cm of slack near the obstacle
        # (r 0.785 m); ten times it they keep the floor (the three designs of docs/compensators.md)
        q[isl:] = SLACK_FACTOR * tn.slack_weight
        self._qlin = q  # the linear cost; its first move's entries carry the innovation's direct term
        rows, cols, n_dyn = _constraint_entries(N, nz)
        m0 = N * nz
        shape = (m0 + 5 * N, isl + N)
        # where each entry lands in the CSC data (the entries' order as built, each position once)
        order = sp.csc_matrix((np.arange(1, len(rows) + 1, dtype=float), (rows, cols)), shape=shape)
        self._perm = order.data.astype(int) - 1
        self._n_dyn = n_dyn
        self._A_vals = np.ones(len(rows))
        self._pattern = order
        fl = n_dyn + 2 * N  # the floor rows' entries: (e_r +1, slack -1) high, (e_r +1, slack +1) low
        self._A_vals[fl:fl + 2 * N:2] = 1.0
        self._A_vals[fl + 1:fl + 2 * N:2] = -1.0
        self._A_vals[fl + 2 * N:fl + 4 * N:2] = 1.0
        self._A_vals[fl + 2 * N + 1:fl + 4 * N:2] = 1.0
        self._set_model(np.repeat(self.Ad[None], N, axis=0), np.repeat(self.Bd[None], N, axis=0))
        m, rho = tn.radius_margin, self.circle.rho
        inf = np.inf
        self._l = np.concatenate([np.zeros(m0), np.tile(-self.Ur, N), np.full(N, -inf),
                                  np.full(N, p.r_min + m - rho), np.zeros(N)])
        self._u = np.concatenate([np.zeros(m0), np.tile(p.f_max - self.Ur, N), np.full(N, p.r_max - m - rho),
                                  np.full(N, inf), np.full(N, inf)])
        Acon = self._pattern.copy()
        Acon.data = self._A_vals[self._perm]
        # the flight's tolerances (the linear-regime test asks for 1e-9 to compare with the law to
        # 1e-6): at 1e-6 the cold ticks of Example 2 took up to 5900 iterations, 128 ms, against
        # 1850 and 36 ms at 1e-4; and the flight's time budget (real time: half a tick), over which
        # the tick flies the compensator's own law clipped (the static RHC's fallback too)
        self.qp = FixedQp(2.0 * P, q, Acon, self._l, self._u, eps_abs=tn.eps_abs,
                          eps_rel=tn.eps_rel, max_iter=20000, loose=(10 * tn.eps_abs, 10 * tn.eps_rel),
                          time_limit=self.settings.time_budget_s)

    def _set_model(self, Az, Bz) -> None:
        """The dynamics' values of every block row: ``Az`` ``(N, nz, nz)``, ``Bz`` ``(N, nz, 2)``."""
        N, nz = self.N, self._nz
        vals, k = self._A_vals, 0
        for j in range(N):
            k += nz  # the identity
            if j:
                vals[k:k + nz * nz] = -Az[j].ravel()
                k += nz * nz
            vals[k:k + 2 * nz] = -Bz[j].ravel()
            k += 2 * nz
        self._Az0 = Az[0]  # z_0's block: on the right-hand side

    def _ltv(self, t: float, Z, e0):
        """This tick's model along the nominal (the last plan shifted, or cold the trim held):
        the plant's rows from eq. 17's RK4 step and its Jacobians (prediction.linearize_nodes),
        the extra states' rows from the augmented LTI model; and the defects ``c``."""
        N, nz = self.N, self._nz
        ts = t + self.h * np.arange(N + 1)
        Zr = self.circle.state(ts)
        Zr[:, 1:3] += (np.asarray(Z)[1:3] - e0[1:3]) - Zr[0, 1:3]  # the reference on the error's branch
        for cold in ((True,) if self.plan.empty else (False, True)):
            if cold:
                Ubar = np.tile(self.Ur, (N, 1))
                Zbar = rk4_rollout(Z, Ubar, self.h, self.circle.params, 0.5 * self.circle.params.r_min)
            else:
                Zbar, Ubar = self.plan.nominal(t, Z)
            Ad6, Bd6, c6 = linearize_nodes(Zbar, Ubar, Zr, self.Ur, self.h, self.circle.params,
                                           r_floor=0.5 * self.circle.params.r_min)
            # a step's Jacobian is 1 + O(h) (<= 1.15 on Example 2's flights): entries past
            # ASTRAY_JACOBIAN mean a plan that went astray through the polar origin (1e10 there,
            # and OSQP stalls at its cap); the nominal is then the cold one, the trim held
            if cold or (np.all(np.isfinite(Ad6)) and np.abs(Ad6).max() <= ASTRAY_JACOBIAN):
                break
            self.astray += 1
        Az = np.repeat(self.Ad[None], N, axis=0)
        Bz = np.repeat(self.Bd[None], N, axis=0)
        Az[:, :6, :6], Az[:, :6, 6:] = Ad6, 0.0
        Bz[:, :6] = Bd6
        c = np.zeros((N, nz))
        c[:, :6] = c6
        return Az, Bz, c, Zr

    def _direct_cost(self, direct, B0):
        """The linear cost that moves the unconstrained first move by ``direct`` (None: the set-up
        cost): with the Riccati terminal cost the plan's cost in ``u_0`` is ``u_0' H u_0 + 2 u_0'
        g`` with ``H = R_z + B_0' P_z B_0``, so ``-2 H d`` on ``u_0`` moves its minimizer from
        ``K_c z_0`` to ``K_c z_0 + d`` exactly; where a constraint binds the plan weighs it as the
        rest (Alazard & Apkarian's static Youla term ``D_k (y - C e_hat)``)."""
        if direct is None:
            return None
        q = self._qlin.copy()
        q[self._iu:self._iu + 2] = -2.0 * (self.Rz + B0.T @ self.Pz @ B0) @ direct
        return q

    def summary_part(self) -> dict:
        """The summary's ``compensator`` part: what specified the flight."""
        return {"file": self.settings.compensator, "order": self.comp.order, "outputs": self.comp.C.shape[0],
                "observer": self.form.Kf is not None, "youla_states": self.form.n_extra if self.form.Kf is not None else 0,
                "direct": self.form.Dy is not None}

    # ------------------------------------------------------------------ the Controller contract
    @property
    def reference(self) -> ReferenceCircle:
        return self.circle

    def set_reference(self, circle: ReferenceCircle) -> None:
        """A new circle: only its phase moved (the same model), or a new linearization, checked
        again (:class:`CompensatorError` when the compensator no longer stabilizes it)."""
        if circle.same_path(self.circle) and circle.accel_bias == self.circle.accel_bias:
            self.circle = circle
            self.state.circle = circle
            return
        # built whole first: a circle the compensator cannot fly leaves this one as it was
        new = type(self)(circle, self.settings, self.comp, self.model)
        new.carry_from(self)
        self.__dict__.update(new.__dict__)

    def carry_from(self, old) -> None:
        """The compensator's own states ``q`` (its integrators, its Youla states) taken over from
        ``old``, the controller of the same compensator this one replaces on a new circle; the
        error and the observer's estimate start again from the measurement, as at take-off.

        Why: an integrator holds what the plant's mismatch takes (a heavier vehicle's missing
        thrust), which the new circle needs too. Reset, it is wound up again from zero: Example 2
        with a 20% heavier vehicle, LQI and LQG with integral action, a new radius of 1.8 or
        2.2 m at 25 s: the radius error integrated over the 35 s after 15-24% lower carried,
        within 2 cm of the radius 2.1-2.3 s sooner at 1.8 m and 0.2-0.4 s later at 2.2 m
        (docs/compensators.md). A controller of another compensator carries nothing."""
        if isinstance(old, CompensatorRHC) and old.comp is self.comp:  # the same compensator: the same q
            self.state.q = old.state.q.copy()

    def applied(self, t: float, forces) -> None:
        """The forces really applied from ``t`` (disarmed: zero): what the observer predicts with."""
        self.state.applied(np.asarray(forces, dtype=float) - self.Ur)

    def prepare(self, t: float) -> None:
        """Nothing built ahead."""

    def step(self, t: float, Z) -> ControlOutput:
        Z = np.asarray(Z, dtype=float)
        st = self.state
        z0 = st.update(t, Z)
        nz, N = self._nz, self.N
        if self.model == "linear":
            Zr = self.circle.state(t + self.h * np.arange(N + 1))
            Zr[:, 1:3] += (Z[1:3] - tracking_error(Z, self.circle, t)[1:3]) - Zr[0, 1:3]
            rhs, Ax = np.zeros(N * nz), None
        # a cold plan relinearizes about its own answer a few times (its nominal, the trim held, is
        # far from any plan); a warm one once, about the last plan shifted
        passes = 1 if self.model == "linear" or not self.plan.empty else self.settings.tuning.cold_iterations
        direct = None if self.form.Dy is None else self.form.Dy @ st.nu  # u = Kc z + Dy nu (output measured, D != 0)
        for _ in range(passes):
            B0 = self.Bd
            if self.model != "linear":  # the plan from the observer's state: the nonlinear model about its nominal
                Zhat = st.Zhat if st.Zhat is not None else Z
                Az, Bz, c, Zr = self._ltv(t, Zhat, z0[:6])
                self._set_model(Az, Bz)
                rhs, Ax, B0 = c.ravel(), self._A_vals[self._perm], Bz[0]
            b = rhs.copy()
            b[:nz] += self._Az0 @ z0
            self._l[:N * nz], self._u[:N * nz] = b, b
            res = self.qp.solve(self._l, self._u, Ax, self._direct_cost(direct, B0))
            if passes > 1 and res.usable:  # the next pass about this answer
                x = res.x
                Zp = Zr.copy()
                Zp[0] += z0[:6]
                Zp[1:] += x[:N * nz].reshape(N, nz)[:, :6]
                self.plan.store(t, Plan(Zp, np.clip(self.Ur + x[self._iu:self._iu + 2 * N].reshape(N, 2), 0.0,
                                                    self.circle.params.f_max), 0.0))
        if not res.usable:  # the compensator's own law, clipped: what it would have flown
            law = self.form.Kc @ z0 + (0.0 if direct is None else direct)
            u0 = np.clip(self.Ur + law, 0.0, self.circle.params.f_max)
            st.applied(u0 - self.Ur)
            self.plan = StoredPlan(N, self.h)  # the next plan starts cold
            return ControlOutput(forces=u0, mode=Mode.FALLBACK_LQR, qp_status=res.status, qp_failed=True)
        x = res.x
        v = x[self._iu:self._iu + 2 * N].reshape(N, 2)
        E = x[:N * nz].reshape(N, nz)[:, :6]
        U = np.clip(self.Ur + v, 0.0, self.circle.params.f_max)
        st.applied(U[0] - self.Ur)
        slack = float(max(0.0, x[self._iu + 2 * N:].max()))
        # conditional integration (anti-windup): the extra dynamics wait while the first move is at
        # a fan's limit or the plan needs the floor's slack; never so in the linear regime
        f_max = self.circle.params.f_max
        st.hold_q = bool(np.any(U[0] <= 1e-6) or np.any(U[0] >= f_max - 1e-6) or slack > 1e-6)
        plan = Zr.copy()
        plan[0] += z0[:6]
        plan[1:] += E
        self.plan.store(t, Plan(plan, U, slack))
        return ControlOutput(forces=U[0].copy(), mode=Mode.RHC, qp_status=res.status, slack=slack,
                             plan=plan, plan_forces=U, solver="osqp", iterations=res.iterations)
