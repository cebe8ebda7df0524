"""The autopilot's pure parts in-process, built from their configs and fed states: no socket.

ControllerTick (admission, tick check, arming, failsafe, record), GcsHandler (MAVLink commands
and telemetry, encoded with a file-less pymavlink encoder) and CommandHandler (Zenoh commands).
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from rhcflight.common import link
from rhcflight.autopilot.commands import CommandHandler
from rhcflight.autopilot.config import FlightConfig, GcsConfig
from rhcflight.autopilot.gcs import GcsHandler
from rhcflight.common.link import mavlink
from rhcflight.common.scenario import ControllerSettings, Scenario, ScenarioSpec, example2
from rhcflight.autopilot import tick as tick_mod
from rhcflight.autopilot.tick import ControllerTick, TickMismatch
from rhcflight.common.vehicle import polar_to_cartesian
from rhcflight.ground.harness import run_spec
from rhcflight.sitl.simulator import SitlConfig, Simulator

TICK_US = 20_000


class FakeClock:
    """A clock that advances 1 ms per read (the controller's 'compute' is 1 ms)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        self.t += 1e-3
        return self.t


def _tick(settings=None, duration=30.0, **kw) -> ControllerTick:
    sc = example2()
    if duration != sc.duration_s:
        sc = Scenario(sc.name, sc.circle, sc.z0, duration)
    spec = ScenarioSpec(sc, settings or ControllerSettings())
    return ControllerTick(FlightConfig.of(spec, **kw), clock=FakeClock())


def _X0():
    return polar_to_cartesian(np.asarray(example2().z0, dtype=float))


def test_the_lockstep_tick_flies_the_in_process_flight_exactly():
    """ControllerTick driven by the SITL's Simulator is rhc-sim's flight: the same summary fields."""
    spec = ScenarioSpec(Scenario("example2", example2().circle, example2().z0, 20.0), ControllerSettings())
    ref, _, _ = run_spec(spec)
    tk = ControllerTick(FlightConfig.of(spec, duration_given=True), clock=FakeClock())
    sim = Simulator(SitlConfig(spec))
    while not sim.done:
        ans = tk.receive([(link.usec(sim.t), sim.plant.X.copy())]).answer
        sim.step(ans.forces, fans_on=ans.armed)
    assert tk.done
    got = {**tk.summary(), **sim.stats.fields()}
    # the autopilot scores what it flew (its estimate against its target): rhc-sim's target_* figures
    flew = {k: ref.get(f"target_{k}", ref[k]) for k in ("cost", "converged_s", "final_error")}
    for k in ("cost", "converged_s", "final_error", "r_min", "radius_violation_m", "force_max_n", "qp_failures"):
        assert got[k] == pytest.approx(flew.get(k, ref[k]), rel=1e-12, abs=1e-12), k  # same flight, summed in chunks


def test_the_tick_flies_what_the_admission_rule_admits_and_counts_the_rest():
    """The rule itself is tests/test_admission.py's; here the tick's use of it: the state flown, a
    repeat answered again, every other state in its counter, once."""
    tk = _tick(realtime=True)  # real time: one poll may bring several states
    X = _X0()
    assert tk.receive([(0, X)]).answer.time_usec == 0
    again = tk.receive([(0, X)])
    assert again.answer is None and again.resend
    r = tk.receive([(0, X), (2 * TICK_US, X), (TICK_US, X), (3 * TICK_US, None)])
    assert r.index == 1 and r.answer.time_usec == 2 * TICK_US and not r.resend  # the repeat is not re-answered
    assert vars(tk.drops) == {"invalid": 1, "stale": 1, "duplicate": 2}
    assert tk.rec.ticks == 2


def test_an_invalid_state_never_displaces_a_valid_one():
    tk = _tick()
    r = tk.receive([(TICK_US, None), (0, _X0())])
    assert r.index == 1 and tk.drops.invalid == 1


def test_a_restarted_sitl_starts_a_new_flight():
    tk = _tick()
    X = _X0()
    for k in range(60):
        tk.receive([(k * TICK_US, X)])
    assert tk.rec.ticks == 60
    r = tk.receive([(0, X)])
    assert r.answer is not None and tk.rec.ticks == 1
    assert (tick_mod.INFO, "sitl restarted: new flight") in tk.pop_events()


def test_a_tick_mismatch_names_both_ticks():
    tk = _tick()
    tk.receive([(0, _X0())])
    with pytest.raises(TickMismatch, match=r"every 0\.04 s .* --tick is 0\.02 s"):
        tk.receive([(2 * TICK_US, _X0())])


def test_real_time_decides_the_tick_from_many_spacings():
    tk = _tick(realtime=True)
    X = _X0()
    tk.receive([(0, X)])
    for k in range(1, tick_mod.TICK_SPACINGS):  # every spacing doubled (a lost state each time) ...
        tk.receive([(2 * k * TICK_US, X)])
    with pytest.raises(TickMismatch):  # ... 20 in a row: the SITL ticks at 0.04 s
        tk.receive([(2 * tick_mod.TICK_SPACINGS * TICK_US, X)])
    ok = _tick(realtime=True)
    for k in (0, 2, 3, 5, 6):  # a lost state now and then is no mismatch
        ok.receive([(k * TICK_US, X)])


def test_disarmed_commands_zero_and_arming_is_said_once():
    tk = _tick(start_armed=False)
    assert list(tk.receive([(0, _X0())]).answer.forces) == [0.0, 0.0]
    tk.set_armed(True)
    tk.set_armed(True)
    assert tk.pop_events() == [(tick_mod.INFO, "armed")]
    f = tk.receive([(TICK_US, _X0())]).answer.forces
    assert np.all(f > 0.0) and np.all(f <= example2().params.f_max)


def test_open_loop_flies_the_plan_then_zero():
    tk = _tick()
    assert tk.open_loop(5) is None  # nothing flown yet: nothing to continue
    tk.receive([(0, _X0())])
    plan = tk.last.out.plan_forces
    a = tk.open_loop(5)
    np.testing.assert_array_equal(a.forces, plan[1])  # 5 ticks = 0.1 s = the plan's second step
    assert a.time_usec == 5 * TICK_US and a.out is None
    late = tk.open_loop(len(plan) * 5 + 5)
    assert list(late.forces) == [0.0, 0.0]
    texts = [t for _, t in tk.pop_events()]
    assert texts == ["failsafe: no state for 5 ticks: open loop", "link lost: plan used up, commanding zero"]
    tk.receive([(TICK_US, _X0())])
    assert [t for _, t in tk.pop_events()] == ["state back: closed loop"]


def test_done_after_the_last_tick_of_a_given_duration():
    tk = _tick(duration=0.1, duration_given=True)
    for k in range(4):
        tk.receive([(k * TICK_US, _X0())])
        assert not tk.done
    tk.receive([(4 * TICK_US, _X0())])
    assert tk.done
    assert not _tick(duration=0.1).done


def test_severities_are_mavlinks():
    assert (tick_mod.CRITICAL, tick_mod.WARNING, tick_mod.INFO) == (
        mavlink.MAV_SEVERITY_CRITICAL, mavlink.MAV_SEVERITY_WARNING, mavlink.MAV_SEVERITY_INFO)


# ---------------------------------------------------------------------------- GCS (MAVLink)
def _gcs(**kw):
    tk = _tick(**kw)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=link.AUTOPILOT_COMPID)
    return tk, GcsHandler(GcsConfig(sysid=1), tk, CommandHandler(tk, "1"), mav), mav


