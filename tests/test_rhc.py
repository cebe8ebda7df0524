"""The receding-horizon controller in-process: known answers, constraints, fallbacks."""

import dataclasses

import numpy as np
import pytest
import scipy.signal

from rhcflight.common.reference import linearize_polar, reference_circle
from rhcflight.autopilot.rhc import RecedingHorizonController
from rhcflight.common.settings import RhcTuning
from rhcflight.common.scenario import PAPER_RHC, ControllerSettings, ScenarioSpec, example1, example2
from rhcflight.autopilot.synthesis import lqr
from rhcflight.ground.harness import fly, run_spec

CIRCLE = reference_circle(2.0, 0.7)
TIGHT = RhcTuning(eps_abs=1e-10, eps_rel=1e-10, max_iter=100_000, cold_iterations=8, qp_solver="osqp")
#: the structured solver (exact where no floor or fence row binds: no tolerance to tighten)
RICCATI = RhcTuning(cold_iterations=8, qp_solver="riccati")


def _direction(seed):
    d = np.random.default_rng(seed).normal(size=6)
    return d / np.linalg.norm(d)


@pytest.mark.parametrize("tuning", [TIGHT, RICCATI], ids=["osqp", "riccati"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lti_first_move_equals_discrete_lqr(seed, tuning):
    ctl = RecedingHorizonController(CIRCLE, ControllerSettings(model="lti", tuning=tuning))
    t = 0.7
    e = 0.05 * _direction(seed)
    out = ctl.step(t, CIRCLE.state(t) + e)
    assert out.mode == "rhc" and out.slack < 1e-9
    move = out.forces - np.array(CIRCLE.trim_forces)
    # relative to the size of the move (an entry near zero has no meaningful relative error)
    assert np.linalg.norm(move - ctl.K_d @ e) <= 1e-6 * np.linalg.norm(ctl.K_d @ e)


def _gain_settings(tuning=TIGHT, **kw):
    """Settings with a cost from 1.3x the LQR gain (inverse optimality): its Q has off-diagonal
    entries (20 against a diagonal of 31)."""
    A, B = linearize_polar(CIRCLE)
    K, _ = lqr(A, B, np.diag([1.0, 1.0, 1.0, 10.0, 10.0, 1.0]), np.eye(2))
    return ControllerSettings(model="lti", tuning=tuning, gain=tuple(map(tuple, 1.3 * K)), estimator="none", **kw)


@pytest.mark.parametrize("solver", ["osqp", "daqp", "riccati"])
def test_a_cost_from_a_gain_reaches_the_qp_whole(solver):
    """The QP weighs the whole stage matrix Q_d (every solver): with off-diagonal Q the first
    move of the LTI model is the discrete LQR move of that Q (the Riccati terminal cost), which it
    was not when only Q's diagonal reached the QP (0.037 against 0.043 N)."""
    ctl = RecedingHorizonController(CIRCLE, _gain_settings(RICCATI if solver == "riccati" else TIGHT))
    assert np.abs(ctl.Q - np.diag(np.diag(ctl.Q))).max() > 1.0  # the case this is about
    t, e = 0.7, 0.02 * _direction(1)
    if solver == "daqp":
        ctl.qp.policy.held = 1  # a hard stretch's hold: this QP goes to the hard solver (the condensed QP)
    out = ctl.step(t, CIRCLE.state(t) + e)
    assert out.mode == "rhc" and out.solver == solver
    move = out.forces - np.array(CIRCLE.trim_forces)
    assert np.linalg.norm(move - ctl.K_d @ e) <= 1e-6 * np.linalg.norm(ctl.K_d @ e)


def test_a_scaled_terminal_cost_moves_off_the_lqr_move_and_still_converges():
    """The terminal_scale knob (RhcTuning, --terminal-scale, RHC_TERM_SCALE) reaches the QP: the
    first move of the LTI model is the LQR move only with the DARE terminal cost itself."""
    e = 0.05 * _direction(0)
    ctl = RecedingHorizonController(CIRCLE, ControllerSettings(model="lti",
                                                               tuning=dataclasses.replace(TIGHT, terminal_scale=10.0)))
    move = ctl.step(0.7, CIRCLE.state(0.7) + e).forces - np.array(CIRCLE.trim_forces)
    lqr_move = ctl.K_d @ e
    assert np.linalg.norm(move - lqr_move) > 1e-3 * np.linalg.norm(lqr_move)
    s, _, _ = run_spec(ScenarioSpec(example2(), ControllerSettings(tuning=RhcTuning(terminal_scale=10.0))))
    assert s["converged_s"] is not None and s["radius_violation_m"] <= 1e-3 and s["force_violation_n"] == 0.0


def test_ltv_on_the_reference_is_lti():
    a = RecedingHorizonController(CIRCLE, ControllerSettings(model="ltv", tuning=TIGHT))
    b = RecedingHorizonController(CIRCLE, ControllerSettings(model="lti", tuning=TIGHT))
    np.testing.assert_allclose(a.step(0.3, CIRCLE.state(0.3)).forces, b.step(0.3, CIRCLE.state(0.3)).forces, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 3])
def test_ltv_first_move_differs_from_lqr_at_second_order(seed):
    d = _direction(seed)
    diffs = []
    for mag in (1e-2, 1e-3):
        ctl = RecedingHorizonController(CIRCLE, ControllerSettings(model="ltv", tuning=TIGHT))
        out = ctl.step(0.4, CIRCLE.state(0.4) + mag * d)
        diffs.append(np.abs(out.forces - np.array(CIRCLE.trim_forces) - ctl.K_d @ (mag * d)).max())
    # quadratic: 10x less error -> ~100x less difference (linear would give 10x)
    assert diffs[1] < diffs[0] / 50, diffs
    assert diffs[0] < 1e-2


def test_example1_rhc_is_like_lqr():
    rhc, log_rhc, _ = run_spec(ScenarioSpec(example1(), ControllerSettings(controller="rhc")))
    lqr_s, log_lqr, _ = run_spec(ScenarioSpec(example1(), ControllerSettings(controller="lqr")))
    assert rhc["radius_violation_m"] == 0.0 and rhc["force_violation_n"] == 0.0
    assert rhc["raw_saturation_s"] == 0.0
    assert rhc["converged_s"] is not None and rhc["converged_s"] <= 20.0
    assert rhc["qp_failures"] == 0
    gap = np.hypot(*(log_rhc.X[:, :2] - log_lqr.X[:, :2]).T)
    assert gap.max() <= 0.15, gap.max()


def test_soft_floor_keeps_the_qp_feasible_and_reports_slack():
    """Started inside the obstacle with the floor unreachable at first: still a plan, slack > 0."""
    ctl = RecedingHorizonController(CIRCLE, ControllerSettings())
    out = ctl.step(0.0, np.array([0.5, 0.0, -1.0, -0.5, 0.0, 0.0]))
    assert out.mode == "rhc" and not out.qp_failed
    assert out.slack > 0.01
    assert np.all(out.plan_forces >= -1e-3) and np.all(out.plan_forces <= 5.0 + 1e-3)


def test_forces_stay_in_the_fan_limits_along_the_plan():
    ctl = RecedingHorizonController(CIRCLE, ControllerSettings())
    out = ctl.step(0.0, np.array(example2().z0))
    assert 0.0 <= out.forces.min() and out.forces.max() <= 5.0
    assert out.plan.shape == (31, 6) and out.plan_forces.shape == (30, 2)
    assert np.all(out.plan[1:, 0] >= 0.8 - 1e-3)


def test_force_rate_limit_is_kept():
    st = ControllerSettings(force_rate_limit=0.05)
    log = fly(example2(), st, controller=RecedingHorizonController(CIRCLE, st))
    steps = np.abs(np.diff(log.forces_raw, axis=0))
    assert steps.max() <= 0.05 + 1e-3
    assert log.qp_failures == 0


def test_forced_solver_failure_takes_the_fallback_path():
    """Iteration cap of 1 after a good start, no hard solver: previous plan shifted while it
    lasts, then LQR."""
    st = ControllerSettings()
    ctl = RecedingHorizonController(CIRCLE, dataclasses.replace(st, tuning=RhcTuning(hard_solver="none", max_iter=4000,
                                                                                     qp_solver="osqp")))
    Z = np.array(example1().z0)
    first = ctl.step(0.0, Z)
    assert first.mode == "rhc"
    ctl.set_solver_limits(max_iter=1)
    modes = [ctl.step(0.02 * k, Z) for k in range(1, 200)]
    assert all(o.qp_failed for o in modes)
    assert modes[0].mode == "fallback_plan"
    np.testing.assert_allclose(modes[0].forces, first.plan_forces[0])
    # the plan lasts N * dt_pred = 3 s; then the saturated discrete LQR law
    assert modes[148].mode == "fallback_plan" and modes[149].mode == "fallback_lqr"
    assert all(0.0 <= o.forces.min() and o.forces.max() <= 5.0 for o in modes)


@pytest.mark.parametrize("rate", [None, 20.0])
def test_hard_solver_finishes_what_osqp_does_not(rate):
    """OSQP capped at 1 iteration: every tick goes to DAQP's condensed QP, which gives the plan
    an uncapped OSQP gives (to OSQP's tolerance), flagged as no failure; with and without the
    force-rate limit (rows of the condensed QP of their own)."""
    sc = example2()
    # no scouting: its first tick's candidates would go to different solvers in the two
    st = ControllerSettings(estimator="none", force_rate_limit=rate, tuning=RhcTuning(scout="off", qp_solver="osqp"))
    ref = RecedingHorizonController(sc.circle, dataclasses.replace(st, tuning=RhcTuning(hard_hold=0, scout="off",
                                                                                        qp_solver="osqp")))
    capped = RecedingHorizonController(sc.circle, st)
    Z = np.array(sc.z0)
    a, b = ref.step(0.0, Z), capped.step(0.0, Z)
    capped.set_solver_limits(max_iter=1)
    ref.set_solver_limits(max_iter=100_000)
    before = capped.hard_ticks
    for k in range(1, 40):
        Z = 0.8 * a.plan[0] + 0.2 * a.plan[1]  # one tick along the plan (0.02 s of a 0.1 s step)
        a, b = ref.step(0.02 * k, Z), capped.step(0.02 * k, Z)
        assert b.qp_status == "solved" and not b.qp_failed
        np.testing.assert_allclose(b.plan_forces, a.plan_forces, atol=2e-3)
    assert capped.hard_ticks - before == 39


@pytest.mark.parametrize("rate", [None, 2.0])
def test_osqp_resumes_from_the_hard_solvers_multipliers(rate):
    """After a tick DAQP solved, OSQP holds DAQP's solution and the sparse QP's multipliers
    mapped from DAQP's (_osqp_duals): the same QP re-solved by OSQP stops at its first check
    (5 iterations) where it started, to 1e-9 N. Wrong multipliers would move it."""
    sc = example2()
    st = ControllerSettings(estimator="none", force_rate_limit=rate)
    ctl = RecedingHorizonController(sc.circle, dataclasses.replace(st, tuning=RhcTuning(hard_hold=0, qp_solver="osqp")))
    Z = np.array(sc.z0)
    out = ctl.step(0.0, Z)
    for k in range(1, 16):
        Z = 0.8 * out.plan[0] + 0.2 * out.plan[1]
        hard = k % 5 == 0
        if hard:
            ctl.set_solver_limits(max_iter=1)
        before = ctl.hard_ticks
        out = ctl.step(0.02 * k, Z)
        if hard:
            assert ctl.hard_ticks == before + 1 and out.solver == "daqp" and out.hard_tick
            ctl.set_solver_limits(max_iter=4000)
            res = ctl.qp.osqp.solve()  # the QP of this tick again, from where the hard solver left OSQP
            assert res.ok and res.iterations == RhcTuning().check_termination
            _, v, _ = ctl.qp.layout.split(res.x)
            np.testing.assert_allclose(np.clip(v + ctl.qp.Ur, 0.0, ctl.params.f_max), out.plan_forces, atol=1e-9)
            ctl.set_solver_limits(max_iter=RhcTuning().max_iter)


def test_a_hard_stretch_goes_to_the_hard_solver_at_once_then_back_to_osqp():
    """After a tick OSQP does not finish, the next hard_hold ticks skip OSQP (its iteration count
    stays that of the failed solve) and plan as OSQP would (2e-3 N, OSQP's tolerance); then OSQP
    solves again, within retry_iter. A retry it does not finish doubles the next hold (up to
    hard_hold_max); a new stretch starts from hard_hold again."""
    sc = example2()
    st = ControllerSettings(estimator="none")
    held = RecedingHorizonController(sc.circle, dataclasses.replace(st, tuning=RhcTuning(hard_hold=3, hard_hold_max=8,
                                                                                         qp_solver="osqp")))
    ref = RecedingHorizonController(sc.circle, dataclasses.replace(st, tuning=RhcTuning(hard_hold=0, qp_solver="osqp")))
    ref.set_solver_limits(max_iter=100_000)
    Z = np.array(sc.z0)
    a, b = ref.step(0.0, Z), held.step(0.0, Z)
    k = 0

    def tick(cap=None, same=True):
        nonlocal k, Z, a, b
        k += 1
        Z = 0.8 * a.plan[0] + 0.2 * a.plan[1]
        if cap is not None:  # this tick is hard: OSQP's cap
            held.set_solver_limits(max_iter=cap)
        a, b = ref.step(0.02 * k, Z), held.step(0.02 * k, Z)
        held.set_solver_limits(max_iter=RhcTuning().max_iter)
        if same:
            np.testing.assert_allclose(b.plan_forces, a.plan_forces, atol=2e-3)

    while b.hold != "osqp":  # past the hard stretch of Example 2's cold start (a few ticks)
        tick(same=False)
        assert k < 40
    for _ in range(10):  # the plans of the two meet again (the stretch's DAQP plans were exact)
        tick(same=False)
    assert b.hold == "osqp" and b.solver == "osqp"
    tick(cap=1)  # a new stretch: OSQP's one capped iteration, then DAQP, and a hold of 3
    assert (b.solver, b.iterations, b.hard_tick, b.hold, held.qp.policy.held) == ("daqp", 1, True, "hold", 3)
    for j in range(1, 4):  # held: DAQP, OSQP untouched
        tick()
        assert (b.solver, b.iterations, b.hard_tick) == ("daqp", 0, True)
    assert b.hold == "retry"
    tick(cap=1)  # the retry, not finished: the next hold twice as long
    assert b.solver == "daqp" and b.iterations == 1 and held.qp.policy.held == 6
    for _ in range(6):
        tick()
    tick(cap=1)  # again: no longer than hard_hold_max
    assert held.qp.policy.held == 8
    for _ in range(8):
        tick()
    tick()  # the retry, OSQP's again and finished (a typical tick's iterations)
    assert b.solver == "osqp" and not b.hard_tick and 1 < b.iterations <= RhcTuning().retry_iter
    assert b.hold == "osqp"
    tick(cap=1)  # a new stretch: the first hold again
    assert held.qp.policy.held == 3


def test_with_a_time_budget_every_tick_tries_osqp_first():
    """The budget is OSQP's timer: after a hard tick, the next one still goes to OSQP (it would
    skip OSQP, and the budget, without one)."""
    sc = example2()
    ctl = RecedingHorizonController(sc.circle, ControllerSettings(estimator="none", time_budget_s=1.0,
                                                                  tuning=RhcTuning(qp_solver="osqp")))
    out = ctl.step(0.0, np.array(sc.z0))
    ctl.set_solver_limits(max_iter=1)
    out = ctl.step(0.02, 0.8 * out.plan[0] + 0.2 * out.plan[1])  # hard: DAQP
    hard = ctl.hard_ticks
    ctl.set_solver_limits(max_iter=RhcTuning().max_iter)
    out = ctl.step(0.04, 0.8 * out.plan[0] + 0.2 * out.plan[1])
    assert out.solver == "osqp" and out.iterations > 1 and ctl.hard_ticks == hard  # OSQP ran and finished


def test_time_budget_overrun_takes_the_fallback_path():
    st = ControllerSettings(time_budget_s=1e-9, tuning=RhcTuning(qp_solver="osqp"))  # OSQP's timer
    ctl = RecedingHorizonController(CIRCLE, st)
    out = ctl.step(0.0, np.array(example2().z0))
    assert out.qp_failed and out.mode == "fallback_lqr"
    assert "time limit" in out.qp_status


def test_nan_state_never_reaches_the_solver():
    ctl = RecedingHorizonController(CIRCLE, ControllerSettings())
    good = ctl.step(0.0, np.array(example1().z0))
    out = ctl.step(0.02, np.array([np.nan, 0, 0, 0, 0, 0]))
    assert out.qp_failed and out.mode == "fallback_plan" and out.qp_status == "non-finite state"
    np.testing.assert_allclose(out.forces, good.plan_forces[0])
    with pytest.raises(ValueError, match=r"state has shape \(5,\)"):
        ctl.step(0.04, np.zeros(5))


def test_new_circle_is_tracked_with_constraints_kept():
    st = ControllerSettings()
    sc = example1()
    new = reference_circle(1.5, 0.7, 0.0)
    log = fly(sc, st, controller=RecedingHorizonController(sc.circle, st), reference_changes=[(10.0, new)])
    r = np.hypot(log.X_steps[:, 0], log.X_steps[:, 1])
    assert r.min() >= 0.8 - 1e-3 and r.max() <= 3.0 + 1e-3
    assert log.qp_failures == 0
    assert log.circles[499] is sc.circle and log.circles[500] is new
    assert abs(np.hypot(*log.X[-1, :2]) - 1.5) < 0.02


def test_cost_from_a_gain_by_inverse_optimality():
    A, B = linearize_polar(CIRCLE)
    K = -scipy.signal.place_poles(A, B, (-1, -1.5, -2, -2.5, -3, -3.5)).gain_matrix
    st = ControllerSettings(gain=tuple(map(tuple, K)))
    ctl = RecedingHorizonController(CIRCLE, st)
    K2, _ = lqr(A, B, ctl.Q, ctl.R)
    np.testing.assert_allclose(K2, K, atol=1e-8)
    log = fly(example1(), st, controller=ctl)
    assert log.qp_failures == 0
    assert np.linalg.norm(log.Z[-1] - CIRCLE.state(log.t[-1])) < 0.1


@pytest.mark.parametrize("scheme", [{}, PAPER_RHC], ids=["default", "paper"])
def test_clockwise_mirror_of_example2_costs_the_same(scheme):
    """The mirror image (xi < 0, beta mirrored) is the same flight: same cost, same convergence."""
    import math

    from rhcflight.common.scenario import Scenario

    st = ControllerSettings(**scheme)
    a, _, _ = run_spec(ScenarioSpec(example2(), settings=st))
    c = reference_circle(2.0, -0.7)
    mirror = Scenario("mirror", c, (1.0, 3.0 * math.pi / 4.0, c.theta0, 0.0, 0.0, 0.0))
    b, _, _ = run_spec(ScenarioSpec(mirror, settings=st))
    assert abs(a["cost"] - b["cost"]) <= 1e-6 * a["cost"]
    assert a["converged_s"] == b["converged_s"]


def test_every_node_is_scored_on_the_branch_nearest_the_nominal():
    """Wrapped (default): node k's reference beta and theta lie within pi of the nominal plan's, so
    every node is scored on its wrapped error. Continuous: the reference stays on one branch."""
    rng = np.random.default_rng(4)
    Zr0 = CIRCLE.state(0.1 * np.arange(31))
    Zbar = Zr0 + np.column_stack([np.zeros((31, 1)), np.cumsum(rng.normal(0, 1.0, (31, 2)), axis=0),
                                  np.zeros((31, 3))])
    Zbar[0] = Zr0[0]
    wrapped = RecedingHorizonController(CIRCLE, ControllerSettings())
    Zr, _ = wrapped.qp.branches(Zr0, Zbar)
    assert np.all(np.abs(Zbar[:, 1:3] - Zr[:, 1:3]) <= np.pi + 1e-12)
    assert np.abs(Zbar[:, 1:3] - Zr0[:, 1:3]).max() > 2 * np.pi  # the walk did leave the first branch
    np.testing.assert_allclose((Zr - Zr0) / (2 * np.pi), np.round((Zr - Zr0) / (2 * np.pi)), atol=1e-12)
    cont = RecedingHorizonController(CIRCLE, ControllerSettings(angle_cost="continuous"))
    Zc, c = cont.qp.branches(Zr0, Zbar)
    assert Zc is Zr0 and c is None


def test_continuous_angle_error_is_unwrapped_across_ticks():
    ctl = RecedingHorizonController(CIRCLE, ControllerSettings(angle_cost="continuous", estimator="none"))
    Z = CIRCLE.state(0.0)
    Z[1] -= 3.0
    assert ctl.error(Z, 0.0)[1] == pytest.approx(-3.0)
    ctl.step(0.0, Z)  # flown: the error the next one is unwrapped against
    Z = CIRCLE.state(0.02)
    Z[1] -= 3.3  # past -pi: wrapped would be +2.98, the flight's own error is -3.3
    assert ctl.error(Z, 0.02)[1] == pytest.approx(-3.3)


def test_continuous_angle_error_is_tracked_through_held_ticks():
    """With a plan every second, the ticks in between fly the held plan, yet each still unwraps
    the continuous error: at the update the heading error is the flight's own -3.5 rad, not the
    +2.78 rad that unwrapping against the previous update's error (0) would give."""
    ctl = RecedingHorizonController(CIRCLE, ControllerSettings(angle_cost="continuous", update_s=1.0))
    for k in range(51):  # the heading falls behind by 0.07 rad a tick: 3.5 rad at t = 1 s
        t = 0.02 * k
        Z = CIRCLE.state(t)
        Z[2] -= 0.07 * k
        out = ctl.step(t, Z)
        assert (out.qp_status == "plan held") == (0 < k < 50)
    # the next tick's error is unwrapped against that -3.5 (wrapped, it would be +2.78)
    Z = CIRCLE.state(1.02)
    Z[2] -= 3.57
    assert ctl.error(Z, 1.02)[2] == pytest.approx(-3.57)


def test_lti_branch_offsets_keep_the_model_periodic():
    """The LTI model with a node moved by 2 pi: the constant c_k equals minus the jump."""
    ctl = RecedingHorizonController(CIRCLE, ControllerSettings(model="lti"))
    Zr0 = CIRCLE.state(0.1 * np.arange(31))
    Zbar = Zr0.copy()
    Zbar[12:, 1] -= 2 * np.pi  # the nominal passes -pi at node 12
    Zr, c = ctl.qp.branches(Zr0, Zbar)
    np.testing.assert_allclose(Zr[12:, 1] - Zr0[12:, 1], -2 * np.pi)
    np.testing.assert_allclose(c[11], [0.0, 2 * np.pi, 0.0, 0.0, 0.0, 0.0])
    assert not np.any(np.delete(c, 11, axis=0))


def test_update_period_holds_the_plan_and_continuity_joins_the_plans():
    """--update 1.0 --force-continuity: forces piecewise constant on the plan's 0.1 s steps, a new
    plan only every second, and each starting with the force applied before it (jump <= 1e-6 N)."""
    st = ControllerSettings(update_s=1.0, force_continuity=True)
    sc = example2()
    ctl = RecedingHorizonController(sc.circle, st)
    log = fly(dataclasses.replace(sc, duration_s=6.0), st, controller=ctl)
    F = log.forces_raw
    steps = np.abs(np.diff(F, axis=0)).max(axis=1)  # steps[k]: from tick k to tick k + 1
    k = np.arange(1, len(F))
    changes = k[steps > 1e-6]
    assert np.all(changes % 5 == 0), changes  # only at the 0.1 s plan steps
    at_updates = steps[np.arange(50, len(F), 50) - 1]
    assert at_updates.max() <= 1e-6, at_updates
    r = np.hypot(log.X_steps[:, 0], log.X_steps[:, 1])
    assert r.min() >= 0.8 - 1e-3 and log.qp_failures == 0


@pytest.mark.parametrize("kw, message", [
    (dict(force_continuity=True), "force_continuity needs update_s"),
    (dict(update_s=5.0), r"update_s=5.0 s must lie in \[tick_s=0.02, horizon_s=3.0\] s"),
    (dict(angle_cost="unwrapped"), "angle_cost='unwrapped' must be 'wrapped' or 'continuous'"),
])
def test_bad_rhc_schemes_are_refused(kw, message):
    with pytest.raises(ValueError, match=message):
        ControllerSettings(**kw)


@pytest.mark.parametrize("kw, message", [
    (dict(retry_iter=0), r"retry_iter=0 must lie in \[1, 1e\+06\]"),
    (dict(hard_hold=20, hard_hold_max=10), r"hard_hold=20 must be in \[0, hard_hold_max=10\]"),
    (dict(hard_hold=-1), r"hard_hold=-1 ticks must lie in \[0, 100000\] ticks"),
    (dict(max_iter=2.5), "max_iter=2.5 must be a whole number"),
    (dict(kernels="fortran"), "kernels='fortran' must be 'compiled' or 'numpy'"),
])
def test_bad_tunings_are_refused(kw, message):
    with pytest.raises(ValueError, match=message):
        RhcTuning(**kw)


def test_the_controllers_own_error_is_tracking_error():
    """The RHC computes e(t) without circle.state (per-tick cost); it must be tracking_error's."""
    from rhcflight.common.reference import tracking_error

    rng = np.random.default_rng(7)
    ctl = RecedingHorizonController(CIRCLE, ControllerSettings())
    for _ in range(500):  # (wrapped: no error before it counts)
        t = rng.uniform(-100, 100)
        Z = CIRCLE.state(t) + rng.normal(0, 5, 6)
        np.testing.assert_allclose(ctl.error(Z, t), tracking_error(Z, CIRCLE, t), atol=1e-9)
    ctl.set_reference(CIRCLE.with_phase_at(3.0, 1.0))  # only the phase moved
    Z = CIRCLE.state(3.0)
    np.testing.assert_allclose(ctl.error(Z, 3.0), tracking_error(Z, ctl.circle, 3.0), atol=1e-12)


def test_a_new_circle_is_planned_for_at_the_next_tick_between_updates():
    st = ControllerSettings(update_s=1.0)
    ctl = RecedingHorizonController(CIRCLE, st)
    Z = CIRCLE.state(0.0)
    assert ctl.step(0.0, Z).qp_status == "solved"
    assert ctl.step(0.02, Z).qp_status == "plan held"
    ctl.set_reference(reference_circle(1.5, 0.7))
    out = ctl.step(0.04, Z)
    assert out.qp_status == "solved"
    assert out.plan[-1, 0] == pytest.approx(1.5, abs=0.3)  # heading for the new radius
    assert ctl.step(0.06, Z).qp_status == "plan held"


def _flown(ctrl, prepare: bool, n: int = 120, skip=()):
    """Forces of ``n`` ticks of Example 2 against a crude plant (the plan's own prediction, nudged
    by seeded noise); ``prepare``: the next tick prepared after each step, as the processes do;
    ``skip``: ticks whose state never comes (the next one is a tick later than prepared for)."""
    rng = np.random.default_rng(3)
    Z = np.asarray(example2().z0, dtype=float)
    tick = ctrl.settings.tick_s
    out = []
    k = 0
    while len(out) < n:
        if k in skip:
            k += 1
            continue
        o = ctrl.step(k * tick, Z)
        if prepare:
            ctrl.prepare((k + 1) * tick)
        out.append(o.forces.copy())
        Z = o.plan[0] + 0.2 * (o.plan[1] - o.plan[0]) + 1e-3 * rng.standard_normal(6)
        k += 1
    return np.array(out)


@pytest.mark.parametrize("estimator", ["none", "kf"])
@pytest.mark.parametrize("skip", [(), (40, 41)])
def test_preparing_ahead_flies_as_not_preparing(estimator, skip):
    """The preparation phase moves work off the state-to-forces path, not the result: a step
    that finds nothing prepared for it prepares first (the estimator's target moves there too).
    To rounding: OSQP's matrix updates (one more when a prepared state never comes) rescale it."""
    from rhcflight.autopilot.factory import make_controller

    st = ControllerSettings(estimator=estimator)
    ahead = _flown(make_controller(example2().circle, st), prepare=True, skip=skip)
    lazy = _flown(make_controller(example2().circle, st), prepare=False, skip=skip)
    assert np.abs(ahead - lazy).max() <= 1e-9
    assert np.ptp(ahead, axis=0).max() > 0.1  # a real flight, not a constant


def test_a_prepared_step_only_solves_and_a_late_state_is_prepared_for_anew():
    clock_t = [0.0]

    def clock():
        clock_t[0] += 1e-6
        return clock_t[0]

    st = ControllerSettings(tuning=RhcTuning(scout="off"))  # the clock counts calls: one path through the tick
    ctl = RecedingHorizonController(example2().circle, st, clock=clock)
    Z = np.asarray(example2().z0, dtype=float)
    o = ctl.step(0.0, Z)
    assert ctl.phase_s["prepare"] == 0.0  # the cold start: nothing to prepare from
    ctl.prepare(st.tick_s)
    assert ctl.prepared_for == st.tick_s
    o = ctl.step(st.tick_s, o.plan[0] + 0.2 * (o.plan[1] - o.plan[0]))
    assert ctl.prepared_for is None and ctl.phase_s["prepare"] > 0.0  # the preparation's time, used
    used = ctl.phase_s["prepare"]
    ctl.prepare(2 * st.tick_s)
    ctl.step(3 * st.tick_s, o.plan[1])  # a state lost: this one is a tick later than prepared for
    assert ctl.phase_s["prepare"] > 0.0 and ctl.phase_s["prepare"] != used  # prepared anew, for it


def test_every_controller_keeps_the_contract():
    """The LQR law, the RHC, either under the estimator, and the oracle's open loop: the Controller
    protocol (control.py), and a mode of the Mode enum that still compares as its text."""
    from rhcflight.autopilot.control import ControlOutput, Controller, LqrController, Mode
    from rhcflight.autopilot.factory import make_controller
    from rhcflight.autopilot.oracle import OpenLoopForces

    ctrls = [make_controller(CIRCLE, ControllerSettings(controller=c, estimator=e))
             for c in ("lqr", "rhc") for e in ("none", "kf")]
    ctrls.append(OpenLoopForces(np.ones((3, 2)), 0.1, np.eye(6), np.eye(2), CIRCLE))
    for c in ctrls:
        assert isinstance(c, Controller), type(c)
        out = c.step(0.0, np.asarray(example1().z0))
        assert isinstance(out.mode, Mode) and out.mode in ("lqr", "rhc", "open_loop")
        # every field there (ControlOutput.solved and with_forces build the output without __init__)
        assert set(vars(out)) == {f.name for f in dataclasses.fields(ControlOutput)}, type(c)
        c.prepare(0.02)
    assert [c.PREPARES for c in ctrls] == [False, False, True, True, False]
    assert LqrController.PREPARES is False and Mode.FALLBACK_LQR == "fallback_lqr" and f"{Mode.RHC}" == "rhc"
