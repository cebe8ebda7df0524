"""Keep-out discs and the inclusion circle: the rule at every entry point, the RHC planning around
them (both solvers), the SITL's record of the clearance, and the sweep's draw."""

import dataclasses

import numpy as np
import pytest

from rhcflight.autopilot.commands import CommandError, CommandHandler
from rhcflight.autopilot.config import FlightConfig
from rhcflight.autopilot.rhc import RecedingHorizonController
from rhcflight.autopilot.tick import ControllerTick
from rhcflight.common.fences import (FENCE_MARGIN_M, check_circle_against_fences, check_start_outside, clearances,
                                     fence_excess)
from rhcflight.common.reference import InfeasibleReference
from rhcflight.common.scenario import ControllerSettings, ScenarioSpec, check_flight, example2
from rhcflight.common.scenario_schema import parse_scenario_dict
from rhcflight.common.settings import RhcTuning
from rhcflight.ground.harness import run_spec
from rhcflight.ground.sweep import sweep_specs

#: A disc of 0.3 m centred where Example 2's RHC flies at t = 3 s (without fences): issue 26's case.
ON_THE_PATH = (-2.3445, -0.4835, 0.3)


def test_clearance_and_excess_known_answers():
    c = clearances(np.array([0.0, 1.0]), np.array([2.0, 0.0]), [(0.0, 0.0, 1.0)], (0.0, 0.0, 3.0))
    np.testing.assert_allclose(c, [[1.0, 1.0], [0.0, 2.0]])
    # polar points: r = 2 on the x axis is 0.5 inside a disc of 1 at (2.5, 0), with a 0.1 margin 0.6
    assert fence_excess(2.0, 0.0, [(2.5, 0.0, 1.0)], None, 0.1) == pytest.approx(0.6)
    assert fence_excess(2.0, np.pi, [(2.5, 0.0, 1.0)], None, 0.1) == 0.0


@pytest.mark.parametrize("rho,keepouts,inclusion,reason", [
    (2.0, [(0.0, 2.1, 0.3)], None, "the circle runs 0.2 m into it (keepout 0: x=0, y=2.1, radius=0.3 m)"),
    (2.0, [(0.0, 2.32, 0.3)], None, "passes 0.02 m from its edge (keepout 0"),
    (2.0, [], (0.0, 0.0, 2.0), "the circle reaches 2 m from the centre of the inclusion circle"),
    (2.0, [], (0.5, 0.0, 2.52), "reaches 2.5 m"),
])
def test_a_circle_that_crosses_a_fence_is_refused_with_its_reason(rho, keepouts, inclusion, reason):
    with pytest.raises(InfeasibleReference) as exc:
        check_circle_against_fences(rho, keepouts, inclusion)
    assert reason in str(exc.value) and f"{FENCE_MARGIN_M:g} m" in str(exc.value)


def test_the_rules_at_start_settings_and_scenario_file():
    with pytest.raises(ValueError, match=r"keepout 0 \(0.0, 0.0, -1.0\): radius=-1 m must be > 0"):
        ControllerSettings(keepouts=((0.0, 0.0, -1.0),))
    with pytest.raises(ValueError, match="at most 8"):
        ControllerSettings(keepouts=tuple((3.0, float(i), 0.1) for i in range(9)))
    with pytest.raises(ValueError, match=r"keepouts must be a list of finite \(x, y, radius\)"):
        ControllerSettings(keepouts=((0.0, 1.0),))
    sc = example2()  # starts at r = 1, beta = -3 pi / 4: (-0.707, -0.707)
    with pytest.raises(ValueError, match=r"the vehicle at \(-0.707, -0.707\) m is inside keepout 0"):
        check_flight(ScenarioSpec(sc, ControllerSettings(keepouts=((-0.7, -0.7, 0.2),))))
    with pytest.raises(ValueError, match="outside the inclusion circle"):
        check_start_outside(2.0, 0.0, (), (0.0, 0.0, 1.5))
    spec = parse_scenario_dict({"initial": {"preset": "example2"},
                                "controller": {"keepouts": [list(ON_THE_PATH)], "inclusion": [0.0, 0.0, 2.9]}})
    assert spec.settings.keepouts == (ON_THE_PATH,) and spec.settings.inclusion == (0.0, 0.0, 2.9)


