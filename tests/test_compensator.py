"""A dynamic compensator as the specification (issue 28): the observer-based realization's transfer
function, the RHC built from it against the compensator's own sampled loop, Example 2 with each
design, integral action offset-free without the filter, and what is refused."""

import dataclasses
import functools
import time

import numpy as np
import pytest
from pymavlink import mavutil

from rhcflight.autopilot.compensated_rhc import CompensatorRHC
from rhcflight.autopilot.compensator import (CompensatorError, compensator_from_arrays, load_compensator,
                                             observer_form, realization_transfer)
from rhcflight.autopilot.compensator_designs import (lead_lag_compensator, lqg_compensator, lqg_integral_compensator,
                                                     lqi_compensator)
from rhcflight.autopilot.synthesis import lqr, zoh
from rhcflight.common.link import autopilot_sysid, gcs_port
from rhcflight.common.reference import linearize_polar
from rhcflight.common.scenario import ControllerSettings, PlantSettings, ScenarioSpec, example1, example2
from rhcflight.ground.harness import run_spec

from .conftest import last_json, wait_message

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
    np.savez(f, A=lqi.Ak, B=lqi.Bk, C=lqi.Ck, D=-lqi.Dk)  # now destabilizing: rhc-autopilot refuses it at start
    r = run_script("rhc-autopilot", "--scenario", str(toml), "--no-zenoh", timeout=120)
    assert r.returncode == 2 and "does not stabilize the linearization" in r.stderr, r.stderr
    r = run_script("rhc-optimum", "--compensator", str(f), timeout=120)  # its optimum is of the cost, whatever flies
    assert r.returncode == 2 and "--compensator is an option of rhc-sim and rhc-autopilot, not of rhc-optimum" in r.stderr, r.stderr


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


def test_a_new_circle_keeps_the_compensators_integrators():
    """The compensator's own states (the LQI's integrators, wound up by a 20% heavier vehicle) go
    on over a new circle: in the autopilot's tick, whose builder makes a new controller
    (CircleBuilt), and in rhc-sim's ``set_reference``; the new circle is flown from them, and a
    controller of another compensator takes nothing."""
    from rhcflight.autopilot.commands import CircleBuilt, CircleChange
    from rhcflight.autopilot.config import FlightConfig
    from rhcflight.autopilot.tick import ControllerTick
    from rhcflight.common import link
    from rhcflight.common.scenario import Scenario
    from rhcflight.sitl.simulator import Simulator, SitlConfig

    lqi = lqi_compensator(A, B, Q, R)
    st = dataclasses.replace(SETTINGS, compensator="lqi.npz")
    spec = ScenarioSpec(Scenario("example2", CIRCLE, example2().z0, 30.0), st, PlantSettings(mass_scale=1.2))
    tk = ControllerTick(FlightConfig.of(spec, duration_given=True, compensator=lqi), clock=lambda: 0.0)
    sim = Simulator(SitlConfig(spec))
    while sim.t < 20.0:
        ans = tk.receive([(link.usec(sim.t), sim.plant.X.copy())]).answer
        sim.step(ans.forces, fans_on=ans.armed)
    q = tk.ctrl.state.q.copy()
    assert np.abs(q).max() > 0.1  # wound up: the heavier vehicle's missing thrust
    built = CompensatorRHC(CIRCLE.retarget(1.8, CIRCLE.xi, 20.0), st, lqi)  # the builder thread's
    assert not built.state.q.any()
    CircleBuilt(CircleChange(1.8, CIRCLE.xi), built, tk.settings).apply(tk)
    assert tk.ctrl is built and np.array_equal(built.state.q, q)
    while not sim.done:  # and flown on from them
        ans = tk.receive([(link.usec(sim.t), sim.plant.X.copy())]).answer
        sim.step(ans.forces, fans_on=ans.armed)
    assert ans.out.mode == "rhc" and abs(ans.Z[0] - 1.8) < 0.15
    # rhc-sim: set_reference rebuilds in place, the integrators kept
    ctl = CompensatorRHC(CIRCLE, SETTINGS, lqi)
    ctl.state.q = q.copy()
    ctl.set_reference(CIRCLE.retarget(2.2, CIRCLE.xi, 0.0))
    assert ctl.reference.rho == 2.2 and np.array_equal(ctl.state.q, q)
    other = CompensatorRHC(CIRCLE, SETTINGS, lqg_integral_compensator(A, B, Q, R))
    other.carry_from(ctl)
    assert not other.state.q.any()


_wait = functools.partial(wait_message, timeout=20.0)


def _statustext(conn, pred, timeout=20.0) -> str:
    """The first whole STATUSTEXT (its chunks joined by their id) whose text satisfies ``pred``."""
    end, parts = time.monotonic() + timeout, {}
    while time.monotonic() < end:
        m = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
        if m is None:
            continue
        parts.setdefault(m.id, []).append(m.text)
        text = "".join(parts[m.id])
        if (m.id == 0 or len(m.text) < 50) and pred(text):
            return text
        if m.id == 0 or len(m.text) < 50:
            parts.pop(m.id)
    pytest.fail("expected text never came")


