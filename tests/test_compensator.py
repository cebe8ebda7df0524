"""A dynamic compensator as the specification (issue 28): the observer-based realization's transfer
function, the RHC built from it against the compensator's own sampled loop, Example 2 with each
design, integral action offset-free without the filter, and what is refused."""

import dataclasses

import numpy as np
import pytest

from rhcflight.autopilot.compensated_rhc import CompensatorRHC
from rhcflight.autopilot.compensator import (CompensatorError, compensator_from_arrays, load_compensator,
                                             observer_form, realization_transfer)
from rhcflight.autopilot.compensator_designs import (lead_lag_compensator, lqg_compensator, lqg_integral_compensator,
                                                     lqi_compensator)
from rhcflight.autopilot.synthesis import lqr, zoh
from rhcflight.common.reference import linearize_polar
from rhcflight.common.scenario import ControllerSettings, PlantSettings, ScenarioSpec, example1, example2
from rhcflight.ground.harness import run_spec

SETTINGS = ControllerSettings(estimator="none")
CIRCLE = example2().circle
A, B = linearize_polar(CIRCLE)
Q, R = SETTINGS.Q, SETTINGS.R
BASIS = np.random.default_rng(3).normal(size=(6, 6)) + 3.0 * np.eye(6)  # the LQG given in other coordinates
BASIS8 = np.random.default_rng(5).normal(size=(8, 8)) + 3.0 * np.eye(8)
DESIGNS = {
    "lqg": lambda A, B: lqg_compensator(A, B, Q, R, basis=BASIS),
    "lqi": lambda A, B: lqi_compensator(A, B, Q, R),
    "lead-lag": lambda A, B: lead_lag_compensator(A, B, Q, R),
    # an output-measured compensator of order 8 > 6 (its integrators the Youla states), and one
    # with a direct term D != 0 (a tenth of the LQR's position gain fed through)
    "lqg-integral": lambda A, B: lqg_integral_compensator(A, B, Q, R, basis=BASIS8),
    "lqg-direct": lambda A, B: lqg_compensator(A, B, Q, R, basis=BASIS, D=0.1 * lqr(A, B, Q, R)[0][:, :3]),
}


@pytest.mark.parametrize("name", DESIGNS)
def test_the_realization_has_the_compensators_transfer_function(name):
    comp = DESIGNS[name](A, B)
    form = observer_form(comp, A, B)
    for w in np.logspace(-3, 3, 61):
        G, H = comp.transfer(1j * w), realization_transfer(form, A, B, 1j * w)
        assert np.abs(H - G).max() <= 1e-8 * np.abs(G).max(), w
    if name == "lqg":  # Alazard-Apkarian recovers the regulator and the filter the LQG was built from
        K, _ = lqr(A, B, Q, R)
        assert np.abs(form.Kc - K).max() <= 1e-8 * np.abs(K).max() and form.Kf is not None and form.n_extra == 0
    elif name == "lqg-integral":  # ... and the augmented LQR gain, its integrators the two Youla states
        Aa = np.block([[A, np.zeros((6, 2))], [comp.C[:2], np.zeros((2, 2))]])
        Ka, _ = lqr(Aa, np.vstack([B, np.zeros((2, 2))]), np.diag([*np.diag(Q), 0.5, 0.5]), R)
        assert np.abs(form.Kc - Ka).max() <= 1e-8 * np.abs(Ka).max() and form.n_extra == 2 and form.Kf.shape == (8, 3)
    elif name == "lqg-direct":  # the direct term acts on the innovation
        assert form.Dy is not None and np.abs(form.Dy - comp.Dk).max() == 0.0 and form.n_extra == 0
    else:
        assert form.Kf is None and form.n_extra == comp.order