def test_a_circle_command_across_a_keepout_is_refused_and_the_flight_keeps_its_circle():
    spec = ScenarioSpec(example2(), ControllerSettings(estimator="none", keepouts=(ON_THE_PATH,)))
    tk = ControllerTick(FlightConfig.of(spec), clock=lambda: 0.0)
    h = CommandHandler(tk, "1")
    with pytest.raises(CommandError, match=r"cmd/circle: rho=2.4 m: the circle runs .* into it \(keepout 0"):
        h.prepare("circle", b'{"rho": 2.4, "xi": 0.7}', tk.view)
    with pytest.raises(CommandError, match=r"CIRC_RADIUS=2.4: rho=2.4 m: the circle runs"):
        h.prepare_param("CIRC_RADIUS", 2.4, tk.view)
    assert tk.circle.rho == 2.0
    h.prepare("circle", b'{"rho": 1.5, "xi": 0.7}', tk.view)  # clear of it: accepted


def test_example2_plans_around_a_keepout_on_its_path():
    """Issue 26: Example 2 with a keep-out of 0.3 m where today's RHC flies at t = 3 s."""
    free, free_log, _ = run_spec(ScenarioSpec(example2(), ControllerSettings(estimator="none")))
    assert clearances(free_log.X_steps[:, 0], free_log.X_steps[:, 1], [ON_THE_PATH]).min() < -0.25  # on its path
    s, log, _ = run_spec(ScenarioSpec(example2(), ControllerSettings(keepouts=(ON_THE_PATH,))))
    assert s["fence_clearance_m"][0] >= -1e-3 and s["fence_violation_m"] <= 1e-3  # the SITL's record, every step
    assert s["radius_violation_m"] <= 1e-3 and s["qp_failures"] == 0
    assert s["converged_s"] is not None and s["converged_s"] <= 25.0
    # the LQR does not know the fences (docs/fences.md): it flies as without them
    lqr, _, _ = run_spec(ScenarioSpec(example2(), ControllerSettings(controller="lqr", keepouts=(ON_THE_PATH,))))
    assert lqr["radius_violation_m"] > 0.3


@pytest.mark.parametrize("rate", [None, 0.05], ids=["no-rate-limit", "rate-limit"])
def test_the_hard_solver_keeps_the_fences_as_osqp_does(rate):
    """A QP given to the condensed solver (DAQP) has the fences' rows too (after the rate rows,
    when there are: their bounds are apart): the same first move as a tight OSQP solve, where a
    plan without them would cut through the disc."""
    sc = example2()
    st = ControllerSettings(estimator="none", keepouts=(ON_THE_PATH,), force_rate_limit=rate,
                            tuning=RhcTuning(eps_abs=1e-9, eps_rel=1e-9, max_iter=200_000, qp_solver="osqp"))
    t = 1.0
    # a state near the disc, from the flight that ignores it
    _, log, _ = run_spec(ScenarioSpec(dataclasses.replace(sc, duration_s=t), dataclasses.replace(st, keepouts=())))
    Z = log.Z[-1]
    moves = []
    # OSQP, the condensed solver, and (no rate limit: its rows are stage-wise) the structured
    # solver, whose active set holds the fence's rows where they bind
    for solver in ("osqp", "daqp") + (("riccati",) if rate is None else ()):
        tuning = dataclasses.replace(st.tuning, qp_solver=solver if solver != "daqp" else "osqp")
        ctl = RecedingHorizonController(sc.circle, dataclasses.replace(st, tuning=tuning))
        ctl.step(t - 0.02, log.Z[-2])  # a warm plan to start from
        if solver == "daqp":
            ctl.qp.policy.held = 1  # a hard stretch's hold: this QP goes to the condensed solver
        out = ctl.step(t, Z)
        assert out.solver == solver
        moves.append(out.forces)
        planned = np.asarray(out.plan)
        assert clearances(planned[:, 0] * np.cos(planned[:, 1]), planned[:, 0] * np.sin(planned[:, 1]),
                          [ON_THE_PATH]).min() > -0.02
    for move in moves[1:]:
        np.testing.assert_allclose(move, moves[0], atol=2e-3)


def test_the_sweep_draws_feasible_keepouts_reproducibly():
    base = ScenarioSpec(example2())
    a, b = sweep_specs(base, 30, 3, fences=3), sweep_specs(base, 30, 3, fences=3)
    assert [s.settings.keepouts for s in a] == [s.settings.keepouts for s in b]
    assert [s.scenario.z0 for s in a] == [s.scenario.z0 for s in sweep_specs(base, 30, 3)]  # the starts stay
    for s in a:
        assert 1 <= len(s.settings.keepouts) <= 3
        check_flight(s)  # every one feasible by the rule of the entry points


