"""Offset-free tracking in-process: the Kalman filter's known answers, the biased target, the
sensor model, and Example 2 flown against each plant mismatch and the camera sensor."""

import dataclasses
import math

import numpy as np
import pytest

from rhcflight.autopilot.estimator import DisturbanceKF, ForceHistory, total_bias
from rhcflight.autopilot.prediction import rk4_step
from rhcflight.common.reference import ReferenceCircle
from rhcflight.common.scenario import (ControllerSettings, EstimatorSettings, PlantSettings, Scenario, ScenarioSpec,
                                          SensorSettings, example2, kf_for_sensor)
from rhcflight.common.vehicle import MVWT, polar_dynamics
from rhcflight.ground.harness import run_spec, true_tracking
from rhcflight.sitl.simulator import SitlConfig, Simulator

CAMERA = SensorSettings(pos_noise_m=0.01, angle_noise_rad=0.02, vel_noise=0.02, meas_rate_hz=60.0, latency_s=0.03)


def _spec(duration=40.0, plant=PlantSettings(), sensor=SensorSettings(), **settings):
    sc = example2()
    st = ControllerSettings(**settings)
    st = dataclasses.replace(st, kf=kf_for_sensor(st.kf, sensor))
    return ScenarioSpec(Scenario(sc.name, sc.circle, sc.z0, duration), st, plant, sensor)


@pytest.mark.parametrize("xi", [0.7, -0.7])
def test_the_biased_circle_is_an_equilibrium_of_the_biased_model(xi):
    c = ReferenceCircle(2.0, xi).with_bias((0.1, -0.02, 0.5))
    f = polar_dynamics(c.state(0.0), np.array(c.trim_forces), c.params, bias=np.array(c.accel_bias))
    np.testing.assert_allclose(f, [0.0, xi, xi, 0.0, 0.0, 0.0], atol=1e-12)
    plain = ReferenceCircle(2.0, xi)
    assert plain.with_bias((0.0, 0.0, 0.0)).theta0 == plain.theta0  # no bias: the paper's circle exactly


def test_the_filter_finds_a_constant_disturbance():
    """Known answer: the biased model flown open loop, measured exactly; the filter's disturbance
    converges to the one the data were made with (polar bias and floor-frame force apart)."""
    p = MVWT
    # a wide prior on the push (the default's 0.02 m/s^2 reads an early error as b first:
    # docs/estimation.md): this is the model's identifiability, not the prior's
    kf = DisturbanceKF(p, EstimatorSettings(force_std0=0.2))
    b_true, f_true = np.array([0.15, -0.01, 0.8]), np.array([0.04, -0.03])
    Z = np.array(example2().z0, dtype=float)
    h = 0.02
    forces = ForceHistory()
    kf.reset(0.0, Z)
    rng = np.random.default_rng(0)
    x = np.concatenate([Z, b_true, f_true])
    for k in range(1, 1500):
        u = np.array([4.2, 3.8]) + 0.5 * rng.standard_normal(2)  # a rich input: everything observable
        forces.add((k - 1) * h, u)
        x = kf.rk4(x, u, h)  # the true system: the filter's own model with the true disturbance
        kf.update(k * h, x[:6], forces)
    np.testing.assert_allclose(kf.x[6:9], b_true, atol=0.02)
    np.testing.assert_allclose(kf.x[9:11], f_true, atol=0.01)
    np.testing.assert_allclose(kf.bias, total_bias(np.concatenate([kf.x[:6], b_true, f_true])), atol=0.02)


def test_the_filters_model_is_the_rhcs_rk4_step():
    kf = DisturbanceKF(MVWT, EstimatorSettings())
    x = np.r_[np.array(example2().z0) + 0.1, 0.1, -0.02, 0.5, 0.0, 0.0]
    np.testing.assert_allclose(kf.rk4(x, np.array([3.0, 4.0]), 0.02)[:6],
                               rk4_step(x[:6], np.array([3.0, 4.0]), 0.02, MVWT, x[6:9])[0], atol=1e-14)


def test_force_history_segments_cover_the_interval_with_the_force_of_each_tick():
    fh = ForceHistory()
    fh.add(0.0, [1.0, 1.0])
    fh.add(0.02, [2.0, 2.0])
    seg = list(fh.segments(0.01, 0.04, 0.02))
    assert [round(h, 12) for _, h in seg] == [0.01, 0.02] and [u[0] for u, _ in seg] == [1.0, 2.0]
    assert list(fh.segments(0.03, 0.03, 0.02)) == []


