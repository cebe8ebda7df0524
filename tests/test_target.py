"""The steady-state target calculation (autopilot/target.py): its minimum against a derivative-free
search, its bounds, and what it buys a flight under mismatch."""

import numpy as np
import pytest
from scipy.optimize import minimize

from rhcflight.autopilot.target import cost_optimal_target, steady_cost_rate
from rhcflight.common.scenario import ControllerSettings, EstimatorSettings, PlantSettings, ScenarioSpec, example2
from rhcflight.ground.harness import run_spec

CIRCLE = example2().circle
PAPER_Q, PAPER_R = np.diag([1.0, 1.0, 1.0, 10.0, 10.0, 1.0]), np.eye(2)
BOUNDS = dict(r_lo=0.805, r_hi=2.995, max_dr=0.3)


def test_no_disturbance_is_the_commanded_circle():
    assert cost_optimal_target(CIRCLE, (0.0, 0.0, 0.0), PAPER_Q, PAPER_R, **BOUNDS) == (0.0, 0.0)
    assert steady_cost_rate(CIRCLE, (0.0, 0.0, 0.0), PAPER_Q, PAPER_R) == pytest.approx(0.0, abs=1e-24)


@pytest.mark.parametrize("bias", [(-0.21, 0.0, 0.0), (0.18, 0.0, 0.0), (0.05, -0.03, 0.4)],
                         ids=["lighter", "heavier", "mixed"])
def test_the_minimum_of_a_full_weight_matches_a_derivative_free_search(bias):
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    Q, R = A @ A.T + np.eye(6), np.array([[2.0, 0.3], [0.3, 1.0]])  # off-diagonal: a cost from a gain K
    dr, db = cost_optimal_target(CIRCLE, bias, Q, R, steps=30, **BOUNDS)
    ref = minimize(lambda x: steady_cost_rate(CIRCLE, bias, Q, R, *x), [0.0, 0.0], method="Nelder-Mead",
                   options=dict(xatol=1e-10, fatol=1e-15)).x
    assert abs(dr) < 0.3 and (dr, db) == pytest.approx(tuple(ref), abs=1e-6)
    # two warm steps from one step off reach it, as the estimator calls it every tick
    near = cost_optimal_target(CIRCLE, bias, Q, R, start=(0.9 * dr, 0.9 * db), **BOUNDS)
    assert near == pytest.approx((dr, db), abs=1e-7)
    assert steady_cost_rate(CIRCLE, bias, Q, R, dr, db) < steady_cost_rate(CIRCLE, bias, Q, R)


def test_the_radius_stays_within_its_bounds():
    free = cost_optimal_target(CIRCLE, (-0.21, 0.0, 0.0), PAPER_Q, PAPER_R, steps=10, **BOUNDS)
    assert free[0] > 0.1  # the lighter vehicle's compromise is a wider circle ...
    capped = cost_optimal_target(CIRCLE, (-0.21, 0.0, 0.0), PAPER_Q, PAPER_R, steps=10,
                                 r_lo=0.805, r_hi=2.995, max_dr=0.05)
    assert capped[0] == 0.05  # ... held to max_dr
    floor = cost_optimal_target(CIRCLE, (-0.21, 0.0, 0.0), PAPER_Q, PAPER_R, steps=10,
                                r_lo=0.805, r_hi=2.04, max_dr=0.3)
    assert floor[0] == pytest.approx(0.04)  # ... and to the floor


def _flight(target: str, mass: float):
    return run_spec(ScenarioSpec(example2(), ControllerSettings(kf=EstimatorSettings(target=target)),
                                 PlantSettings(mass_scale=mass)))[0]


def test_a_heavier_vehicle_settles_on_the_cost_s_compromise():
    cost, track = _flight("cost", 1.2), _flight("track", 1.2)
    # scored on the true state against the commanded circle (rhc-sim's cost): the compromise is
    # cheaper (69.50 against 75.09, the clairvoyant optimum 68.49: rhc-optimum --mass-scale 1.2)
    assert cost["cost"] < track["cost"] - 3.0
    # it holds its own target, which is off the commanded radius (about 0.13 m inside)
    assert cost["target_final_error"] < 0.01 and cost["target_converged_s"] is not None
    assert cost["final_error"] > 0.1 > track["final_error"]
    assert cost["radius_violation_m"] == 0.0


def test_the_target_radius_stays_on_the_commanded_side_of_a_keepout():
    """A keep-out 0.08 m outside the commanded circle: a lighter vehicle's compromise (0.13 m
    wider) would cross it; the target stops the fences' margin short of it and the flight keeps it."""
    keep = ((0.0, 2.38, 0.3),)  # its edge 0.08 m outside rho = 2
    s, log, ctl = run_spec(ScenarioSpec(example2(), ControllerSettings(keepouts=keep), PlantSettings(mass_scale=0.8)))
    assert max(c.rho for c in log.circles) <= 2.38 - 0.3 - 0.05 + 1e-12
    assert s["fence_violation_m"] <= 1e-3 and s["radius_violation_m"] <= 1e-3