def test_the_keepout_flag_repeats_and_a_bad_one_exits_naming_it(capsys):
    from rhcflight.common.options import resolve_spec
    from rhcflight.ground.sim import build_parser, main

    spec = resolve_spec(build_parser().parse_args([f"--keepout={ON_THE_PATH[0]},{ON_THE_PATH[1]},0.3",
                                                    "--keepout=1.2,2.2,0.3", "--inclusion=0,0,2.9"]))
    assert spec.settings.keepouts == (ON_THE_PATH, (1.2, 2.2, 0.3)) and spec.settings.inclusion == (0.0, 0.0, 2.9)
    with pytest.raises(SystemExit) as exc:
        main(["--keepout=0,2.1,0.3"])
    assert exc.value.code == 2
    assert "rho=2 m: the circle runs 0.2 m into it (keepout 0: x=0, y=2.1, radius=0.3 m)" in capsys.readouterr().err


def test_sys_status_reports_the_geofence_honestly():
    """The geofence bits of SYS_STATUS: healthy with no fence (MAVProxy said "fence breach" at
    connect when the bit was clear), present and enabled with one, unhealthy inside it; and
    FENCE_STATUS with fences: breached inside one, the entry counted."""
    from rhcflight.autopilot.gcs import GcsHandler
    from rhcflight.autopilot.config import GcsConfig
    from rhcflight.common import link
    from rhcflight.common.link import mavlink
    from rhcflight.common.vehicle import polar_to_cartesian

    bit = mavlink.MAV_SYS_STATUS_GEOFENCE

    def status(keepouts, Z):
        st = ControllerSettings(estimator="none", keepouts=keepouts)
        tk = ControllerTick(FlightConfig.of(ScenarioSpec(example2(), st)), clock=lambda: 0.0)
        if Z is not None:
            tk.receive([(0, tuple(polar_to_cartesian(np.array(Z))))])
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=link.AUTOPILOT_COMPID)
        g = GcsHandler(GcsConfig(sysid=1), tk, CommandHandler(tk, "1"), mav)
        out = g.periodic(0.0)
        m = next(m for m in out if m.get_type() == "SYS_STATUS")
        fs = [(f.breach_status, f.breach_count, f.breach_type) for f in out if f.get_type() == "FENCE_STATUS"]
        return (m.onboard_control_sensors_present & bit, m.onboard_control_sensors_enabled & bit,
                m.onboard_control_sensors_health & bit), fs

    z0 = example2().z0
    assert status((), z0) == ((0, 0, bit), [])  # no fence: no FENCE_STATUS
    assert status((ON_THE_PATH,), z0) == ((bit, bit, bit), [(0, 0, mavlink.FENCE_BREACH_NONE)])
    # the vehicle inside the disc (a state the flight did not start in: a disc is refused there)
    inside = (2.39, float(np.arctan2(-0.4835, -2.3445)), 0.0, 0.0, 0.0, 0.0)
    assert status((ON_THE_PATH,), inside) == ((bit, bit, 0), [(1, 1, mavlink.FENCE_BREACH_BOUNDARY)])


def test_cmd_fence_replaces_the_fences_by_the_same_rule():
    """cmd/fence (Zenoh; a MAVLink fence upload goes through the same call): refused with the
    reason against the circle flown and the vehicle's place now, or a rebuild with the new set."""
    from rhcflight.autopilot.commands import SettingsRequest

    spec = ScenarioSpec(example2(), ControllerSettings(estimator="none"))
    tk = ControllerTick(FlightConfig.of(spec), clock=lambda: 0.0)
    h = CommandHandler(tk, "1")
    ok = h.prepare("fence", b'{"keepouts": [[-2.3445, -0.4835, 0.3]]}', tk.view)
    assert isinstance(ok, SettingsRequest) and ok.settings.keepouts == (ON_THE_PATH,)
    assert ok.reply == {"keepouts": [list(ON_THE_PATH)], "inclusion": None}
    for payload, reason in [
        (b'{"keepouts": [[0, 2.1, 0.3]]}', "cmd/fence: rho=2 m: the circle runs 0.2 m into it (keepout 0"),
        (b'{"keepouts": [[-0.7, -0.7, 0.2]]}', "cmd/fence: the vehicle at (-0.707, -0.707) m is inside keepout 0"),
        (b'{"keepouts": [[0, 0, -1]]}', "cmd/fence: keepout 0 (0.0, 0.0, -1.0): radius=-1 m must be > 0"),
        (b'{"keepouts": [[0, 0]]}', "cmd/fence: keepouts.0: List should have at least 3 items"),
        (b'{"inclusion": [0, 0, 1.9]}', "cmd/fence: rho=2 m: the circle reaches 2 m from the centre"),
        (b'{"fences": []}', "cmd/fence: fences: Extra inputs are not permitted"),
    ]:
        with pytest.raises(CommandError) as exc:
            h.prepare("fence", payload, tk.view)
        assert reason in str(exc.value), str(exc.value)
    assert tk.settings.keepouts == ()  # nothing changed by a refusal