@pytest.mark.parametrize("name", DESIGNS)
def test_in_the_linear_regime_the_rhc_flies_the_compensators_own_loop(name):
    """Example 1's circle, a small error, the linearized plant sampled at the tick: the RHC built
    from the compensator (its state stepped as the compensator's own sampled dynamics) against the
    sampled compensator itself, 10 s: the same trajectory to 1e-6."""
    circle = example1().circle
    A1, B1 = linearize_polar(circle)
    comp = DESIGNS[name](A1, B1)
    st = dataclasses.replace(SETTINGS, tuning=dataclasses.replace(SETTINGS.tuning, eps_abs=1e-9, eps_rel=1e-9))
    ctl = CompensatorRHC(circle, st, comp, model="linear")
    tick = st.tick_s
    Phi, Gam = zoh(A1, B1, tick)
    Pk, Gk = zoh(comp.Ak, comp.Bk, tick) if comp.order else (None, None)
    e0 = 0.02 * np.array([1.0, -0.5, 0.8, 0.1, -0.2, 0.3])
    Ur = np.array(circle.trim_forces)
    e_rhc, e_ref, xk = e0.copy(), e0.copy(), np.zeros(comp.order)
    form = ctl.form
    if form.Kf is not None:  # the compensator's state that starts its estimate at the measurement
        xk = np.linalg.solve(form.T, np.concatenate([e0, np.zeros(form.n_extra)]))
    worst = 0.0
    for k in range(int(round(10.0 / tick))):
        t = k * tick
        u_rhc = ctl.step(t, circle.state(t) + e_rhc).forces - Ur
        y = comp.C @ e_ref
        u_ref = comp.Ck @ xk + comp.Dk @ y
        if comp.order:
            xk = Pk @ xk + Gk @ y
        e_rhc, e_ref = Phi @ e_rhc + Gam @ u_rhc, Phi @ e_ref + Gam @ u_ref
        worst = max(worst, np.abs(e_rhc - e_ref).max() / np.abs(e0).max())
    assert worst <= 1e-6, worst
    assert np.abs(e_ref).max() < 0.5 * np.abs(e0).max()  # the loop did converge (not a trivial match)


@pytest.mark.parametrize("name", DESIGNS)
def test_example2_with_each_design_keeps_the_floor_and_the_fans_and_converges(name):
    spec = ScenarioSpec(dataclasses.replace(example2(), duration_s=30.0), SETTINGS)
    s, _, _ = run_spec(spec, controller=CompensatorRHC(CIRCLE, SETTINGS, DESIGNS[name](A, B)))
    assert s["radius_violation_m"] <= 1e-3 and s["force_violation_n"] == 0.0 and s["qp_failures"] == 0
    assert s["converged_s"] is not None and s["converged_s"] <= 25.0, s["converged_s"]


@pytest.mark.parametrize("name", ["lqi", "lqg-integral"])
def test_integral_action_is_offset_free_for_a_heavier_vehicle_without_the_filter(name):
    """Mass x1.2, --estimator none: the r and beta errors of integral action vanish (the LQI on the
    state, the LQG's integrators on the measured positions); the static LQR's do not."""
    spec = ScenarioSpec(dataclasses.replace(example2(), duration_s=40.0), SETTINGS, PlantSettings(mass_scale=1.2))
    _, log, _ = run_spec(spec, controller=CompensatorRHC(CIRCLE, SETTINGS, DESIGNS[name](A, B)))
    K, _ = lqr(A, B, Q, R)
    static = compensator_from_arrays(np.zeros((0, 0)), np.zeros((0, 6)), np.zeros((2, 0)), K)  # order 0: u = K e
    _, log_k, _ = run_spec(spec, controller=CompensatorRHC(CIRCLE, SETTINGS, static))
    err = log.Z_true[-1] - CIRCLE.state(log.t[-1])
    err_k = log_k.Z_true[-1] - CIRCLE.state(log_k.t[-1])
    assert abs(err[0]) < 2e-3 and abs(np.remainder(err[1] + np.pi, 2 * np.pi) - np.pi) < 2e-3
    assert abs(err_k[0]) > 0.01  # the static gain alone settles off the circle (0.025 m)