def _from_gcs(m):
    m._header = mavlink.MAVLink_header(m.id, srcSystem=255, srcComponent=190)
    return m


def _cmd(mav, command, p1, target=1):
    m = mav.command_long_encode(target, 1, command, 0, p1, 0, 0, 0, 0, 0, 0)
    m._header = mavlink.MAVLink_header(m.id, srcSystem=255, srcComponent=190)
    return m


def test_gcs_arm_disarm_and_refusals():
    tk, g, mav = _gcs(start_armed=False)
    (ack,) = g.handle([_cmd(mav, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)])
    assert (ack.command, ack.result, ack.target_system) == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                                            mavlink.MAV_RESULT_ACCEPTED, 255)
    assert tk.armed
    (nan,) = g.handle([_cmd(mav, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)])
    assert nan.result == mavlink.MAV_RESULT_DENIED and tk.armed and g.invalid == 1
    (other,) = g.handle([_cmd(mav, mavlink.MAV_CMD_DO_SET_HOME, 0.0)])
    assert other.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert g.handle([_cmd(mav, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, target=7)]) == []  # not for us
    assert tk.armed
    g.handle([_cmd(mav, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, target=0)])  # broadcast
    assert not tk.armed


def test_gcs_telemetry_at_its_rates():
    tk, g, mav = _gcs()
    first = [m.get_type() for m in g.periodic(0.0)]
    assert first == ["HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "GPS_GLOBAL_ORIGIN",
                     "CURRENT_MODE", "MISSION_CURRENT", "SYSTEM_TIME"]
    tk.receive([(0, _X0())])
    assert [m.get_type() for m in g.periodic(0.05)] == ["LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"]
    assert g.periodic(0.1) == []
    hb = g.periodic(1.0)[0]
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_GENERIC, 1)
    pos = g.periodic(1.2)
    assert pos[0].x == pytest.approx(_X0()[0]) and pos[1].yaw == pytest.approx(_X0()[2])
    # the global position: home plus the local offset (x north, y east), 1e-7 degrees
    lat, lon = link.local_to_global(link.CALTECH_HOME, _X0()[0], _X0()[1])
    assert pos[2].lat == round(lat * 1e7) and pos[2].lon == round(lon * 1e7)
    assert pos[2].lat - round(link.CALTECH_HOME[0] * 1e7) == pytest.approx(math.degrees(_X0()[0] / 6378137.0) * 1e7,
                                                                           abs=1.0)


