"""Damage in flight (issue 27, part): the SITL's fan faults and camera dropout, the settings'
rules, the sweep's faults; the fan watch (autopilot/damage.py): the gains read off the filter's
disturbance, the detector, the degraded circle, flown in process against the SITL's plant."""

import dataclasses

import numpy as np
import pytest

from rhcflight.common.settings import RhcTuning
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


def test_the_fit_reads_a_fans_gain_off_the_disturbance_and_leaves_a_push_unexplained():
    import math

    from rhcflight.autopilot.damage import fan_gain_fit
    from rhcflight.common.vehicle import MVWT, polar_accelerations

    Z, u = (2.0, 0.3, 0.3 + 2.2, 0.0, 0.7, 0.7), (4.2, 3.75)
    c, s = math.cos(Z[2] - Z[1]), math.sin(Z[2] - Z[1])

    def acc(fs, fp):
        return np.array(polar_accelerations(Z[0], Z[3], Z[4], Z[5], fs + fp, fs - fp, c, s, MVWT))

    d = acc(u[0] * 1.0, u[1] * 0.6) - acc(*u)  # what the filter sees of a port fan at 0.6
    gains, residual = fan_gain_fit(Z, u, d, MVWT)
    assert gains == pytest.approx((1.0, 0.6), abs=1e-9) and residual < 1e-9
    assert fan_gain_fit(Z, u, np.zeros(3), MVWT) == ((1.0, 1.0), 0.0)
    _, residual = fan_gain_fit(Z, u, np.array([0.0, 0.2, 0.0]), MVWT)  # a push the fans cannot explain
    assert residual > 0.25


def test_the_detector_wants_one_weak_fan_held_and_the_circle_slows_to_what_it_can_hold():
    from rhcflight.autopilot.damage import HOLD_S, FanFaultDetector, degraded_circle

    det = FanFaultDetector()
    for k in range(20):  # a heavier vehicle: both fans alike, never a fault
        assert det.update(k * 0.1, (0.7, 0.72), 0.01) is None
    assert det.update(2.0, (1.0, 0.6), 0.01) is None and det.update(2.2, (1.0, 1.0), 0.01) is None  # a blip
    assert det.update(3.0, (1.0, 0.6), 0.01) is None and det.update(3.0 + HOLD_S / 2, (1.0, 0.6), 0.5) is None
    fault = None
    for k in range(10):
        fault = fault or det.update(4.0 + 0.1 * k, (1.02, 0.64), 0.01)
    assert fault is not None and (fault.t_s, fault.side) == (4.0, "port")
    assert fault.declared_s == pytest.approx(4.0 + HOLD_S)
    # a weaker estimate held: declared again, the first declaration kept
    again = [det.update(6.0 + 0.1 * k, (1.0, 0.59), 0.01) for k in range(8)]
    worse = next(f for f in again if f is not None)
    assert (worse.t_s, worse.declared_s, worse.gains) == (4.0, fault.declared_s, (1.0, 0.59))
    c = example2().circle
    assert degraded_circle(c, (1.0, 1.0), 0.0) is None  # within reach: nothing to degrade
    d = degraded_circle(c, fault.gains, 10.0)
    assert (d.rho, d.xi) == (c.rho, pytest.approx(0.574)) and d.state(10.0)[1] == pytest.approx(c.state(10.0)[1])
    fs, fp = d.trim_forces
    assert fp / 0.64 <= 4.5 < c.trim_forces[1] / 0.64  # the slower circle's trim within the weak fan's reach