def test_what_cannot_be_the_specification_is_refused_naming_the_condition(tmp_path):
    K, _ = lqr(A, B, Q, R)
    with pytest.raises(CompensatorError, match="does not stabilize the linearization: closed-loop pole"):
        observer_form(compensator_from_arrays(np.zeros((0, 0)), np.zeros((0, 6)), np.zeros((2, 0)), -K), A, B)
    with pytest.raises(CompensatorError, match=r"matrix B has shape \(2, 5\), expected \(2, 6\)"):
        compensator_from_arrays(np.zeros((2, 2)), np.zeros((2, 5)), np.zeros((2, 2)), K)
    with pytest.raises(CompensatorError, match="matrix D has a non-finite entry"):
        compensator_from_arrays(np.zeros((0, 0)), np.zeros((0, 6)), np.zeros((2, 0)), K * np.nan)
    lqi = lqi_compensator(A, B, Q, R)
    out = compensator_from_arrays(lqi.Ak, lqi.Bk[:, :3], lqi.Ck, lqi.Dk[:, :3], np.hstack([np.eye(3), np.zeros((3, 3))]))
    with pytest.raises(CompensatorError, match="of order 2 below the plant's 6: the observer-based structure needs order >= 6"):
        observer_form(out, A, B)
    lqgi = lqg_integral_compensator(A, B, Q, R)  # with two idle states more: order 10 on 3 outputs, unnamed
    ten = compensator_from_arrays(np.block([[lqgi.Ak, np.zeros((8, 2))], [np.zeros((2, 8)), -np.eye(2)]]),
                                  np.vstack([lqgi.Bk, np.zeros((2, 3))]), np.hstack([lqgi.Ck, np.zeros((2, 2))]),
                                  lqgi.Dk, lqgi.C)
    with pytest.raises(CompensatorError, match="has 4 states over the plant's 6 but measures only 3 outputs: give what its extra states realize"):
        observer_form(ten, A, B)
    with pytest.raises(CompensatorError, match=r"matrix youla_E has shape \(2, 5\), expected \(2, 6\)"):
        compensator_from_arrays(lqgi.Ak, lqgi.Bk, lqgi.Ck, lqgi.Dk, lqgi.C, (np.zeros((2, 2)), np.zeros((2, 5)), np.zeros((2, 2))))
    # an LQG with a 5 rad/s roll-off on each fan (order 8), its filter states as input-driven
    # Youla states: the transfer function exact, the state feedback optimal for no cost
    g = lqg_compensator(A, B, Q, R)
    roll = compensator_from_arrays(np.block([[g.Ak, np.zeros((6, 2))], [5.0 * g.Ck, -5.0 * np.eye(2)]]),
                                   np.vstack([g.Bk, np.zeros((2, 3))]), np.hstack([np.zeros((2, 6)), np.eye(2)]),
                                   g.Dk, g.C, (-np.diag([1.0, 1.5]), np.zeros((2, 6)), np.array([[1.0, 0.3], [-0.4, 1.0]])))
    form = observer_form(roll, A, B)
    assert max(np.abs(realization_transfer(form, A, B, 1j * w) - roll.transfer(1j * w)).max()
               / np.abs(roll.transfer(1j * w)).max() for w in np.logspace(-3, 3, 61)) <= 1e-8
    with pytest.raises(CompensatorError, match="the compensator's state feedback has no cost: K is not optimal"):
        CompensatorRHC(CIRCLE, SETTINGS, roll)
    part = tmp_path / "part.npz"
    np.savez(part, A=lqgi.Ak, B=lqgi.Bk, C=lqgi.Ck, D=lqgi.Dk, output=lqgi.C, youla_A=np.zeros((2, 2)))
    with pytest.raises(CompensatorError, match="youla_A, youla_E and youla_B go together"):
        load_compensator(part)
    named = tmp_path / "named.npz"  # the default made explicit: the same realization
    np.savez(named, A=lqgi.Ak, B=lqgi.Bk, C=lqgi.Ck, D=lqgi.Dk, output=lqgi.C, youla_A=np.zeros((2, 2)),
             youla_E=lqgi.C[:2], youla_B=np.zeros((2, 2)))
    assert np.abs(observer_form(load_compensator(named), A, B).Kc - observer_form(lqgi, A, B).Kc).max() == 0.0
    bad = tmp_path / "bad.npz"
    np.savez(bad, A=lqi.Ak, B=lqi.Bk)
    with pytest.raises(CompensatorError, match="missing C, D"):
        load_compensator(bad)