def test_rhc_autopilot_flies_a_compensator_as_rhc_sim_does(procs, sim, tmp_path, new_instance):
    """Lockstep SITL and autopilot over MAVLink with ``--compensator``: the flight of rhc-sim
    (the autopilot's tick runs the compensator's observer on what the SITL sends)."""
    from .conftest import collect, physical

    f = tmp_path / "lqg-integral.npz"
    c = DESIGNS["lqg-integral"](A, B)
    np.savez(f, A=c.Ak, B=c.Bk, C=c.Ck, D=c.Dk, output=c.C)
    vid = str(new_instance())
    # QPs solved to 1e-6 on both sides: at the flight's 1e-4 the float32 state of MAVLink moves a
    # solve's answer by its tolerance (the cost 5e-4 apart), which is not what is compared here
    tight = ("--osqp-eps-abs", "1e-6", "--osqp-eps-rel", "1e-6")
    ap = procs.start("rhc-autopilot", "--scenario", "example2", "--compensator", str(f), "--instance", vid,
                     "--duration", "20", "--json", "--no-zenoh", *tight)
    sitl = procs.start("rhc-sitl", "--scenario", "example2", "--instance", vid, "--duration", "20", "--json")
    plant, track = collect(procs, ap, sitl)
    ref = sim("--scenario", "example2", "--duration", "20", "--compensator", str(f), *tight)
    assert track["compensator"] == ref["compensator"] == {"file": str(f), "order": 8, "outputs": 3, "observer": True,
                                                          "youla_states": 2, "direct": False}
    assert track["estimator"] == "none" and track["ticks"] == ref["ticks"] == 1000
    # MAVLink carries the state in float32 (rhc-sim's tick reads float64): 5e-5 of the cost apart
    # here, the observer and the integrators summing the rounding over the flight
    assert abs(track["cost"] - ref["cost"]) <= 2e-4 * ref["cost"]
    assert abs(track["converged_s"] - ref["converged_s"]) <= 0.02 + 1e-9
    assert abs(plant["r_min"] - ref["r_min"]) <= 1e-4 and plant["radius_violation_m"] <= 1e-3
    assert physical(track)["qp_failures"] == 0


def test_a_compensators_vehicle_takes_a_new_circle_off_the_loop_and_refuses_what_is_the_compensators(
        procs, tmp_path, new_instance):
    """Real time: a new radius over MAVLink rebuilds the compensator's RHC (its cost synthesized
    for the new linearization) on the builder thread, no deadline missed, and the vehicle settles
    on it; a controller type, a weight or a mission, which are the compensator's, are refused
    naming it, and the flight goes on."""
    f = tmp_path / "lqi.npz"
    c = lqi_compensator(A, B, Q, R)
    np.savez(f, A=c.Ak, B=c.Bk, C=c.Ck, D=c.Dk)
    vid = new_instance()
    sysid = autopilot_sysid(vid)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port(vid)}", source_system=255, source_component=190)
    try:
        ap = procs.start("rhc-autopilot", "--scenario", "example2", "--realtime", "--compensator", str(f),
                         "--instance", str(vid), "--json", "--no-zenoh")
        sitl = procs.start("rhc-sitl", "--scenario", "example2", "--realtime", "--duration", "30",
                           "--instance", str(vid), "--json")
        _wait(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 1, timeout=60)  # RHC_CIRCLE
        for name, value, reason in ((b"CTRL_TYPE", 1.0, "controller cannot change in flight"),
                                    (b"Q_R", 5.0, "q_diag cannot change in flight")):
            gcs.mav.param_set_send(sysid, 1, name, value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            text = _statustext(gcs, lambda t: reason in t)  # a long text comes in chunks (MAVLink 2's id)
            assert "lqi.npz" in text and text.startswith(f"param {name.decode()}="), text
        gcs.mav.param_set_send(sysid, 1, b"CIRC_RADIUS", 1.8, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        v = _wait(gcs, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "CIRC_RADIUS")
        assert abs(v.param_value - 1.8) < 1e-6
        gcs.mav.mission_count_send(sysid, 1, 1, mavutil.mavlink.MAV_MISSION_TYPE_MISSION)
        ack = _wait(gcs, lambda m: m.get_type() in ("MISSION_ACK", "MISSION_REQUEST_INT", "MISSION_REQUEST"))
        if ack.get_type() != "MISSION_ACK":  # the item asked for: a loiter, refused whole at its check
            gcs.mav.mission_item_int_send(sysid, 1, 0, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                                          mavutil.mavlink.MAV_CMD_NAV_LOITER_TURNS, 0, 1, 2.0, 0, 1.5, 0, 0, 0, 0,
                                          mavutil.mavlink.MAV_MISSION_TYPE_MISSION)
            ack = _wait(gcs, lambda m: m.get_type() == "MISSION_ACK")
        assert ack.type == mavutil.mavlink.MAV_MISSION_UNSUPPORTED
        rc, _, err = procs.finish(sitl)
        assert rc == 0, err
        ap.send_signal(15)
        rc, out, err = procs.finish(ap)
        assert rc == 0, err
    finally:
        gcs.close()
    s = last_json(out)
    assert s["compensator"]["order"] == 2 and s["controller"] == "rhc"
    # the SDP ran off the loop; a solve over the budget flies the compensator's law for its tick.
    # A sanity bound, not a benchmark: a build is 60-90 ms (3-5 ticks) and the machine's load
    # decides the rest (none alone; 3 and 15 in 1500 under the CI's full load); a starved loop
    # misses most of its ticks
    assert s["deadline_misses"] <= 0.05 * s["ticks"], s["deadline_misses"]
    assert s["qp_failures"] <= 0.01 * s["ticks"], s["qp_failures"]
    assert s["final_error"] < 0.05, s["final_error"]  # settled on the radius commanded (1.8 m)
