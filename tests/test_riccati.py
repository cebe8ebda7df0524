"""The structured QP solver (autopilot/riccati_qp.py) against OSQP, the reference it replaces.

The same QPs: the LTI model's QP depends only on the tick's time and state (not on the nominal),
so two controllers stepped from the same states solve the same QP, one on each solver.
"""

import dataclasses

import numpy as np
import pytest

from rhcflight.autopilot.rhc import RecedingHorizonController
from rhcflight.common.scenario import ControllerSettings, ScenarioSpec, example1, example2
from rhcflight.common.settings import PAPER_RHC, RhcTuning
from rhcflight.ground.harness import capture_qps, run_spec

#: OSQP to its limits: the reference's own error stays below the comparison's 1e-6 N
TIGHT = RhcTuning(eps_abs=1e-11, eps_rel=1e-11, max_iter=400_000, qp_solver="osqp", scout="off")
RICCATI = RhcTuning(qp_solver="riccati", scout="off")
ON_THE_PATH = (-2.3445, -0.4835, 0.3)


def _first_moves(settings, sc, log, ticks):
    """Each solver's first move at the flight's ticks, and which part of the structured solver
    took each: ``(riccati, osqp, solvers)``."""
    ric = RecedingHorizonController(sc.circle, dataclasses.replace(settings, tuning=RICCATI))
    ref = RecedingHorizonController(sc.circle, dataclasses.replace(settings, tuning=TIGHT))
    a, b, which = [], [], []
    for k in ticks:
        t, Z = float(log.t[k]), log.Z[k]
        oa, ob = ric.step(t, Z), ref.step(t, Z)
        assert oa.mode == "rhc" and ob.mode == "rhc"
        a.append(oa.forces)
        b.append(ob.forces)
        which.append(oa.solver)
    return np.array(a), np.array(b), which


@pytest.mark.parametrize("case", ["example1", "example2", "example2-fence"])
def test_the_structured_solver_moves_as_a_tight_osqp_on_the_same_qps(case):
    """LTI model, every fourth tick of 8 s: Example 1 (the fans saturate), Example 2 (the LTI
    plans lean on the floor throughout: 723 against the LTV's 70, on either solver) and with a
    fence on its path. Where the active set over the forces solves (no node row binds: exact),
    or the hard solver, the first move equals OSQP's to 1e-6 N; where the interior point does,
    to 1e-4 N (its tolerance: the objective is flat to 1e-6 along some plans, the first move
    is not)."""
    sc = example1() if case == "example1" else example2()
    st = ControllerSettings(model="lti", estimator="none", keepouts=(ON_THE_PATH,) if "fence" in case else (),
                            tuning=RICCATI)
    _, log, _ = run_spec(ScenarioSpec(dataclasses.replace(sc, duration_s=8.0), st))
    a, b, which = _first_moves(st, sc, log, range(0, len(log.t), 4))
    which = np.array(which)
    # the few the interior point does not finish to its tolerance (Example 2's far-off start):
    # the hard solver's (DAQP, exact on the condensed QP)
    assert set(which) <= {"riccati", "ipm", "daqp"} and (which == "daqp").mean() < 0.05
    if case == "example1":
        assert (which == "riccati").mean() > 0.9
    else:
        assert (which == "ipm").mean() > 0.5  # the floor (or the fence) binds: the interior point's QPs
    err = np.abs(a - b).max(axis=1)
    assert err[which != "ipm"].max(initial=0.0) <= 1e-6
    assert err[which == "ipm"].max(initial=0.0) <= 1e-4


def test_the_default_flight_is_osqps_to_a_thousandth():
    """The default controller (LTV, the filter, scouting) on Example 2: the structured solver's
    summary equals OSQP's (today's path, its default tolerances) to 1e-3 relative."""
    st = ControllerSettings()
    s_new, _, _ = run_spec(ScenarioSpec(example2(), st))
    s_ref, _, _ = run_spec(ScenarioSpec(example2(), dataclasses.replace(st, tuning=RhcTuning(qp_solver="osqp"))))
    for key in ("cost", "converged_s", "radius_min_m", "final_error_norm"):
        if key in s_ref:
            assert s_new[key] == pytest.approx(s_ref[key], rel=1e-3, abs=1e-9), key
    assert s_new["qp_failures"] == s_ref["qp_failures"] == 0


def test_a_fixed_first_move_is_kept():
    """The paper's scheme (update_s = 1 s, force continuity): the first move of each plan is the
    force flown; the plans equal OSQP's (tight) to 1e-6 N."""
    st = ControllerSettings(model="lti", estimator="none", **PAPER_RHC)
    Z0 = np.array(example1().z0)
    ric = RecedingHorizonController(example1().circle, dataclasses.replace(st, tuning=RICCATI))
    ref = RecedingHorizonController(example1().circle, dataclasses.replace(st, tuning=TIGHT))
    a, b = ric.step(0.0, Z0), ref.step(0.0, Z0)
    Z1 = 0.5 * (a.plan[0] + a.plan[1])
    a1, b1 = ric.step(1.0, Z1), ref.step(1.0, Z1)
    np.testing.assert_array_equal(a1.plan_forces[0], a.forces)  # the force flown when the update came
    np.testing.assert_allclose(a1.plan_forces, b1.plan_forces, atol=1e-6)