def test_rhc_sim_flies_a_compensator_file_and_refuses_a_bad_one(tmp_path, sim):
    from .conftest import run_script

    lqi = lqi_compensator(A, B, Q, R)
    f = tmp_path / "lqi.npz"
    np.savez(f, A=lqi.Ak, B=lqi.Bk, C=lqi.Ck, D=lqi.Dk)
    s = sim("--scenario", "example2", "--duration", "30", "--compensator", str(f), "--mass-scale", "1.2")
    assert s["compensator"]["order"] == 2 and s["estimator"] == "none" and s["radius_violation_m"] <= 1e-3
    assert s["converged_s"] is not None
    np.savez(f, A=lqi.Ak, B=lqi.Bk, C=lqi.Ck, D=-lqi.Dk)
    r = run_script("rhc-sim", "--compensator", str(f))
    assert r.returncode == 2 and "does not stabilize the linearization" in r.stderr
    r = run_script("rhc-sim", "--compensator", str(f), "--estimator", "kf")
    assert r.returncode == 2 and "--estimator kf does not apply" in r.stderr
    np.savez(f, A=lqi.Ak, B=lqi.Bk, C=lqi.Ck, D=lqi.Dk)
    r = run_script("rhc-sim", "--compensator", str(f), "--keepout", "0,-1.5,0.2", "--update", "0.1")
    assert r.returncode == 2 and "does not take keepouts, update_s yet" in r.stderr, r.stderr


def test_a_scenario_file_names_its_compensator_relative_to_itself(tmp_path, sim):
    """``[controller] compensator = "lqi.npz"`` in a scenario file, run from another directory:
    the same flight as ``--compensator``; a filter asked for beside it, and rhc-autopilot, refused
    naming why."""
    from .conftest import physical, run_script

    lqi = lqi_compensator(A, B, Q, R)
    (tmp_path / "designs").mkdir()
    f = tmp_path / "designs" / "lqi.npz"
    np.savez(f, A=lqi.Ak, B=lqi.Bk, C=lqi.Ck, D=lqi.Dk)
    toml = tmp_path / "designs" / "lqi.toml"
    toml.write_text('name = "example2"\nduration_s = 20.0\n[initial]\npreset = "example2"\n[controller]\ncompensator = "lqi.npz"\n')
    by_file = sim("--scenario", str(toml))
    by_flag = sim("--scenario", "example2", "--duration", "20", "--compensator", str(f))
    assert by_file["compensator"]["order"] == 2 and by_file["estimator"] == "none"
    by_file.pop("compensator"), by_flag.pop("compensator")  # their file names differ
    assert physical(by_file) == physical(by_flag)
    toml.write_text('[controller]\ncompensator = "lqi.npz"\nestimator = "kf"\n')
    r = run_script("rhc-sim", "--scenario", str(toml))
    assert r.returncode == 2 and "controller.estimator = 'kf' does not apply" in r.stderr, r.stderr
    toml.write_text('[controller]\ncompensator = "lqi.npz"\n')
    r = run_script("rhc-autopilot", "--scenario", str(toml), "--no-zenoh")
    assert r.returncode == 2 and "rhc-autopilot does not fly a compensator yet" in r.stderr, r.stderr
    r = run_script("rhc-autopilot", "--compensator", str(f))
    assert r.returncode == 2 and "--compensator is an option of rhc-sim, not of rhc-autopilot" in r.stderr


def test_a_new_circle_is_checked_again_and_a_refused_one_changes_nothing():
    """The compensator was designed for Example 2's circle: a nearby circle rebuilds its RHC; one
    it destabilizes is refused and the controller flies on as it was."""
    ctl = CompensatorRHC(CIRCLE, SETTINGS, lqi_compensator(A, B, Q, R))
    ctl.set_reference(CIRCLE.retarget(1.8, 0.65, 0.0))
    assert ctl.reference.rho == 1.8 and ctl.step(0.0, np.array(example2().z0)).mode == "rhc"
    K, _ = lqr(A, B, Q, R)
    bad = CompensatorRHC(CIRCLE, SETTINGS, compensator_from_arrays(np.zeros((0, 0)), np.zeros((0, 6)),
                                                                   np.zeros((2, 0)), K))
    with pytest.raises(CompensatorError, match="does not stabilize|has no cost"):
        bad.set_reference(CIRCLE.retarget(2.0, -0.7, 0.0))  # the other way round: K's own circle it is not
    assert bad.reference is CIRCLE and bad.step(0.0, np.array(example2().z0)).mode == "rhc"