def test_the_sensor_is_late_slow_noisy_and_seeded():
    st = SensorSettings(pos_noise_m=0.01, meas_rate_hz=10.0, latency_s=0.03)
    spec = ScenarioSpec(example2(), sensor=st)
    sims = [Simulator(SitlConfig(spec, seed=4)) for _ in range(2)]
    got = [[], []]
    for k in range(60):
        for i, sim in enumerate(sims):
            got[i].append(sim.measurement().copy())
            sim.step([4.0, 4.0], fans_on=True)
    np.testing.assert_array_equal(got[0], got[1])  # the same seed, the same noise
    m = np.array(got[0])
    new = [k for k in range(1, 60) if not np.array_equal(m[k], m[k - 1])]
    assert new[:3] == [7, 12, 17]  # a sample every 0.1 s (5 ticks), each 0.03 s late: 0.1 + 0.03 -> tick 7
    assert sims[0].sensor.samples == 1 + 12  # t = 0, then 0.1 ... 1.2 s
    ideal = Simulator(SitlConfig(ScenarioSpec(example2())))
    assert ideal.measurement() is ideal.plant.X  # the ideal sensor is the true state itself


@pytest.mark.parametrize("plant", [
    PlantSettings(mass_scale=0.8), PlantSettings(mass_scale=1.2), PlantSettings(inertia_scale=1.3),
    PlantSettings(fan_gain=(0.9, 1.1)), PlantSettings(disturbance_force_n=(0.3, -0.2)),
], ids=["mass0.8", "mass1.2", "inertia1.3", "fans", "force"])
def test_offset_free_tracking_of_each_mismatch(plant):
    s, log, _ = run_spec(_spec(plant=plant))
    # offset-free: to the target (a circle the disturbed vehicle can hold, chosen by the cost or
    # the commanded one with the heading the true vehicle needs on it); against the commanded
    # circle itself the state stays off (mass x1.2: |e| 0.15 with the cost's target, 0.09 with track)
    assert s["target_final_error"] < 0.05 and s["target_converged_s"] is not None and s["target_converged_s"] <= 25.0
    assert s["radius_violation_m"] <= 1e-3 and s["force_violation_n"] <= 1e-6 and s["qp_failures"] == 0
    assert s["true_tracking"]["final_error"] < 0.05
    assert s["plant"] == dataclasses.asdict(plant)


def test_without_the_estimator_a_heavier_vehicle_never_converges():
    s, _, _ = run_spec(_spec(plant=PlantSettings(mass_scale=1.2), estimator="none"))
    assert s["converged_s"] is None and s["final_error"] > 0.4


@pytest.mark.parametrize("plant", [PlantSettings(), PlantSettings(mass_scale=1.2)], ids=["nominal", "mass1.2"])
def test_the_camera_sensor(plant):
    s, log, _ = run_spec(_spec(plant=plant, sensor=CAMERA))
    assert s["r_min"] >= MVWT.r_min - 0.01 and s["qp_failures"] == 0
    assert true_tracking(log)["rms_error_last_10s"] < 0.05
    assert s["sensor"] == dataclasses.asdict(CAMERA)


def test_the_estimator_costs_nothing_on_the_nominal_flight():
    a, _, _ = run_spec(_spec(30.0))
    b, _, _ = run_spec(_spec(30.0, estimator="none"))
    assert a["estimator"] == "kf" and b["estimator"] == "none"
    assert abs(a["cost"] - b["cost"]) <= 0.01 * b["cost"]
    assert math.isclose(a["converged_s"], b["converged_s"], abs_tol=0.1)


@pytest.mark.parametrize("kw, message", [
    (dict(fan_gain=(2.0, 1.0)), r"fan_gain=2 must lie in \[0.5, 1.5\]"),
    (dict(disturbance_force_n=(9.0, 0.0)), r"disturbance_force_n=9 N must lie in \[-5, 5\] N"),
])
def test_bad_plants_name_the_value_and_the_limit(kw, message):
    with pytest.raises(ValueError, match=message):
        PlantSettings(**kw)
