"""Missions of circles (issue 26): the items' rules, the legs' sequencing, the MAVLink mission
protocol of the mission type and ``cmd/mission``, flown in process against the SITL's plant."""

import json
import math

import numpy as np
import pytest

from rhcflight.autopilot.commands import CommandHandler
from rhcflight.autopilot.config import FlightConfig, GcsConfig
from rhcflight.autopilot.gcs import GcsHandler
from rhcflight.autopilot.tick import ControllerTick
from rhcflight.common import link, mission
from rhcflight.common.link import mavlink
from rhcflight.common.mission import Leg, Mission, MissionItem, MissionItemError, MissionRun, legs_of
from rhcflight.common.scenario import ControllerSettings, Scenario, ScenarioSpec, example2
from rhcflight.sitl.simulator import SitlConfig, Simulator

TURNS, TIME, UNLIM, SPEED, WAYPOINT = (mavlink.MAV_CMD_NAV_LOITER_TURNS, mavlink.MAV_CMD_NAV_LOITER_TIME,
                                       mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_DO_CHANGE_SPEED,
                                       mavlink.MAV_CMD_NAV_WAYPOINT)
M = mavlink.MAV_MISSION_TYPE_MISSION


def test_the_item_commands_are_mavlinks():
    assert (mission.LOITER_TURNS, mission.LOITER_TIME, mission.LOITER_UNLIM, mission.DO_CHANGE_SPEED,
            mission.NAV_WAYPOINT) == (TURNS, TIME, UNLIM, SPEED, WAYPOINT)


def _items(*specs):
    return [MissionItem(k, cmd, *params) for k, (cmd, *params) in enumerate(specs)]


def test_items_make_legs_the_speed_and_the_sign_give_the_rate():
    legs = legs_of(_items((WAYPOINT,), (TURNS, 2.0, 0.0, 2.0), (SPEED, 0.0, 1.2, 0.0), (TIME, 8.0, 0.0, -1.5),
                          (SPEED, 0.0, -1.0), (UNLIM, 0.0, 0.0, 2.4)), xi_now=-0.7)
    assert [(g.item, g.rho, g.turns, g.time_s) for g in legs] == [(1, 2.0, 2.0, None), (3, 1.5, None, 8.0),
                                                                  (5, 2.4, None, None)]
    assert [g.xi for g in legs] == pytest.approx([0.7, -0.8, 0.5])  # |xi| of the flight, then v / rho
    assert legs[0].hold_s == pytest.approx(4 * math.pi / 0.7) and legs[2].hold_s == math.inf
    assert Mission((), legs).leg_at(2) == 1 and Mission((), legs).leg_at(6) is None


@pytest.mark.parametrize("specs,result,reason", [
    ([(TURNS, 0.0, 0.0, 2.0)], "INVALID_PARAM1", "mission item 0: turns (param1) = 0 must be > 0"),
    ([(TIME, math.nan, 0.0, 2.0)], "INVALID_PARAM1", "mission item 0: time (param1)=nan is not finite"),
    ([(TURNS, 1.0, 0.0, 0.0)], "INVALID_PARAM3", "radius (param3) = 0 m: it must be non-zero"),
    ([(TURNS, 1.0, 0.0, 2.0, 0.0, 0.5)], "INVALID_PARAM5_X", "the centre is 0.5 m north of the floor's origin"),
    ([(SPEED, 0.0, -2.0), (UNLIM, 0.0, 0.0, 2.0)], "INVALID_PARAM2", "speed (param2) = -2 m/s must be > 0"),
    ([(TURNS, 1.0, 0.0, 2.0), (WAYPOINT,)], "UNSUPPORTED", "mission item 1: command 16 is not one this vehicle flies"),
    ([(UNLIM, 0.0, 0.0, 2.0), (TURNS, 1.0, 0.0, 2.0)], "INVALID", "follows LOITER_UNLIM (item 0), which never ends"),
    ([(SPEED, 0.0, 1.0)], "INVALID", "the mission has no leg"),
])
def test_a_bad_item_is_refused_naming_it_the_value_and_the_rule(specs, result, reason):
    with pytest.raises(MissionItemError) as exc:
        legs_of(_items(*specs), xi_now=0.7)
    assert exc.value.result == result and reason in str(exc.value)
    assert hasattr(mavlink, f"MAV_MISSION_{result}")


