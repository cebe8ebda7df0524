"""Damage in flight (issue 27, part): the SITL's fan faults and camera dropout (pure, in process),
the settings' rules, the sweep's faults."""

import dataclasses

import numpy as np
import pytest

from rhcflight.common.scenario import PlantSettings, ScenarioSpec, SensorSettings, example2
from rhcflight.ground.harness import run_spec
from rhcflight.sitl.simulator import SitlConfig, Simulator

TRIM = (2.0, 2.0)  # a command inside the fans' range


def test_a_fan_fault_steps_the_gain_and_a_stuck_fan_ignores_its_command():
    from rhcflight.sitl.plant import FanActuators
    from rhcflight.common.vehicle import MVWT

    fans = FanActuators(MVWT)
    assert fans.update([2.0, 3.0], 0.02).tolist() == [2.0, 3.0]
    fans.set_gain((1.0, 0.6))
    assert fans.update([2.0, 3.0], 0.02) == pytest.approx([2.0, 1.8])
    fans.stuck = (1, 3.75)
    assert fans.update([2.0, 0.0], 0.02).tolist() == [2.0, 3.75] and fans.forces.tolist() == [2.0, 0.0]
    # in the simulator: from the first tick at or after the time
    spec = ScenarioSpec(example2(), plant=PlantSettings(fan_fault=(0.5, 1.0, 0.6), fan_stuck=(1.0, 0.0, 4.0)))
    sim = Simulator(SitlConfig(spec))
    gains, stuck = [], []
    while sim.t < 1.5:
        sim.step(np.array(TRIM), fans_on=True)
        gains.append((round(sim.t - 0.02, 2), tuple(sim.fans.gain)))
        stuck.append(sim.fans.stuck)
    assert dict(gains)[0.48] == (1.0, 1.0) and dict(gains)[0.5] == (1.0, 0.6)
    assert stuck[49] is None and stuck[50] == (0, 4.0)


def test_a_damaged_flight_differs_from_the_nominal_only_after_its_fault_and_repeats_exactly():
    spec = ScenarioSpec(dataclasses.replace(example2(), duration_s=6.0),
                        plant=PlantSettings(fan_fault=(4.0, 1.0, 0.6)))
    a, la, _ = run_spec(spec)
    b, lb, _ = run_spec(spec)
    n, _, _ = run_spec(dataclasses.replace(spec, plant=PlantSettings()))
    _, ln, _ = run_spec(dataclasses.replace(spec, plant=PlantSettings()))
    k = int(4.0 / 0.02)
    assert np.array_equal(la.X[: k + 1], ln.X[: k + 1]) and not np.allclose(la.X[k + 5:], ln.X[k + 5:])
    assert np.array_equal(la.X, lb.X) and a["cost"] == b["cost"]  # seeded: the same flight
    assert tuple(a["plant"]["fan_fault"]) == (4.0, 1.0, 0.6) and "plant" not in n  # in the summary's plant part


def test_a_camera_dropout_repeats_the_last_measurement_and_the_filter_flies_through_it():
    sensor = SensorSettings(dropout_s=(1.0, 1.5))
    sim = Simulator(SitlConfig(ScenarioSpec(example2(), sensor=sensor)))
    seen = []
    while sim.t < 2.0:
        seen.append((round(sim.t, 2), sim.measurement().copy()))
        sim.step(np.array(TRIM), fans_on=True)
    meas = dict(seen)
    assert all(np.array_equal(meas[t], meas[0.98]) for t in (1.0, 1.2, 1.48))  # the sample taken at 0.98 s
    assert not np.array_equal(meas[1.5], meas[1.48]) and not np.array_equal(meas[0.96], meas[0.98])
    s, _, _ = run_spec(ScenarioSpec(dataclasses.replace(example2(), duration_s=20.0), sensor=SensorSettings(
        dropout_s=(10.0, 10.5))))
    assert s["radius_violation_m"] <= 1e-3 and s["final_error"] < 0.05 and s["qp_failures"] == 0
    assert tuple(s["sensor"]["dropout_s"]) == (10.0, 10.5)


@pytest.mark.parametrize("kw,message", [
    ({"fan_fault": (-1.0, 1.0, 0.6)}, "--fan-fault -1,1,0.6: the time must be >= 0 s and each gain in [0, 1.5]"),
    ({"fan_fault": (5.0, 1.0, 2.0)}, "each gain in [0, 1.5]"),
    ({"fan_stuck": (5.0, 2.0, 3.0)}, "the side 0 (starboard) or 1 (port)"),
])
def test_bad_faults_name_the_option_and_the_rule(kw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        PlantSettings(**kw)
    with pytest.raises(ValueError, match="0 <= t0 < t1"):
        SensorSettings(dropout_s=(2.0, 1.0))


def test_the_fault_options_are_the_plants_and_the_sweep_draws_faults_reproducibly(capsys):
    from rhcflight.autopilot import app as ap_app
    from rhcflight.ground.sweep import sweep_faults

    with pytest.raises(SystemExit):
        ap_app.main(["--fan-fault", "20,1,0.6"])
    assert "--fan-fault is an option of rhc-sim and rhc-sitl, not of rhc-autopilot" in capsys.readouterr().err
    a, b = sweep_faults(50, 5, [PlantSettings()] * 50), sweep_faults(50, 5, [PlantSettings()] * 50)
    assert a == b and all(5.0 <= p.fan_fault[0] <= 25.0 for p in a)
    assert all(sorted(p.fan_fault[1:])[1] == 1.0 and 0.5 <= min(p.fan_fault[1:]) <= 1.0 for p in a)
    assert {p.fan_fault[1] < 1.0 for p in a} == {True, False}  # either fan
