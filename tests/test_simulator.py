"""The SITL's pure core in-process: its config, one tick of the vehicle, which controls it flies."""

import numpy as np
import pytest

from rhcflight.common.scenario import ScenarioSpec, example2
from rhcflight.ground.harness import fly
from rhcflight.common.scenario import ControllerSettings
from rhcflight.sitl.simulator import Controls, LinkFaults, SitlConfig, Simulator, select_controls

F = np.array([1.0, 2.0])


def test_lockstep_flies_the_answer_to_the_current_state_only():
    batch = [Controls(20_000, F), Controls(40_000, F), Controls(60_000, F), Controls(40_000)]
    assert select_controls(batch, 40_000, lockstep=True).__dict__ == {"fly": 1, "invalid": 2, "duplicate": 1,
                                                                       "stale": 0}


def test_real_time_flies_the_newest_and_counts_the_others_stale():
    batch = [Controls(20_000, F), Controls(40_000, F), Controls(0, F), Controls(40_000, F), Controls(30_000)]
    s = select_controls(batch, 40_000, lockstep=False)
    assert (s.fly, s.invalid, s.duplicate, s.stale) == (1, 1, 0, 3)  # every one counted once
    assert select_controls([], 0, lockstep=False).fly is None


def test_the_simulator_flies_as_the_harness_does():
    """Simulator.step with the harness's LQR commands gives the harness's plant fields exactly."""
    sc = example2()
    st = ControllerSettings(controller="lqr")
    log = fly(sc, st)
    sim = Simulator(SitlConfig(ScenarioSpec(sc, st)))
    for k in range(len(log.t)):
        np.testing.assert_array_equal(sim.plant.X, log.X[k])
        sim.step(log.forces_raw[k], fans_on=True)
    assert sim.done and sim.k == 1500
    from rhcflight.common.summary import plant_fields

    assert sim.stats.fields() == plant_fields(log.X_steps, log.forces_applied, sc.params)


def test_fans_off_is_zero_force():
    sim = Simulator(SitlConfig(ScenarioSpec(example2())))
    assert list(sim.step([3.0, 3.0], fans_on=False)) == [0.0, 0.0]


@pytest.mark.parametrize("kw, message", [
    (dict(resend_s=0.0), r"--resend 0 s must lie in \[0.001, 5\] s"),
    (dict(disturbance_n=11.0), r"--disturbance 11 N must lie in \[0, 10\] N"),
    (dict(link_timeout_s=0.0), "--link-timeout 0 s must be > 0"),
    (dict(faults=None), None),
])
def test_bad_configs_name_the_option_and_the_limit(kw, message):
    if message is None:
        with pytest.raises(ValueError, match=r"--loss 1 must lie in \[0, 1\)"):
            LinkFaults(loss=1.0)
        return
    with pytest.raises(ValueError, match=message):
        SitlConfig(ScenarioSpec(example2()), **kw)


def test_the_actuator_failsafe_trips_once_after_its_timeout_and_ends_with_controls():
    from rhcflight.sitl.simulator import ActuatorFailsafe

    fs = ActuatorFailsafe(0.2)
    fs.controls(1.0)
    assert not fs.check(1.18) and not fs.active
    assert fs.check(1.2) and fs.active and not fs.check(1.4)  # tripped once per episode
    assert fs.controls(1.5) and not fs.active and not fs.controls(1.52)  # only the first controls end it
    assert fs.episodes == [{"t_s": 1.2, "after_s": 0.2, "until_s": 1.5}]


def test_the_plant_integrates_the_cartesian_model_with_its_external_force_and_torque():
    """Plant.advance writes cartesian_rates into its RK4 stages on floats: it must stay the RK4 of
    cartesian_dynamics (the one statement of the equations), the push and the torque included."""
    from rhcflight.common.vehicle import MVWT, cartesian_dynamics
    from rhcflight.sitl.plant import Plant

    rng = np.random.default_rng(7)
    for _ in range(20):
        z0 = np.array([rng.uniform(0.8, 2.0), rng.uniform(-3, 3), rng.uniform(-3, 3), *rng.normal(0, 0.5, 3)])
        plant = Plant(z0=z0)
        forces, push, torque = rng.uniform(0, 4, 2), rng.normal(0, 0.3, 2), float(rng.normal(0, 0.02))
        X = plant.X.copy()
        steps = plant.advance(forces, 0.02, push, torque)
        # the torque as a fan-force difference, the push as an acceleration on the velocities
        U = forces + np.array([0.5, -0.5]) * torque / MVWT.r_J
        a = np.r_[0.0, 0.0, 0.0, push / MVWT.m, 0.0]
        f = lambda x: cartesian_dynamics(x, U) + a  # noqa: E731
        h = plant.dt_int
        for k in range(20):
            k1 = f(X); k2 = f(X + 0.5 * h * k1); k3 = f(X + 0.5 * h * k2); k4 = f(X + h * k3)
            X = X + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            np.testing.assert_allclose(steps[k], X, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(plant.X, steps[-1])


def test_the_compiled_plant_is_the_python_loop_bit_for_bit():
    """The SITL integrates with the compiled loop (sitl/plant_loops.py): the same numbers as the
    Python loop, its reference, bit for bit, over a flight's worth of random ticks (forces, pushes,
    torques, steps of 1 to 40); and the processes load the ahead-of-time build of it."""
    from rhcflight.common import compiled
    from rhcflight.sitl import plant_kernels
    from rhcflight.sitl.plant import Plant

    rng = np.random.default_rng(11)
    z0 = np.array([1.3, 0.4, 2.0, 0.1, 0.7, 0.6])
    fast, ref = Plant(z0=z0), Plant(z0=z0, compiled=False)
    for _ in range(300):
        forces, push, torque = rng.uniform(0, 4, 2), rng.normal(0, 0.3, 2), float(rng.normal(0, 0.02))
        duration = float(rng.choice([0.001, 0.02, 0.04]))
        np.testing.assert_array_equal(fast.advance(forces, duration, push, torque),
                                      ref.advance(forces, duration, push, torque))
    np.testing.assert_array_equal(fast.X, ref.X)
    assert np.abs(ref.X).max() > 0.5  # (it went somewhere)
    if compiled.aot_path(plant_kernels.LOOPS_SOURCES, plant_kernels.STEM).is_file():
        assert plant_kernels.BACKEND == "aot"