def test_a_leg_is_reached_after_its_dwell_and_ends_its_turns_later():
    legs = (Leg(0, 2.0, 0.5, turns=1.0), Leg(1, 1.5, 0.5, time_s=2.0))
    run = MissionRun(Mission((), legs), np.eye(6), np.eye(2), 0.02, 4.5)
    assert run.start(0.0) == legs[0] and run.state == mission.ACTIVE
    t, nxt = 0.0, None
    for k in range(1, 2000):
        t = k * 0.02
        err = 1.0 if t < 3.0 or 3.2 <= t < 4.0 else 0.01  # a blip below the tolerance is not arrival
        nxt = run.update(t, err)
        if nxt is not None:
            break
    assert run.reached == [0] and run.records[0]["reached_s"] == pytest.approx(4.0)
    assert nxt == legs[1] and t == pytest.approx(4.0 + 2 * math.pi / 0.5, abs=0.02)
    for k in range(1, 200):
        run.update(t + k * 0.02, 0.01)
    assert run.state == mission.COMPLETE and run.reached == [0, 1] and run.current_item == 1


def _flight(duration=48.0, settings=None):
    sc = example2()
    spec = ScenarioSpec(Scenario(sc.name, sc.circle, sc.z0, duration), settings or ControllerSettings())
    tk = ControllerTick(FlightConfig.of(spec, duration_given=True), clock=lambda: 0.0)
    h = CommandHandler(tk, "1")
    g = GcsHandler(GcsConfig(sysid=1), tk, h, mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
    return spec, tk, h, g


class _Gcs:
    def __init__(self, g):
        self.g, self.mav = g, mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(self, msg):
        """``msg`` as the autopilot receives it: packed and parsed (its source ids set)."""
        return self.g.handle([self.mav.parse_char(msg.pack(self.mav))])

    def upload(self, items, frame=mavlink.MAV_FRAME_LOCAL_NED):
        (req,) = self.send(self.mav.mission_count_encode(1, 1, len(items), M))
        for seq, (cmd, p1, p2, p3) in enumerate(items):
            assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == seq and req.mission_type == M
            xy = (0, 0) if frame == mavlink.MAV_FRAME_LOCAL_NED else (round(link.CALTECH_HOME[0] * 1e7),
                                                                       round(link.CALTECH_HOME[1] * 1e7))
            (req,) = self.send(self.mav.mission_item_int_encode(1, 1, seq, frame, cmd, 0, 1, p1, p2, p3, 0, *xy, 0, M))
        assert req.get_type() == "MISSION_ACK" and req.mission_type == M
        return req.type


def test_a_mission_uploaded_over_mavlink_is_flown_in_order_and_reported():
    """Three circles uploaded with the mission protocol (a global frame at home), started by
    MAV_CMD_MISSION_START: each reached in order (MISSION_ITEM_REACHED, MISSION_CURRENT moving on),
    the MISSION mode in the heartbeat, each leg in the summary; the download gives the items back."""
    spec, tk, h, g = _flight()
    gcs = _Gcs(g)
    items = [(TIME, 1.0, 0.0, 2.0), (SPEED, 0.0, 1.26, 0.0), (TIME, 2.0, 0.0, 1.8), (UNLIM, 0.0, 0.0, 2.1)]
    assert gcs.upload(items, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) == mavlink.MAV_MISSION_ACCEPTED
    (count,) = gcs.send(gcs.mav.mission_request_list_encode(1, 1, M))
    back = [gcs.send(gcs.mav.mission_request_int_encode(1, 1, k, M))[0] for k in range(count.count)]
    assert [(b.command, b.param1, b.param2, b.param3) for b in back] == [pytest.approx(i) for i in items]
    assert {(b.frame, b.x, b.y) for b in back if b.command != SPEED} == {
        (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, round(link.CALTECH_HOME[0] * 1e7), round(link.CALTECH_HOME[1] * 1e7))}
    (ack,) = gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    sim, now, reached, current, modes = Simulator(SitlConfig(spec)), 0.0, [], [], set()
    while not sim.done:
        ans = tk.receive([(link.usec(sim.t), sim.plant.X.copy())]).answer
        sim.step(ans.forces, fans_on=ans.armed)
        tk.record()
        for m in g.periodic(now):
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            elif m.get_type() == "MISSION_CURRENT" and (not current or current[-1] != m.seq):
                current.append(m.seq)
            elif m.get_type() == "HEARTBEAT":
                modes.add(m.custom_mode)
        now += 0.02
    assert reached == [0, 2, 3] and current == [0, 2, 3] and 5 in modes  # MISSION
    legs = tk.summary()["legs"]
    assert [(g_["item"], g_["rho"]) for g_ in legs] == [(0, 2.0), (2, 1.8), (3, 2.1)]
    assert legs[1]["xi"] == pytest.approx(0.7) and legs[2]["xi"] == pytest.approx(0.6)  # 1.26 m/s
    assert legs[0]["ended_s"] == pytest.approx(legs[0]["reached_s"] + 1.0, abs=0.03)
    assert legs[1]["started_s"] == legs[0]["ended_s"] and legs[2]["ended_s"] is None
    for g_ in legs:
        assert g_["converged_s"] is not None and g_["converged_s"] <= g_["reached_s"] + 1e-9 and g_["cost"] > 0
    # LOITER_UNLIM: flown for good, the mission still active on its last item
    assert tk.circle.rho == 2.1 and tk.view.mission.state == mission.ACTIVE and tk.view.mission.current == 3


def test_an_infeasible_item_is_refused_at_upload_with_its_reason_and_nothing_changes():
    st = ControllerSettings(estimator="none", keepouts=((0.0, 1.6, 0.2),))
    spec, tk, h, g = _flight(settings=st)
    gcs = _Gcs(g)
    assert gcs.upload([(SPEED, 0.0, 1.2, 0.0), (TIME, 5.0, 0.0, 2.4)]) == mavlink.MAV_MISSION_ACCEPTED
    held = tk.view.mission
    # the trim of 2.9 m at 0.7 rad/s, then a circle through the keep-out
    for bad, why in [((TURNS, 1.0, 0.0, -2.9), "trim force"), ((TIME, 3.0, 0.0, 1.6), "keepout 0")]:
        assert gcs.upload([(TIME, 1.0, 0.0, 2.0), bad]) == mavlink.MAV_MISSION_INVALID_PARAM3
        said = " ".join(t for _, t in tk.pop_events())
        assert "mission item 1" in said and why in said, said
        assert tk.view.mission == held
    # MISSION_START with no leg at or after the item: denied, the reason said
    (ack,) = gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 4, 0, 0, 0, 0, 0, 0))
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert "no leg at or after item 4" in " ".join(t for _, t in tk.pop_events())
    # a fence change that a leg of the mission would cross: refused as the circle flown would be
    ok, reason = h.handle("fence", json.dumps({"keepouts": [[0.0, 2.45, 0.1]]}).encode())
    assert not ok and "mission item 1: rho=2.4 m" in reason, reason