def _fence_gcs(keepouts=()):
    from rhcflight.autopilot.config import GcsConfig
    from rhcflight.autopilot.gcs import GcsHandler
    from rhcflight.common import link
    from rhcflight.common.link import mavlink

    st = ControllerSettings(estimator="none", keepouts=keepouts)
    tk = ControllerTick(FlightConfig.of(ScenarioSpec(example2(), st)), clock=lambda: 0.0)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=link.AUTOPILOT_COMPID)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(m):  # a message as the autopilot receives it: from the GCS's system and component
        m.pack(gcs)
        m._header = mavlink.MAVLink_header(m.id, srcSystem=255, srcComponent=190)
        return m

    return tk, GcsHandler(GcsConfig(sysid=1), tk, CommandHandler(tk, "1"), mav), gcs, send, mavlink


def test_a_fence_upload_over_mavlinks_mission_protocol_replaces_the_fences():
    """MISSION_COUNT, MISSION_REQUEST_INT for each, MISSION_ITEM_INT, MISSION_ACK: a keep-out in
    LOCAL_NED and one in the global frame through home; then the download (global), a refusal, a
    clear."""
    from rhcflight.common import link

    tk, g, gcs, send, mavlink = _fence_gcs()
    F = mavlink.MAV_MISSION_TYPE_FENCE
    (req,) = g.handle([send(gcs.mission_count_encode(1, 1, 2, F))])
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 0 and req.mission_type == F
    local = gcs.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_LOCAL_NED, 5004, 0, 1, 0.3, 0, 0, 0,
                                        int(ON_THE_PATH[0] * 1e4), int(ON_THE_PATH[1] * 1e4), 0.0, F)
    (req,) = g.handle([send(local)])
    assert req.seq == 1
    lat, lon = link.local_to_global(link.CALTECH_HOME, 1.2, 2.2)
    glob = gcs.mission_item_int_encode(1, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 5004, 0, 1, 0.3, 0, 0, 0,
                                       int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0, F)
    (ack,) = g.handle([send(glob)])
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == F
    (k0, k1) = tk.settings.keepouts
    assert k0 == pytest.approx(ON_THE_PATH, abs=1e-4) and k1 == pytest.approx((1.2, 2.2, 0.3), abs=0.02)
    # the download: what the flight holds, in LOCAL_NED
    (count,) = g.handle([send(gcs.mission_request_list_encode(1, 1, F))])
    assert count.count == 2
    (item,) = g.handle([send(gcs.mission_request_int_encode(1, 1, 0, F))])
    assert (item.command, item.frame, item.param1) == (5004, mavlink.MAV_FRAME_GLOBAL, pytest.approx(0.3))
    assert (item.x, item.y) == tuple(round(v * 1e7) for v in link.local_to_global(link.CALTECH_HOME, *k0[:2]))
    # a keep-out across the circle: refused with the reason, the fences unchanged
    g.handle([send(gcs.mission_count_encode(1, 1, 1, F))])
    (ack,) = g.handle([send(gcs.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_LOCAL_NED, 5004, 0, 1, 0.3,
                                                        0, 0, 0, 0, 21000, 0.0, F))])
    assert ack.type == mavlink.MAV_MISSION_DENIED and len(tk.settings.keepouts) == 2
    # a polygon vertex: unsupported; a bad radius: INVALID_PARAM1
    for cmd, radius, result in [(5002, 0.3, mavlink.MAV_MISSION_UNSUPPORTED),
                                (5004, -1.0, mavlink.MAV_MISSION_INVALID_PARAM1)]:
        g.handle([send(gcs.mission_count_encode(1, 1, 1, F))])
        (ack,) = g.handle([send(gcs.mission_item_int_encode(1, 1, 0, mavlink.MAV_FRAME_LOCAL_NED, cmd, 0, 1, radius,
                                                            0, 0, 0, 0, 0, 0.0, F))])
        assert ack.type == result
    # clear
    (ack,) = g.handle([send(gcs.mission_clear_all_encode(1, 1, F))])
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and tk.settings.keepouts == ()
    # rally points: said, not silent; no mission held: a list of none
    (ack,) = g.handle([send(gcs.mission_count_encode(1, 1, 1, mavlink.MAV_MISSION_TYPE_RALLY))])
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED
    (count,) = g.handle([send(gcs.mission_request_list_encode(1, 1, mavlink.MAV_MISSION_TYPE_MISSION))])
    assert count.count == 0