def test_what_the_structured_solver_does_not_finish_goes_to_the_hard_solver_then_the_fallback():
    """An interior point capped at 5 iterations does not finish Example 2's first LTI QP (the
    floor binds): DAQP solves it, flagged as a hard tick; without the hard solver the tick
    falls back."""
    sc = example2()
    capped = RhcTuning(qp_solver="riccati", ipm_max_iter=5, scout="off")
    ctl = RecedingHorizonController(sc.circle, ControllerSettings(model="lti", estimator="none", tuning=capped))
    out = ctl.step(0.0, np.array(sc.z0))
    assert out.mode == "rhc" and out.solver == "daqp" and out.hard_tick and ctl.hard_ticks == 1
    bare = RecedingHorizonController(sc.circle, ControllerSettings(
        model="lti", estimator="none", tuning=dataclasses.replace(capped, hard_solver="none")))
    out = bare.step(0.0, np.array(sc.z0))
    assert out.qp_failed and out.mode == "fallback_lqr" and "interior-point" in out.qp_status
    # under a time budget (real time) the hard solver is skipped: the caps bound the tick's time
    budgeted = RecedingHorizonController(sc.circle, ControllerSettings(model="lti", estimator="none", time_budget_s=0.5,
                                                                       tuning=capped))
    out = budgeted.step(0.0, np.array(sc.z0))
    assert out.qp_failed and out.mode == "fallback_lqr" and budgeted.hard_ticks == 0


def test_a_rate_limit_flies_osqp_and_is_refused_to_the_structured_solver():
    """The rate rows couple consecutive intervals: auto takes OSQP, riccati is refused by name."""
    ctl = RecedingHorizonController(example2().circle, ControllerSettings(force_rate_limit=0.5))
    assert ctl.qp.riccati is None
    assert RecedingHorizonController(example2().circle, ControllerSettings()).qp.riccati is not None
    with pytest.raises(ValueError, match=r"force_rate_limit=0.5 N needs qp_solver 'osqp' or 'auto'"):
        ControllerSettings(force_rate_limit=0.5, tuning=RhcTuning(qp_solver="riccati"))


def test_a_binding_fence_is_the_active_sets_and_osqps_to_1e_6():
    """LTV, a fence on Example 2's path: the QPs where the plan rests on the fence (its rows at
    zero slack) are solved by the active set (a response per row, their Schur complement), not
    the interior point, to a tight OSQP's first move within 1e-6 N."""
    import osqp

    from rhcflight.autopilot import kernels
    from rhcflight.autopilot.riccati_qp import RiccatiQp

    st = ControllerSettings(estimator="none", keepouts=(ON_THE_PATH,), tuning=RhcTuning(qp_solver="osqp", scout="off"))
    caps, ctl = capture_qps(st, 12.0, every=3)
    tn, lay, N = st.tuning, ctl.qp.layout, ctl.N
    rq = RiccatiQp(N, 1, ctl.Qd, ctl.Rd, caps[0]["P_T"], tn.slack_weight, tn.slack_quadratic, tn.ipm_tol,
                   tn.ipm_max_iter, kernels)
    q = np.zeros(lay.n)
    q[lay.nx + lay.nu:] = tn.slack_weight
    on_fence = 0
    for cp in caps:
        e0, Ad, Bd, c, u_fixed, x0, l, u, grad, Ur, f_hi, P_T = (cp[k] for k in (
            "e0", "Ad", "Bd", "c", "u_fixed", "x0", "l", "u", "fence_grad", "Ur", "f_hi", "P_T"))
        rq.set_terminal(P_T)
        rq.set_floor(l[lay.row_rlo], u[lay.row_rhi])
        rq.set_trim(Ur, f_hi)
        rq.set_tick(u_fixed, Ur)
        rq.set_fences(grad, l[lay.row_fence:lay.row_fence + N].reshape(1, N))
        X, U = x0[:lay.nx].reshape(N + 1, 6).copy(), x0[lay.nx:lay.nx + lay.nu].reshape(N, 2).copy()
        out = rq.solve(Ad, Bd, c, e0, X, U)
        lay.fence_grad[:] = grad
        ref = osqp.OSQP()
        ref.setup(lay.P(lay.P_values(ctl.Qd, ctl.Rd, P_T, tn.slack_quadratic)), q,
                  lay.A(lay.A_values(Ad, Bd)), l, u, eps_abs=1e-11, eps_rel=1e-11, max_iter=400_000, verbose=False)
        v0 = ref.solve(raise_error=False).x[lay.nx:lay.nx + 2]
        if out is None or rq.iterations:  # the interior point's (a positive slack): its own tolerance
            continue
        np.testing.assert_allclose(out[1][0], v0, atol=1e-6)
        on_fence += bool(rq.WN.any())
    assert on_fence >= 10  # the fence binds on many of them, and the active set took them