def test_cmd_mission_flies_legs_a_circle_pauses_it_and_start_resumes():
    spec, tk, h, g = _flight(settings=ControllerSettings(estimator="none"))
    tk.receive([(0, _start(spec))])
    ok, body = h.handle("mission", json.dumps({"legs": [{"rho": 1.8, "xi": -0.6, "turns": 1},
                                                         {"rho": 2.2, "time_s": 5}]}).encode())
    assert ok and [g_["xi"] for g_ in body["legs"]] == pytest.approx([-0.6, -0.6])
    assert tk.circle.rho == 1.8 and tk.view.mission.state == mission.ACTIVE
    assert [i.command for i in tk.view.mission.items] == [SPEED, TURNS, SPEED, TIME]  # their MAVLink form
    for payload, reason in [({"legs": [{"rho": 1.8, "turns": 1, "time_s": 2}]}, "legs.0: turns or time_s, not both"),
                            ({"legs": [{"rho": 2.0, "turns": 1}, {"rho": 0.5}]}, "legs.1: rho=0.5 m is off the floor"),
                            ({"legs": [{"rho": 2.0, "turns": -1}]}, "legs.0: turns (param1) = -1 must be > 0"),
                            ({"start": True, "item": 9}, "item=9: no leg at or after it")]:
        ok, why = h.handle("mission", json.dumps(payload).encode())
        assert not ok and reason in why, why
        assert tk.circle.rho == 1.8
    ok, _ = h.handle("circle", b'{"rho": 2.5, "xi": 0.5}')
    assert ok and tk.view.mission.state == mission.PAUSED and tk.circle.rho == 2.5
    ok, body = h.handle("mission", b'{"start": true, "item": 3}')
    assert ok and body == {"state": mission.ACTIVE, "item": 3} and tk.circle.rho == 2.2
    ok, body = h.handle("mission", b'{"legs": []}')
    assert ok and tk.view.mission is None