def test_a_later_change_is_not_refused_for_a_fence_over_the_start():
    """A fence given in flight over the start point (the vehicle has left it) does not make a
    later settings change fail the start's rule."""
    from rhcflight.autopilot.commands import SettingsRequest

    spec = ScenarioSpec(example2(), ControllerSettings(estimator="none"))
    tk = ControllerTick(FlightConfig.of(spec), clock=lambda: 0.0)
    h = CommandHandler(tk, "1")
    tk.receive([(0, (-2.0, 0.0, 0.0, 0.0, 0.0, 0.0))])  # the vehicle now at (-2, 0): clear of the start
    change = h.prepare("fence", b'{"keepouts": [[-0.7071, -0.7071, 0.15]]}', tk.view)  # over z0's point
    assert isinstance(change, SettingsRequest)
    h.apply_now(change)
    assert tk.settings.keepouts == ((-0.7071, -0.7071, 0.15),)
    assert isinstance(h.prepare_param("Q_R", 2.0, tk.view), SettingsRequest)  # not "inside keepout 0"


def test_the_recording_and_the_floor_figure_show_the_fences(tmp_path):
    """The telemetry carries the fences; the recorder logs each set when it changes (drawn on the
    floor, kept as data), read back for `rhc-ground plot`'s floor figure."""
    import json as _json

    from rhcflight.common import link
    from rhcflight.ground.figures import floor_figure
    from rhcflight.ground.playback import entity_rows, read_fences, trace_from_recording
    from rhcflight.ground.recorder import FlightRecorder
    from rhcflight.sitl.simulator import SitlConfig, Simulator

    spec = ScenarioSpec(example2(), ControllerSettings(estimator="none", keepouts=(ON_THE_PATH,)))
    tk = ControllerTick(FlightConfig.of(spec), clock=lambda: 0.0)
    h = CommandHandler(tk, "1")
    sim = Simulator(SitlConfig(spec))
    out = tmp_path / "fenced.rrd"
    rec = FlightRecorder(str(out), ["1"])
    for k in range(60):
        if k == 40:
            ok, _ = h.handle("fence", _json.dumps({"keepouts": [list(ON_THE_PATH), [1.2, 2.2, 0.3]],
                                                   "inclusion": [0.0, 0.0, 2.9]}).encode())
            assert ok
        ans = tk.receive([(link.usec(sim.t), sim.plant.X.copy())]).answer
        sim.step(ans.forces, fans_on=ans.armed)
        rec.add("1", _json.loads(_json.dumps(tk.sample(ans, seq=k + 1))))  # as it comes over Zenoh
    rec.flush()
    rec.close()
    fences = read_fences(out, "1")
    assert [t for t, _ in fences] == pytest.approx([0.0, 0.8])
    assert fences[0][1] == {"keepouts": [list(ON_THE_PATH)], "inclusion": None}
    assert fences[1][1]["keepouts"][1] == [1.2, 2.2, 0.3] and fences[1][1]["inclusion"] == [0.0, 0.0, 2.9]
    assert entity_rows(out)["/floor/1/keepouts"] == 2
    tr = trace_from_recording(out)
    assert tr.fences == fences
    assert floor_figure(tr, tmp_path / "floor.png").stat().st_size > 20_000


def test_the_lqr_law_says_it_does_not_keep_the_fences():
    """The LQR law does not know the fences: said (a WARNING) when a fenced flight starts with it
    or switches to it; not said without fences or with the RHC."""
    said = lambda tk: [t for sev, t in tk.pop_events() if "fences are not kept" in t and sev == 4]  # noqa: E731
    fenced = ControllerSettings(estimator="none", keepouts=(ON_THE_PATH,))
    assert said(ControllerTick(FlightConfig.of(ScenarioSpec(example2(), dataclasses.replace(fenced, controller="lqr"))),
                               clock=lambda: 0.0))
    assert not said(ControllerTick(FlightConfig.of(ScenarioSpec(example2(), ControllerSettings(controller="lqr"))),
                                   clock=lambda: 0.0))
    tk = ControllerTick(FlightConfig.of(ScenarioSpec(example2(), fenced)), clock=lambda: 0.0)
    assert not said(tk)
    ok, _ = CommandHandler(tk, "1").handle("controller", b'{"controller": "lqr"}')
    assert ok and said(tk)