def test_example2_with_a_weakened_port_fan_is_detected_degraded_and_held_where_todays_filter_is_not():
    """Issue 27's first must-show: port gain 1 -> 0.6 at 20 s, 60 s. The autopilot's tick against
    the SITL's plant: the floor kept, the fault declared within 2 s (CRITICAL STATUSTEXT), the
    circle slowed (the DEGRADED mode) and flown to within 0.05; with the fan watch off (today's
    filter) it ends 0.39 off."""
    from rhcflight.autopilot.commands import CommandHandler
    from rhcflight.autopilot.config import FlightConfig, GcsConfig
    from rhcflight.autopilot.gcs import GcsHandler
    from rhcflight.autopilot.tick import ControllerTick
    from rhcflight.common import link
    from rhcflight.common.link import mavlink
    from rhcflight.common.scenario import ControllerSettings, EstimatorSettings

    spec = ScenarioSpec(dataclasses.replace(example2(), duration_s=60.0), plant=PlantSettings(fan_fault=(20.0, 1.0, 0.6)))
    tk = ControllerTick(FlightConfig.of(spec, duration_given=True), clock=lambda: 0.0)
    h = CommandHandler(tk, "1")
    g = GcsHandler(GcsConfig(sysid=1), tk, h, mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
    sim, said = Simulator(SitlConfig(spec)), []
    while not sim.done:
        ans = tk.receive([(link.usec(sim.t), sim.plant.X.copy())]).answer
        sim.step(ans.forces, fans_on=ans.armed)
        said += [t for sev, t in tk.pop_events() if sev == 2 and t.startswith("fan fault")]
    s = {**tk.summary(), **sim.stats.fields()}
    f = s["fan_fault"]
    assert f["side"] == "port" and 20.0 < f["declared_s"] <= 22.0 and f["gains"][1] == pytest.approx(0.6, abs=0.03)
    # declared, then again as the estimate settled lower (each time said, the circle slowed more)
    assert 1 <= len(said) <= 3 and all("circle degraded to rho=2 m" in t for t in said)
    assert s["radius_violation_m"] <= 1e-3 and s["final_error"] < 0.05
    assert tk.circle.xi == f["degraded"]["xi"] < 0.7 and tk.circle.rho == 2.0
    assert g.heartbeat().custom_mode == 6 and tk.status()["degraded"]  # DEGRADED, over MAVLink and Zenoh
    ok, _ = h.handle("circle", b'{"rho": 1.8, "xi": 0.7}')  # a later circle is degraded the same way
    assert ok and tk.circle.rho == 1.8 and tk.circle.xi < 0.7 and tk.status()["degraded"]
    off = dataclasses.replace(spec, settings=ControllerSettings(kf=EstimatorSettings(fan_faults="off")))
    today, _, _ = run_spec(off)
    assert "fan_fault" not in today and today["final_error"] > 0.3 and today["radius_violation_m"] <= 1e-3


@pytest.mark.parametrize("plant", [PlantSettings(mass_scale=1.2), PlantSettings(mass_scale=0.8),
                                   PlantSettings(fan_gain=(0.9, 1.1))], ids=["mass1.2", "mass0.8", "fans0.9-1.1"])
def test_a_mismatched_vehicle_is_not_a_fan_fault(plant):
    """The robustness table's mismatches read as both fans alike or leave a residual: no fault
    declared, the flight the one of --fan-faults off."""
    from rhcflight.common.scenario import ControllerSettings, EstimatorSettings

    spec = ScenarioSpec(dataclasses.replace(example2(), duration_s=20.0), plant=plant)
    s, _, ctrl = run_spec(spec)
    off, _, _ = run_spec(dataclasses.replace(spec, settings=ControllerSettings(kf=EstimatorSettings(fan_faults="off"))))
    assert "fan_fault" not in s and s["cost"] == off["cost"]
    assert all(0.8 < g < 1.25 for g in ctrl.gains)


def test_the_joint_filter_estimates_each_fans_gain_with_its_uncertainty_and_the_plans_use_them():
    """The default filter (autopilot/fan_kf.py): port gain 1 -> 0.6 at 4 s of Example 2. Before the
    fault both gains read 1 within their band; 3 s after it they read (1, 0.6) within 0.03, their
    stds below 0.06; the fault is declared (weak, out of its 3-std band) within 1 s; the RHC's
    bound on the weak fan is 0.6 f_max and the command is the plan's force over the gain."""
    from rhcflight.common.scenario import ControllerSettings, EstimatorSettings

    spec = ScenarioSpec(dataclasses.replace(example2(), duration_s=7.0), plant=PlantSettings(fan_fault=(4.0, 1.0, 0.6)))
    before, _, c0 = run_spec(dataclasses.replace(spec, plant=PlantSettings(), scenario=dataclasses.replace(
        spec.scenario, duration_s=4.0)))
    g0, s0 = c0.kf.gains, c0.kf.gain_std
    assert all(abs(g - 1.0) < 3 * s for g, s in zip(g0, s0)) and "fan_fault" not in before
    s, log, ctrl = run_spec(spec)
    (gs, gp), (ss, sp) = ctrl.kf.gains, ctrl.kf.gain_std
    assert gs == pytest.approx(1.0, abs=0.03) and gp == pytest.approx(0.6, abs=0.03) and max(ss, sp) < 0.06
    assert s["fan_fault"]["side"] == "port" and 4.0 < s["fan_fault"]["declared_s"] < 5.0
    g = ctrl.kf.model_gains()
    assert ctrl.inner.qp.f_hi == pytest.approx(g * 5.0)  # the weak fan's range in the plans
    out = ctrl.step(7.0, log.Z_meas[-1])
    assert out.forces == pytest.approx(ctrl.inner.plan.U[0] / g)  # planned as given, commanded over the gain
    fit = dataclasses.replace(spec, settings=ControllerSettings(kf=EstimatorSettings(fan_model="fit")))
    s_fit, _, c_fit = run_spec(fit)
    assert not hasattr(c_fit.kf, "gains") and s_fit["fan_fault"]["declared_s"] > s["fan_fault"]["declared_s"]


def test_fan_limits_bound_every_planned_force_and_bad_limits_are_refused():
    from rhcflight.autopilot.rhc import RecedingHorizonController
    from rhcflight.common.scenario import ControllerSettings

    circle = example2().circle
    ctl = RecedingHorizonController(circle, ControllerSettings())
    ctl.qp.set_fan_limits([5.0, 2.5])
    out = ctl.step(0.0, np.array(example2().z0))
    assert out.mode == "rhc" and out.plan_forces[:, 1].max() <= 2.5 + 1e-3 and out.plan_forces[:, 0].max() > 2.5
    for bad in ([5.0, -1.0], [5.0, np.nan], [5.0], 5.0, "ab"):
        with pytest.raises(ValueError, match="fan limits .* must be two finite forces > 0 N"):
            ctl.qp.set_fan_limits(bad)
    assert ctl.qp.f_hi.tolist() == [5.0, 2.5]  # a refused limit changes nothing
    # a limit moved after the tick's QP was prepared (staged) still bounds that tick's plan: the
    # bounds are written at the next stage or finish (rhc_qp._TickBounds), whichever comes first
    # (the plan's forces are projected onto the box anyway: the QP's own answer is compared, with
    # that of a twin whose limit moved before its QP was staged)
    for solver in ("riccati", "osqp"):
        late, early = (RecedingHorizonController(circle, ControllerSettings(tuning=RhcTuning(qp_solver=solver)))
                       for _ in range(2))
        outs = []
        for ctl, before in ((late, False), (early, True)):
            ctl.step(0.0, np.array(example2().z0))
            if before:
                ctl.qp.set_fan_limits([5.0, 2.0])
            ctl.prepare(0.02)
            assert ctl.prepared_for == 0.02
            if not before:
                ctl.qp.set_fan_limits([5.0, 2.0])
            outs.append(ctl.step(0.02, ctl.plan.Z[1]))
        assert outs[0].qp_status == "solved" and outs[0].plan_forces[:, 1].max() <= 2.0 + 1e-3, solver
        np.testing.assert_allclose(outs[0].plan_forces, outs[1].plan_forces, atol=1e-9, err_msg=solver)