def test_gcs_parameters_list_read_and_set_through_the_command_layer():
    from rhcflight.autopilot.params import PARAMS

    tk, g, mav = _gcs()
    tk.receive([(0, _X0())])
    values = g.handle([_from_gcs(mav.param_request_list_encode(1, 1))])
    assert [v.param_index for v in values] == list(range(len(PARAMS)))
    assert {v.param_count for v in values} == {len(PARAMS)}
    by = {v.param_id: v for v in values}
    assert by["CIRC_RADIUS"].param_value == 2.0 and by["CTRL_TYPE"].param_type == mavlink.MAV_PARAM_TYPE_INT32
    (one,) = g.handle([_from_gcs(mav.param_request_read_encode(1, 1, b"RHC_HORIZON", -1))])
    assert (one.param_id, one.param_value, one.param_index) == ("RHC_HORIZON", 3.0, by["RHC_HORIZON"].param_index)
    (ok,) = g.handle([_from_gcs(mav.param_set_encode(1, 1, b"CIRC_RADIUS", 1.5, mavlink.MAV_PARAM_TYPE_REAL32))])
    assert ok.param_value == 1.5 and tk.circle.rho == 1.5  # from the next tick on, as cmd/circle
    (bad,) = g.handle([_from_gcs(mav.param_set_encode(1, 1, b"CIRC_RADIUS", 9.0, mavlink.MAV_PARAM_TYPE_REAL32))])
    assert bad.param_value == 1.5 and tk.circle.rho == 1.5  # refused: the unchanged value ...
    assert any("CIRC_RADIUS=9 m: must lie in [0.8, 3] m" in t for _, t in tk.pop_events())  # ... and the reason
    (h,) = g.handle([_from_gcs(mav.param_set_encode(1, 1, b"RHC_HORIZON", 0.5, mavlink.MAV_PARAM_TYPE_REAL32))])
    assert h.param_value == 3.0 and any("RHC_HORIZON=0.5 s: must lie in [1, 10] s" in t for _, t in tk.pop_events())
    # in range, but refused by the settings' own rule: nothing changed, the reason said
    (h,) = g.handle([_from_gcs(mav.param_set_encode(1, 1, b"RHC_HORIZON", 3.05, mavlink.MAV_PARAM_TYPE_REAL32))])
    assert h.param_value == 3.0 and any("whole number of dt_pred_s" in t for _, t in tk.pop_events())
    (q,) = g.handle([_from_gcs(mav.param_set_encode(1, 1, b"Q_RDOT", 20.0, mavlink.MAV_PARAM_TYPE_REAL32))])
    assert q.param_value == 20.0 and tk.settings.q_diag[3] == 20.0 and tk.rec.Q[3, 3] == 20.0
    (c,) = g.handle([_from_gcs(mav.param_set_encode(1, 1, b"CTRL_TYPE", 1, mavlink.MAV_PARAM_TYPE_INT32))])
    assert c.param_value == 1 and tk.settings.controller == "lqr"
    (ro,) = g.handle([_from_gcs(mav.param_set_encode(1, 1, b"FS_STALE_TICKS", 9, mavlink.MAV_PARAM_TYPE_INT32))])
    assert ro.param_value == 5


