"""rhc-optimum, the optimal-control oracle (CasADi + IPOPT), as a real process."""

import dataclasses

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


def test_the_oracles_plant_is_the_sitls_with_fan_gains_a_force_and_a_torque():
    """The NLP's plant (gains, a floor-frame force, a torque: every plant option rhc-optimum
    accepts) flies as the SITL's integrator does, to integration accuracy."""
    from rhcflight.autopilot.oracle import _build, _rollout
    from rhcflight.common.vehicle import MVWT, cartesian_to_polar
    from rhcflight.sitl.plant import Plant

    sc = example2()
    gain, force, torque = (0.9, 1.1), (0.3, -0.2), 0.02
    pb = OracleProblem(sc.circle, sc.z0, MVWT, 0.5, 0.001, np.eye(6), np.eye(2), fan_gain=gain, force=force,
                       torque=torque)
    U = np.tile([2.0, 1.5], (pb.n, 1))
    Z = _rollout(pb, _build(pb, with_solver=False)[2], U)
    plant = Plant(MVWT, sc.z0, dt_int=0.001)
    plant.advance(np.array([2.0 * gain[0], 1.5 * gain[1]]), 0.5, disturbance=force, torque=torque)
    np.testing.assert_allclose(Z[-1], cartesian_to_polar(plant.X, beta_near=Z[-1, 1]), atol=1e-9)
    # and the force matters: without it the same forces end elsewhere
    Z0 = _rollout(dataclasses.replace(pb, force=(0.0, 0.0)), _build(dataclasses.replace(pb, force=(0.0, 0.0)),
                                                                     with_solver=False)[2], U)
    assert np.abs(Z0[-1] - Z[-1]).max() > 1e-3


def test_turn_starts_wind_each_way():
    """The 9 turn starts: state guesses from the start to the circle, a turn apart in beta and in
    theta, every one starting at the start."""
    from rhcflight.autopilot.oracle import turn_starts
    from rhcflight.common.vehicle import MVWT

    sc = example2()
    pb = OracleProblem(sc.circle, sc.z0, MVWT, 20.0, 0.1, np.eye(6), np.eye(2))
    starts = turn_starts(pb)
    assert len(starts) == 9
    Zr = pb.reference()
    mid = np.array([(Z[25, 1:3] - Zr[25, 1:3]) / (2 * np.pi) for Z, U in starts])  # 2.5 s in: half the error left
    assert all(np.allclose(Z[0], sc.z0) and np.allclose(Z[-1], Zr[-1]) and U.shape == (200, 2) for Z, U in starts)
    np.testing.assert_allclose(np.diff(mid.reshape(3, 3, 2), axis=0)[..., 0], 0.5, atol=1e-9)  # beta, a -> a + 1
    np.testing.assert_allclose(np.diff(mid.reshape(3, 3, 2), axis=1)[..., 1], 0.5, atol=1e-9)  # theta, b -> b + 1


def test_the_oracle_knows_the_push_it_flies_against():
    """With a floor-frame force the optimum's forces, flown open loop on the true plant, keep the
    floor (an oracle blind to the force went 1.22 m through the wall), and the RHC + filter come
    within 5% of it, both scored on the true state against the commanded circle."""
    push = ("--disturbance-force", "0.3,-0.2")
    s = summary_of(run_script("rhc-optimum", "--scenario", "example2", "--starts", "2", *push, "--json"))
    assert s["radius_violation_m"] <= 1e-3 and s["starts_converged"] >= 1 and s["starts_reached_best"] >= 1
    rhc = summary_of(run_script("rhc-sim", "--scenario", "example2", *push, "--json"))
    assert s["cost"] <= rhc["cost"] <= 1.05 * s["cost"]


def test_the_oracle_sweep_reports_the_gap_per_flight(tmp_path):
    p = run_script("rhc-optimum", "--sweep", "2", "--seed", "7", "--starts", "3", "--duration", "8", "--jobs", "2",
                   "--plot", str(tmp_path), "--json", timeout=600)
    r = summary_of(p)
    assert (r["flights"], r["seed"], r["draw"], r["starts"]) == (2, 7, "wide", 3)
    assert len(r["per_flight"]) == 2 and r["optimum_solved"] + sum(
        f["optimum"] is None for f in r["per_flight"]) == 2
    for f in r["per_flight"]:
        if f["optimum"] is not None:
            assert f["rhc_ratio"] == f["rhc"] / f["optimum"] and f["starts_converged"] <= 3
    assert r["rhc"]["median"] is None or r["rhc"]["max"] >= r["rhc"]["median"]
    assert (tmp_path / "optimum_sweep_ratio.png").stat().st_size > 1000