def _start(spec):
    from rhcflight.common.vehicle import polar_to_cartesian

    return tuple(polar_to_cartesian(np.asarray(spec.scenario.z0, dtype=float)))


def test_the_mission_mode_flies_the_mission_and_a_circle_mode_leaves_it():
    spec, tk, h, g = _flight(settings=ControllerSettings(estimator="none"))
    gcs = _Gcs(g)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    (ack,) = gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, custom, 5, 0, 0, 0, 0, 0))
    assert ack.result == mavlink.MAV_RESULT_DENIED  # no mission held
    assert gcs.upload([(WAYPOINT, 0.0, 0.0, 0.0), (TURNS, 2.0, 0.0, 1.7)]) == mavlink.MAV_MISSION_ACCEPTED
    (ack,) = gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_STANDARD_MODE, 0,
                                                  mavlink.MAV_STANDARD_MODE_MISSION, 0, 0, 0, 0, 0, 0))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and tk.circle.rho == 1.7
    assert g.heartbeat().custom_mode == 5
    (ack,) = gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, custom, 1, 0, 0, 0, 0, 0))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and g.heartbeat().custom_mode == 1
    assert tk.view.mission.state == mission.PAUSED and tk.circle.rho == 1.7  # the leg's circle flown on
    cur = gcs.send(gcs.mav.mission_set_current_encode(1, 1, 1))
    assert [(m.seq, m.mission_state) for m in cur] == [(1, mavlink.MISSION_STATE_PAUSED)]
    # starting a mission does not arm: a disarmed vehicle holds it started, IDLE
    tk.set_armed(False)
    (ack,) = gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and not tk.armed and g.heartbeat().custom_mode == 0
    assert tk.view.mission.state == mission.ACTIVE


MISSION = [{"rho": 2.0, "time_s": 1.0}, {"rho": 1.8, "xi": -0.6, "time_s": 2.0}, {"rho": 2.1, "xi": 0.6}]