def test_gcs_modes_and_orbit():
    tk, g, mav = _gcs()
    tk.receive([(0, _X0())])

    def cmd(command, *p):
        p = list(p) + [0.0] * (7 - len(p))
        return g.handle([_from_gcs(mav.command_long_encode(1, 1, command, 0, *p))])

    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert cmd(mavlink.MAV_CMD_DO_SET_MODE, custom, 2)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert tk.settings.controller == "lqr" and g.heartbeat().custom_mode == 2
    assert cmd(mavlink.MAV_CMD_DO_SET_MODE, custom, 4)[0].result == mavlink.MAV_RESULT_DENIED  # FAILSAFE
    assert cmd(mavlink.MAV_CMD_DO_SET_MODE, custom, 0)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert not tk.armed and g.heartbeat().custom_mode == 0
    # an orbit of radius 1.5 m at 1.05 m/s, clockwise seen from above (LOCAL_NED): xi = +0.7
    assert cmd(mavlink.MAV_CMD_DO_ORBIT, 1.5, 1.05, 0, 0, math.nan, math.nan)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert (tk.circle.rho, tk.circle.xi) == (1.5, pytest.approx(0.7))
    assert cmd(mavlink.MAV_CMD_DO_ORBIT, -2.0, 1.4)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert tk.circle.xi == pytest.approx(-0.7)
    assert cmd(mavlink.MAV_CMD_DO_ORBIT, 2.0, 1.4, 0, 0, 1.0, 0.0)[0].result == mavlink.MAV_RESULT_DENIED  # off-centre
    assert cmd(mavlink.MAV_CMD_DO_ORBIT, 3.0, 3.0)[0].result == mavlink.MAV_RESULT_DENIED  # infeasible trim
    assert tk.circle.xi == pytest.approx(-0.7)
    home = cmd(mavlink.MAV_CMD_GET_HOME_POSITION)
    assert [m.get_type() for m in home] == ["COMMAND_ACK", "HOME_POSITION"]
    ver = cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
    assert ver[1].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)[0].result == \
        mavlink.MAV_RESULT_ACCEPTED
    assert "ATTITUDE" not in [m.get_type() for m in g.periodic(10.0)]
    caps = cmd(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)[1]
    assert caps.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_gcs_modes_never_arm_and_refuse_px4_sub_modes():
    """DO_SET_MODE picks only from our table; no mode arms (only an arm command does): MAVSDK's
    altitude control (PX4's main mode 2, our LQR_CIRCLE) on a disarmed vehicle leaves it disarmed;
    a PX4 sub mode is refused with the reason; PX4's AUTO_MISSION stays MISSION."""
    tk, g, mav = _gcs()
    tk.receive([(0, _X0())])

    def cmd(command, *p):
        p = list(p) + [0.0] * (7 - len(p))
        return g.handle([_from_gcs(mav.command_long_encode(1, 1, command, 0, *p))])[0].result

    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
    # MAVSDK sets SAFETY_ARMED in the base mode of an armed vehicle; it arms nothing either way
    armed_flag = custom | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert cmd(mavlink.MAV_CMD_DO_SET_MODE, armed_flag, 2) == mavlink.MAV_RESULT_ACCEPTED
    assert not tk.armed and tk.settings.controller == "lqr" and g.heartbeat().custom_mode == 0
    assert cmd(mavlink.MAV_CMD_DO_SET_STANDARD_MODE, mavlink.MAV_STANDARD_MODE_ORBIT) == mavlink.MAV_RESULT_ACCEPTED
    assert not tk.armed and tk.settings.controller == "rhc"
    assert cmd(mavlink.MAV_CMD_DO_SET_MODE, custom, 4, 3) == mavlink.MAV_RESULT_DENIED  # PX4's AUTO_LOITER
    assert cmd(mavlink.MAV_CMD_DO_SET_MODE, custom, 9) == mavlink.MAV_RESULT_DENIED
    texts = [t for _, t in tk.pop_events()]
    assert any("sub mode 3 is PX4's encoding" in t for t in texts), texts
    assert any("no custom mode 9 (this vehicle's: IDLE 0, RHC_CIRCLE 1, LQR_CIRCLE 2, MISSION 5)" in t
               for t in texts), texts
    # PX4's AUTO_MISSION (4, 4): MISSION, which wants a mission (none held) and does not arm
    assert cmd(mavlink.MAV_CMD_DO_SET_MODE, custom, 4, 4) == mavlink.MAV_RESULT_DENIED
    assert any("mission" in t for _, t in tk.pop_events())
    assert not tk.armed
    assert cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert tk.armed and g.heartbeat().custom_mode == 1


