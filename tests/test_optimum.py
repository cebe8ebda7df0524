"""rhc-optimum, the optimal-control oracle (CasADi + IPOPT), as a real process."""

import numpy as np
import pytest

from rhcflight.autopilot.oracle import OpenLoopForces, OracleProblem
from rhcflight.common.scenario import example2

from .conftest import run_script, summary_of


def test_oracle_reaches_the_known_optimum_of_example2(sim):
    """An outside solve of Example 2 (25 starts) found 70.57 and 15.08 s; so must ours, and the
    RHC must come within 5% of it."""
    s = summary_of(run_script("rhc-optimum", "--scenario", "example2", "--starts", "2", "--json"))
    assert (s["controller"], s["window_s"], s["starts"], s["ticks"]) == ("optimum", 40.0, 2, 1500)
    assert abs(s["cost"] - 70.57) <= 0.01 * 70.57
    assert abs(s["converged_s"] - 15.08) <= 0.1
    assert s["radius_violation_m"] <= 1e-3 and s["force_violation_n"] <= 1e-6
    assert s["nlp_floor_min_m"] >= 0.8 - 1e-6
    assert s["best_start"] in (0, 1) and len(s["start_objectives"]) == 2
    rhc = sim("--scenario", "example2")
    assert rhc["cost"] / s["cost"] <= 1.05


def test_a_window_of_no_whole_number_of_steps_is_refused():
    sc = example2()
    with pytest.raises(ValueError, match="whole number"):
        OracleProblem(sc.circle, sc.z0, sc.params, 1.05, 0.1, np.eye(6), np.eye(2))


def test_open_loop_forces_hold_each_step():
    ol = OpenLoopForces(np.array([[1.0, 2.0], [3.0, 4.0]]), 0.1, np.eye(6), np.eye(2))
    assert list(ol.step(0.0, None).forces) == [1.0, 2.0]
    assert list(ol.step(0.0999, None).forces) == [1.0, 2.0]
    assert list(ol.step(0.1, None).forces) == [3.0, 4.0]
    assert list(ol.step(5.0, None).forces) == [3.0, 4.0]  # the last held
    with pytest.raises(ValueError, match="cannot change its reference"):
        ol.set_reference(example2().circle)


def test_the_oracles_eq17_is_the_controllers():
    """The NLP's dynamics (CasADi) and the RHC's (numpy) are one equation: equal at random points."""
    from rhcflight.autopilot.oracle import polar_rates_casadi
    from rhcflight.common.vehicle import MVWT, polar_dynamics

    rng = np.random.default_rng(5)
    for _ in range(200):
        z = np.r_[rng.uniform(0.5, 3.0), rng.uniform(-7, 7, 2), rng.normal(0, 1, 3)]
        u = rng.uniform(0, 5, 2)
        np.testing.assert_allclose(np.asarray(polar_rates_casadi(z, u, MVWT)).ravel(), polar_dynamics(z, u, MVWT),
                                   rtol=1e-13, atol=1e-13)
