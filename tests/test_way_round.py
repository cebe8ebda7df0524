"""The short way round (issue 25): scouting candidate plans where a plan commits, the wide sweep
draw, and the summary scored on the true state (in-process flights; the oracle's own tests are in
test_optimum.py)."""

import dataclasses
import math

import numpy as np
import pytest

from rhcflight.autopilot import scout
from rhcflight.autopilot.factory import make_controller
from rhcflight.common.reference import check_reference, reference_circle
from rhcflight.common.scenario import ControllerSettings, PlantSettings, Scenario, ScenarioSpec, example2
from rhcflight.common.settings import EstimatorSettings, RhcTuning
from rhcflight.common.vehicle import MVWT
from rhcflight.ground.harness import run_spec
from rhcflight.ground.sweep import sweep_specs, wide_flights, xi_limit

OFF = RhcTuning(scout="off")

#: 0.3 m outside the obstacle, nose and velocity pointing at it (away from the circle): the
#: issue's second case, reconstructed (the whole-window optimum: 36.5, rhc-optimum).
AT_OBSTACLE = Scenario("at_obstacle", reference_circle(2.0, 0.7), (1.1, 1.0, 1.0 + math.pi, -0.15, 0.0, 0.0), 30.0)


def test_scouting_takes_the_cheap_way_round_from_a_start_at_the_obstacle():
    on, _, _ = run_spec(ScenarioSpec(AT_OBSTACLE, ControllerSettings()))
    off, _, _ = run_spec(ScenarioSpec(AT_OBSTACLE, ControllerSettings(tuning=OFF)))
    assert on["radius_violation_m"] <= 1e-3 and on["converged_s"] is not None
    assert on["cost"] < 0.5 * off["cost"], (on["cost"], off["cost"])  # 36.8 against 105.3 on 2026-12-21
    assert on["cost"] < 1.03 * 36.49  # rhc-optimum's


def test_scouting_leaves_example2_no_worse():
    s, _, _ = run_spec(ScenarioSpec(example2(), ControllerSettings()))
    assert s["cost"] <= 70.6287 and s["converged_s"] <= 15.46 + 1e-9


def test_the_candidates_go_each_way_and_the_scouting_keeps_the_best_it_refined():
    sc = AT_OBSTACLE
    ctrl = make_controller(sc.circle, ControllerSettings(estimator="none"))
    out = ctrl.step(0.0, np.array(sc.z0))
    seen = ctrl.scouted
    assert seen["candidates"] == 10  # the trim and 9 LQR closed loops (no warm plan yet)
    assert sorted(seen["first_round"]) == list(range(10))  # every candidate gets the first round
    assert len(seen["refined"]) == scout.REFINED and seen["chosen"] == min(seen["refined"], key=seen["refined"].get)
    assert all(seen["first_round"][c] <= seen["first_round"][0] for c in seen["refined"])  # the finalists: the best
    assert seen["chosen"] != 0  # here another way round wins (the trim's basin costs 105, the optimum 36.5)
    assert out.mode == "rhc"


def test_a_new_circle_and_a_fallback_scout_again():
    sc = example2()
    ctrl = make_controller(sc.circle, ControllerSettings(estimator="none"))
    ctrl.step(0.0, np.array(sc.z0))
    first = ctrl.scouted
    ctrl.step(0.02, np.array(sc.z0))
    assert ctrl.scouted is first  # warm: no scouting
    ctrl.set_reference(reference_circle(1.5, -0.5))
    ctrl.step(0.04, np.array(sc.z0))
    assert ctrl.scouted is not first
    second = ctrl.scouted
    ctrl.step(0.06, np.full(6, np.nan))  # a fallback tick
    ctrl.step(0.08, np.array(sc.z0))
    assert ctrl.scouted is not second


def test_the_wide_draw_is_seeded_flyable_and_covers_both_directions():
    a, b = wide_flights(60, 7), wide_flights(60, 7)
    assert [(c.rho, c.xi, z) for c, z in a] == [(c.rho, c.xi, z) for c, z in b]
    assert [z for _, z in wide_flights(5, 8)] != [z for _, z in a[:5]]
    xis = [c.xi for c, _ in a]
    assert min(xis) < 0 < max(xis)
    for c, z in a:
        check_reference(c)  # within the trim margin
        assert abs(c.xi) <= xi_limit(c.rho, MVWT) + 1e-9
        assert MVWT.r_min + 0.1 <= z[0] <= MVWT.r_max - 0.1
    assert max(abs(z[3]) for _, z in a) > 0.1 and max(abs(z[5]) for _, z in a) > 0.5  # moving starts
    specs = sweep_specs(ScenarioSpec(example2(), ControllerSettings()), 3, 7, "wide")
    assert [s.scenario.circle.xi for s in specs] == xis[:3]


def test_the_summary_scores_the_true_state_against_the_commanded_circle():
    # the commanded radius held (track): the true state then stays the heading's 0.09 rad off the
    # commanded circle (the cost's own target moves the radius too: tests/test_target.py)
    spec = ScenarioSpec(example2(), ControllerSettings(kf=EstimatorSettings(target="track")),
                        plant=PlantSettings(mass_scale=1.2))
    s, log, _ = run_spec(spec)
    # what the controller flew (its estimate against the target it moved) beside it
    assert s["target_cost"] < s["cost"] and s["target_converged_s"] < s["converged_s"]
    assert s["target_final_error"] < s["final_error"]
    nominal, _, _ = run_spec(dataclasses.replace(spec, settings=ControllerSettings(estimator="none"),
                                                 plant=PlantSettings()))
    assert "target_cost" not in nominal  # it flew the truth against the commanded circle


def test_the_plan_cost_weighs_a_full_q_as_the_qp_does():
    """A cost from a gain K (inverse optimality) has off-diagonal Q: the plans' score (the SQP's
    line search, the scouting) counts them as the QP's objective does."""
    from rhcflight.autopilot.sqp import PlanProblem, plan_cost

    rng = np.random.default_rng(4)
    M = rng.normal(size=(6, 6))
    Qd, Rd, P = M @ M.T, np.eye(2), np.eye(6)
    pb = PlanProblem(3, 0.1, MVWT, 0.08, None, Qd, Rd, P, np.array([1.0, 1.0]), 100.0, 1.0, 0.0, True, 1, 1e-3,
                     None, None)
    Z = np.column_stack([np.full(4, 2.0), rng.uniform(-1, 1, (4, 5))])
    U = rng.uniform(0.5, 1.5, (3, 2))
    Zr = np.zeros((4, 6)); Zr[:, 0] = 2.0
    d = Z - Zr
    expected = sum(d[k] @ Qd @ d[k] for k in range(3)) + sum((U[k] - 1.0) @ (U[k] - 1.0) for k in range(3)) + d[3] @ d[3]
    assert float(plan_cost(pb, Z, U, Zr)) == pytest.approx(expected, rel=1e-12)