def test_gcs_orbit_centre_current_or_home_in_every_form():
    """DO_ORBIT's centre: NaN (COMMAND_LONG), INT32_MAX (COMMAND_INT, MAVLink's "current"),
    INT32_MIN (MAVSDK's NaN latitude), home's latitude and longitude in a global frame, 0 in
    LOCAL_NED; a centre off home, or set in one coordinate only, is refused and the circle kept."""
    from rhcflight.autopilot.gcs import ORBIT_CENTRE_TOL_M

    tk, g, mav = _gcs()
    tk.receive([(0, _X0())])
    lat, lon = (round(v * 1e7) for v in GcsConfig(sysid=1).home[:2])

    def orbit_int(radius, x, y, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        m = mav.command_int_encode(1, 1, frame, mavlink.MAV_CMD_DO_ORBIT, 0, 0, radius, 1.4, 0, 0, x, y, math.nan)
        return g.handle([_from_gcs(m)])[0].result

    big, small = 2**31 - 1, -2**31
    assert orbit_int(2.0, big, big) == mavlink.MAV_RESULT_ACCEPTED and tk.circle.xi == pytest.approx(0.7)
    assert orbit_int(-2.0, small, small) == mavlink.MAV_RESULT_ACCEPTED and tk.circle.xi == pytest.approx(-0.7)
    assert orbit_int(2.0, lat, lon) == mavlink.MAV_RESULT_ACCEPTED and tk.circle.xi == pytest.approx(0.7)
    assert orbit_int(-2.0, 0, 0, mavlink.MAV_FRAME_LOCAL_NED) == mavlink.MAV_RESULT_ACCEPTED
    assert tk.circle.xi == pytest.approx(-0.7)
    off = round(ORBIT_CENTRE_TOL_M * 3 / 0.0111)  # 1e-7 degrees of latitude is 1.11 cm
    assert orbit_int(2.0, lat + off, lon) == mavlink.MAV_RESULT_DENIED
    assert orbit_int(2.0, big, lon) == mavlink.MAV_RESULT_DENIED
    assert orbit_int(2.0, 0, 0, mavlink.MAV_FRAME_BODY_FRD) == mavlink.MAV_RESULT_DENIED
    assert tk.circle.xi == pytest.approx(-0.7)
    texts = [t for _, t in tk.pop_events()]
    assert any("must be the floor's origin (home)" in t for t in texts)
    assert any("in both coordinates or in neither" in t for t in texts)


def test_gcs_int_parameters_cast_or_bytewise_as_declared():
    """An INT32 parameter goes out cast (1 -> 1.0) or bytewise (1 -> the float of bytes 01 00 00 00)
    as the port's AUTOPILOT_VERSION declares; a PARAM_SET is read in either encoding."""
    import struct

    from rhcflight.autopilot.params import param_index

    def bits(k):
        return struct.unpack("<f", struct.pack("<i", k))[0]

    for bytewise in (False, True):
        tk = _tick()
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=link.AUTOPILOT_COMPID)
        g = GcsHandler(GcsConfig(sysid=1), tk, CommandHandler(tk, "1"), mav, param_bytewise=bytewise)
        tk.receive([(0, _X0())])
        caps = g.handle([_from_gcs(mav.command_long_encode(
            1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))])[1]
        flag = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if bytewise
                else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        assert caps.capabilities & flag
        assert not caps.capabilities & (flag ^ (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                                                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST))
        i = param_index("RHC_MAX_ITER")
        (v,) = g.handle([_from_gcs(mav.param_request_read_encode(1, 1, b"", i))])
        n = tk.settings.tuning.max_iter
        raw = struct.unpack("<i", struct.pack("<f", v.param_value))[0] if bytewise else v.param_value
        assert raw == n and (v.param_value != n) == bytewise
        for sent in (1.0, bits(1)):  # CTRL_TYPE 1 (LQR), cast and bytewise alike
            for back in (0.0, sent):
                (v,) = g.handle([_from_gcs(mav.param_set_encode(1, 1, b"CTRL_TYPE", back, mavlink.MAV_PARAM_TYPE_INT32))])
                assert tk.settings.controller == ("lqr" if back else "rhc")
                assert v.param_value == (bits(1) if bytewise else 1.0) * bool(back)