def test_a_mission_from_the_start_flies_the_same_in_rhc_sim_and_in_the_autopilots_tick():
    """``--mission`` (a scenario's mission): rhc-sim's one-process flight and the autopilot's tick
    against the SITL's plant fly the same legs, to the tick."""
    from rhcflight.common.mission import legs_from_data
    from rhcflight.ground.harness import run_spec

    sc = example2()
    spec = ScenarioSpec(Scenario(sc.name, sc.circle, sc.z0, 46.0, legs_from_data(MISSION, sc.circle.xi)),
                        ControllerSettings(estimator="none"))
    ref, _, _ = run_spec(spec)
    tk = ControllerTick(FlightConfig.of(spec, duration_given=True), clock=lambda: 0.0)
    sim = Simulator(SitlConfig(spec))
    while not sim.done:
        ans = tk.receive([(link.usec(sim.t), sim.plant.X.copy())]).answer
        sim.step(ans.forces, fans_on=ans.armed)
    legs = tk.summary()["legs"]
    assert [g["item"] for g in ref["legs"]] == [1, 3, 5] and [g["reached_s"] is not None for g in legs] == [True] * 3
    for a, b in zip(ref["legs"], legs):
        for k in ("started_s", "reached_s", "ended_s", "converged_s"):
            assert a[k] == pytest.approx(b[k], abs=1e-9), k
        assert a["cost"] == pytest.approx(b["cost"], rel=1e-9)


def test_the_mission_option_and_the_scenario_files_key_are_checked_by_the_circles_rules(tmp_path, capsys):
    from rhcflight.common.scenario import check_flight
    from rhcflight.common.scenario_schema import parse_scenario_dict
    from rhcflight.ground import sim

    spec = parse_scenario_dict({"mission": MISSION})
    assert [g.rho for g in spec.scenario.mission] == [2.0, 1.8, 2.1]
    for mission, why in [([{"rho": 2.0, "time_s": 1}, {"rho": 2.9}], "--mission legs.1: trim force"),
                         ([{"rho": 2.0, "turns": 1, "time_s": 2}], "legs.0: turns or time_s, not both"),
                         ([{"rho": 2.0, "speed": 1}], "legs.0: unknown keys ['speed']")]:
        with pytest.raises(ValueError, match=why.replace("[", r"\[").replace("]", r"\]")):
            check_flight(parse_scenario_dict({"mission": mission}))
    with pytest.raises(SystemExit):
        sim.main(["--mission", "[{rho: 2}]"])
    assert "--mission: not JSON" in capsys.readouterr().err
    from rhcflight.sitl import app as sitl_app
    with pytest.raises(SystemExit):
        sitl_app.main(["--mission", "[]"])
    assert "--mission is an option of rhc-sim and rhc-autopilot, not of rhc-sitl" in capsys.readouterr().err


def test_rhc_ground_mission_builds_cmd_missions_payloads():
    import argparse

    from rhcflight.ground.cli import _mission_payload

    def args(legs=None, hold=False, start=None, pause=False):
        return argparse.Namespace(legs=legs, hold=hold, start=start, pause=pause)

    assert _mission_payload(args('[{"rho": 2, "turns": 1}]')) == {"legs": [{"rho": 2, "turns": 1}], "start": True}
    assert _mission_payload(args("[]", hold=True)) == {"legs": [], "start": False}
    assert _mission_payload(args(start=3)) == {"start": True, "item": 3}
    assert _mission_payload(args(pause=True)) == {"pause": True}
    with pytest.raises(ValueError, match="the legs are not JSON"):
        _mission_payload(args("[{rho: 2}]"))
    with pytest.raises(ValueError, match="without --pause or --start"):
        _mission_payload(args("[]", pause=True))


def test_a_complete_mission_is_said_once():
    legs = [{"rho": 2.0, "time_s": 0.5}]
    sc = example2()
    from rhcflight.common.mission import legs_from_data

    spec = ScenarioSpec(Scenario(sc.name, sc.circle, sc.z0, 24.0, legs_from_data(legs, sc.circle.xi)),
                        ControllerSettings(estimator="none"))
    tk = ControllerTick(FlightConfig.of(spec, duration_given=True), clock=lambda: 0.0)
    sim, said = Simulator(SitlConfig(spec)), []
    while not sim.done:
        ans = tk.receive([(link.usec(sim.t), sim.plant.X.copy())]).answer
        sim.step(ans.forces, fans_on=ans.armed)
        said += [t for _, t in tk.pop_events() if t.startswith("mission complete")]
    assert tk.view.mission.state == mission.COMPLETE and len(said) == 1