def test_gcs_standard_modes_list_report_and_switch():
    """MAVLink's standard-modes messages: AVAILABLE_MODES (all, or one by its 1-based index),
    CURRENT_MODE at 0.5 Hz and at once on a change (flown vs. commanded), DO_SET_STANDARD_MODE."""
    from rhcflight.autopilot.gcs import MODES

    tk, g, mav = _gcs()
    tk.receive([(0, _X0())])

    def cmd(command, *p):
        p = list(p) + [0.0] * (7 - len(p))
        return g.handle([_from_gcs(mav.command_long_encode(1, 1, command, 0, *p))])

    ack, *modes = cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, 0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert [(m.mode_index, m.number_modes, m.custom_mode, m.mode_name) for m in modes] == [
        (i + 1, len(MODES), md[0], md[1]) for i, md in enumerate(MODES)]
    selectable = {m.mode_name for m in modes if not m.properties & mavlink.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE}
    assert selectable == {"IDLE", "RHC_CIRCLE", "LQR_CIRCLE", "MISSION"}
    assert [m.standard_mode for m in modes if m.mode_name == "RHC_CIRCLE"] == [mavlink.MAV_STANDARD_MODE_ORBIT]
    ack, one = cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, 3)
    assert one.mode_name == "LQR_CIRCLE"
    assert cmd(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES, 9)[0].result == \
        mavlink.MAV_RESULT_DENIED
    cur = [m for m in g.periodic(0.0) if m.get_type() == "CURRENT_MODE"]
    assert [(m.custom_mode, m.intended_custom_mode, m.standard_mode) for m in cur] == [
        (1, 1, mavlink.MAV_STANDARD_MODE_ORBIT)]
    assert not [m for m in g.periodic(1.0) if m.get_type() == "CURRENT_MODE"]  # 0.5 Hz ...
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    cmd(mavlink.MAV_CMD_DO_SET_MODE, custom, 2)
    cur = [m for m in g.periodic(1.1) if m.get_type() == "CURRENT_MODE"]  # ... and at once on a change
    assert [(m.custom_mode, m.intended_custom_mode) for m in cur] == [(2, 2)]
    assert cmd(mavlink.MAV_CMD_DO_SET_STANDARD_MODE, mavlink.MAV_STANDARD_MODE_ORBIT)[0].result == \
        mavlink.MAV_RESULT_ACCEPTED
    assert tk.settings.controller == "rhc"
    assert cmd(mavlink.MAV_CMD_DO_SET_STANDARD_MODE, mavlink.MAV_STANDARD_MODE_LAND)[0].result == \
        mavlink.MAV_RESULT_DENIED
    assert any("not one of this vehicle's" in t for _, t in tk.pop_events())


# ---------------------------------------------------------------------------- Zenoh commands
def test_commands_apply_from_the_next_tick_and_refusals_change_nothing():
    tk = _tick()
    h = CommandHandler(tk, "7")
    tk.receive([(0, _X0())])
    before = tk.circle
    ok, reason = h.handle("circle", json.dumps({"rho": 9.0, "xi": 0.7}).encode())
    assert not ok and "rho" in reason and tk.circle is before
    ok, body = h.handle("circle", json.dumps({"rho": 1.5, "xi": 0.7}).encode())
    assert ok and body["effective_from_s"] == pytest.approx(0.02) and tk.circle.rho == 1.5
    # the phase is kept at the time it takes effect: no jump of the reference point
    assert tk.circle.beta0 + 0.7 * 0.02 == pytest.approx(before.beta0 + before.xi * 0.02)
    ok, body = h.handle("controller", b'{"controller": "lqr"}')
    assert ok and tk.settings.controller == "lqr" and tk.receive([(TICK_US, _X0())]).answer.out.mode == "lqr"
    ok, body = h.handle("disarm", b"")
    assert ok and body == {"armed": False} and not tk.armed
    ok, _ = h.handle("arm", b'{"now": 1}')
    assert not ok and not tk.armed
    ok, status = h.handle("status", b"")
    assert ok and status["vehicle"] == "7" and status["controller"] == "lqr" and status["ticks"] == 2
    ok, reason = h.handle("land", b"")
    assert not ok and "unknown command" in reason
    assert h.counts == {"accepted": 3, "rejected": 3}


def test_flight_config_checks_the_alignment_gain():
    spec = ScenarioSpec(example2())
    with pytest.raises(ValueError, match="alignment gain 2"):
        FlightConfig.of(spec, neighbours=("1",), align_gain=2.0)
    assert dataclasses.replace(FlightConfig.of(spec), realtime=True).realtime


def test_a_jump_ahead_is_refused_not_adopted():
    tk = _tick()
    X = _X0()
    tk.receive([(0, X)], now=0.0)
    r = tk.receive([(5_000_000, X)], now=0.01)  # 5 s ahead of a lockstep SITL: a forgery
    assert r.answer is None and tk.drops.invalid == 1
    assert tk.receive([(TICK_US, X)], now=0.02).answer is not None  # the genuine stream goes on
    rt = _tick(realtime=True)
    rt.receive([(0, X)], now=0.0)
    assert rt.receive([(3_000_000, X)], now=3.0).answer is not None  # real time: 3 s of wall, 3 s ahead


def test_a_stall_after_a_state_was_read_does_not_make_the_next_ones_jumps():
    """Real time: the autopilot stalled 3 s (SIGSTOP, the host's steal) after it read a state and
    before it flew it. The 150 states queued meanwhile come in one batch, as far ahead as the wall
    time since that state was *read*: the newest is flown, 149 missed deadlines, none a jump, and
    so is every state after (CI counted 49 twice: the allowance measured from the flight, after
    the stall, refused 100 of them, and every later state, each a second past it)."""
    rt = _tick(realtime=True)
    X = _X0()
    rt.receive([(0, X)], now=0.0)
    assert rt.receive([(TICK_US, X)], now=3.02, read_at=0.02).answer is not None  # read, then the stall
    batch = [(TICK_US * (2 + k), X) for k in range(150)]  # 20 ms apart, sent while it was stopped
    r = rt.receive(batch, now=3.03, read_at=3.025)
    assert r.answer is not None and r.answer.time_usec == TICK_US * 151 and r.superseded == 149
    # and every state after it flown (the allowance from the flight fell a second short of each, for good)
    later = [rt.receive([(TICK_US * (152 + k), X)], now=3.05 + 0.02 * k, read_at=3.05 + 0.02 * k) for k in range(100)]
    assert all(x.answer is not None for x in later) and rt.drops.invalid == 0


def test_gcs_orbit_by_command_int_with_the_centre_unset():
    tk, g, mav = _gcs()
    tk.receive([(0, _X0())])
    m = _from_gcs(mav.command_int_encode(1, 1, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_DO_ORBIT, 0, 0,
                                         1.5, 1.05, 0, 0, 2**31 - 1, 2**31 - 1, 0))
    (ack,) = g.handle([m])
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and tk.circle.rho == 1.5


def test_spin_policy_spins_only_while_it_pays():
    """The busy-wait window: shrinks when the peer does not answer within it (real time), stops at
    once when the spin was preempted (busy cores: the spin would take the peer's), probes again
    after PROBE_EVERY polls, and grows back while answers come within it."""
    from rhcflight.common.link import SpinPolicy

    sp = SpinPolicy(0.004)
    assert sp.window() == 0.004
    sp.record(False, 1e-5)
    assert sp.window() == 0.002
    for _ in range(10):
        sp.record(False, 1e-5)
    assert sp.window() == 0.0  # below MIN_S: no window
    windows = [sp.window() for _ in range(SpinPolicy.PROBE_EVERY)]
    # the poll above was the first without a window: the PROBE_EVERY-th probes with max / 8
    assert [i for i, w in enumerate(windows) if w] == [SpinPolicy.PROBE_EVERY - 2]
    assert windows[SpinPolicy.PROBE_EVERY - 2] == 0.004 / 8
    sp.record(True, 1e-5)  # the probe paid
    assert sp.window() == pytest.approx(0.004 / 8 * 1.25)
    for _ in range(20):
        sp.record(True, 1e-5)
    assert sp.window() == 0.004  # never beyond the maximum
    sp.record(True, 2e-3)  # answered, but the spin was preempted for 2 ms: the cores are busy
    assert sp.window() == 0.0
