"""Real MAVLink clients (pymavlink's mavutil, as MAVProxy and MAVSDK use the protocol) on the GCS
port and the API port of a flying autopilot: parameters, modes, orbit, home, no sequence gaps."""

from pathlib import Path
import subprocess
import time

import pytest
from pymavlink import mavutil

from rhcflight.common.link import api_port, autopilot_sysid, gcs_port
from rhcflight.autopilot.params import PARAMS

from .conftest import BIN, last_json, wait_message


def _client(port):
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)


_wait = wait_message


def _realtime_pair(procs, vid: int, duration: int, *ap_args: str, sitl=()):
    """An autopilot (no Zenoh) and its SITL of instance ``vid`` flying Example 1 in real time for
    ``duration`` s, with more options for each."""
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", str(vid), "--json",
                     "--no-zenoh", *ap_args)
    return ap, procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", str(duration),
                           "--instance", str(vid), "--json", *sitl)


def _stop_pair(procs, ap, sitl) -> tuple[str, str]:
    """The SITL, then the autopilot, ended by SIGTERM, each exiting 0: the autopilot's stdout and stderr."""
    for p in (sitl, ap):
        p.send_signal(15)
        rc, out, err = procs.finish(p)
        assert rc == 0, err
    return out, err


def test_a_gcs_and_an_api_client_fly_the_vehicle_over_mavlink(procs, tmp_path, new_instance):
    vid = new_instance()
    sysid = autopilot_sysid(vid)
    gcs, api = _client(gcs_port(vid)), _client(api_port(vid))
    params = tmp_path / "start.parm"
    params.write_text("# MAVProxy's param save format\nRHC_HORIZON 2.5\nQ_RDOT,10\n")
    try:
        ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", str(vid), "--json",
                         "--no-zenoh", "--params", str(params), "--tlog", str(tmp_path / "sim.tlog"),
                         "--gcs-tlog", str(tmp_path / "gcs.tlog"))
        sitl = procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "14",
                           "--instance", str(vid), "--json")
        for c in (gcs, api):  # both clients at once; RHC_CIRCLE once flying (FALLBACK while a QP fails)
            hb = _wait(c, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 1)
            assert (hb.get_srcSystem(), hb.type) == (sysid, mavutil.mavlink.MAV_TYPE_GENERIC)
        # every parameter, with its count and index; the file's values loaded
        gcs.mav.param_request_list_send(sysid, 1)
        got = {}
        end = time.monotonic() + 10
        while len(got) < len(PARAMS) and time.monotonic() < end:
            m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None:
                got[m.param_index] = m
        assert sorted(got) == list(range(len(PARAMS))) and {m.param_count for m in got.values()} == {len(PARAMS)}
        values = {m.param_id: m.param_value for m in got.values()}
        assert values["RHC_HORIZON"] == 2.5 and values["Q_RDOT"] == 10.0
        # the circle's radius set as a parameter: accepted, flown from the next tick
        gcs.mav.param_set_send(sysid, 1, b"CIRC_RADIUS", 1.5, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        v = _wait(gcs, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "CIRC_RADIUS")
        assert v.param_value == 1.5
        # a refused one: the unchanged value and the reason as STATUSTEXT
        gcs.mav.param_set_send(sysid, 1, b"CIRC_RADIUS", 9.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        v = _wait(gcs, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "CIRC_RADIUS")
        assert v.param_value == 1.5
        _wait(gcs, lambda m: m.get_type() == "STATUSTEXT" and "must lie in [0.8, 3] m" in m.text)
        # modes: LQR by DO_SET_MODE, then an orbit from the API client
        gcs.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                  mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2, 0, 0, 0, 0, 0)
        assert _wait(gcs, lambda m: m.get_type() == "COMMAND_ACK").result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        _wait(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 2)
        api.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_DO_ORBIT, 0, 2.0, 1.4, 0, 0, 0, 0, 0)
        ack = _wait(api, lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavutil.mavlink.MAV_CMD_DO_ORBIT)
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        api.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
        home = _wait(api, lambda m: m.get_type() == "HOME_POSITION")
        assert abs(home.latitude / 1e7 - 34.13765) < 1e-6
        gp = _wait(gcs, lambda m: m.get_type() == "GLOBAL_POSITION_INT")
        assert abs(gp.lat / 1e7 - 34.13765) < 1e-4  # within the floor's few metres of home
        rc, out, err = procs.finish(sitl)
        assert rc == 0, err
        ap.send_signal(15)
        rc, out, err = procs.finish(ap)
        assert rc == 0, err
        s = last_json(out)
        assert s["controller"] == "lqr"
    finally:
        gcs.close()
        api.close()
    # each client's traffic in its link's log (--gcs-tlog, and .api.tlog beside it), which MAVLink's
    # tools read: the commands each sent, and no loss (one sequence space per link and system id)
    dumps = {}
    for name in ("gcs.tlog", "gcs.api.tlog"):
        dump = subprocess.run([str(BIN / "mavlogdump.py"), "--types", "PARAM_SET,COMMAND_LONG,PARAM_VALUE",
                               str(tmp_path / name)], capture_output=True, text=True, timeout=120)
        assert dump.returncode == 0
        dumps[name] = dump.stdout
        assert _loss_percent(tmp_path / name, sysid, 1) == 0.0
    assert dumps["gcs.tlog"].count("PARAM_SET") == 2 and dumps["gcs.tlog"].count("COMMAND_LONG") == 1
    assert dumps["gcs.api.tlog"].count("COMMAND_LONG") == 2 and "PARAM_SET" not in dumps["gcs.api.tlog"]
    assert dumps["gcs.tlog"].count("PARAM_VALUE") >= len(PARAMS)


MAVSDK3 = BIN.parent / "mavsdk3"  # MAVSDK-Python 3, beside the venv (the Makefile installs it: test target)


def _mavsdk_client(version: str, vid: int, steps: list[str]) -> subprocess.CompletedProcess:
    """``tests/mavsdk_client.py`` (MAVSDK 4) or ``tests/mavsdk3_client.py`` (MAVSDK 3, its gRPC
    server a child of the client: the client's process group is ended with it)."""
    import os
    import signal
    import socket
    import sys

    here = Path(__file__).parent
    if version == "4":
        return subprocess.run([sys.executable, str(here / "mavsdk_client.py"), str(api_port(vid)), *steps],
                              capture_output=True, text=True, timeout=120)
    with socket.socket() as s:  # a free port for its mavsdk_server's gRPC
        s.bind(("127.0.0.1", 0))
        grpc_port = s.getsockname()[1]
    env = {**os.environ, "PYTHONPATH": str(MAVSDK3), "PYTHONWARNINGS": "ignore::FutureWarning"}
    p = subprocess.Popen([sys.executable, str(here / "mavsdk3_client.py"), str(api_port(vid)), str(grpc_port),
                          str(autopilot_sysid(vid)), *steps], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, start_new_session=True)
    try:
        out, err = p.communicate(timeout=150)
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)  # the client and its mavsdk_server
        except ProcessLookupError:
            pass
        p.wait()
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


@pytest.mark.parametrize("version", ["4", "3"])
def test_mavsdk_reads_the_vehicle_sets_int_and_float_params_orbits_and_only_arm_arms(procs, tmp_path, new_instance,
                                                                                    version):
    """MAVSDK 4 and 3 on the API port, as their users call them: telemetry (armed, health, home,
    position, the mode's name from the standard-mode messages), an int and a float parameter read
    and set (MAVSDK decodes ints bytewise: the API port sends them so and declares it), an orbit
    about the current centre (NaN), disarm; its manual altitude control (PX4's mode 2) leaves the
    vehicle disarmed; arm arms."""
    import json

    if version == "3" and not (MAVSDK3 / "mavsdk").is_dir():
        pytest.skip(f"MAVSDK 3 is not installed in {MAVSDK3}: `make test` installs it")
    vid = new_instance()
    ap, sitl = _realtime_pair(procs, vid, 20)
    client = _mavsdk_client(version, vid, ["telemetry", "params", "orbit:2.0,1.4", "disarm", "altitude_control", "arm"])
    steps = {s["step"]: s for s in map(json.loads, (ln for ln in client.stdout.splitlines() if ln.startswith("{")))}
    assert steps["connect"]["ok"], client.stdout + client.stderr
    tel = steps["telemetry"]
    assert tel["armed"] and tel["local_position_ok"] and tel["mode"] == "RHC_CIRCLE", tel
    assert tel["home"] == pytest.approx([34.13765, -118.1253]) and abs(tel["position"][0] - 34.13765) < 1e-4
    assert {"IDLE", "RHC_CIRCLE", "LQR_CIRCLE", "MISSION"} <= set(tel["modes"])
    assert steps["params"] == {"step": "params", "int": 0, "float": 2.0, "int_set": 1, "int_back": 0,
                               "float_set": 1.5}, steps["params"]
    assert steps["orbit"]["result"] == "SUCCESS", steps["orbit"]
    assert steps["disarm"] == {"step": "disarm", "result": "SUCCESS", "armed": False}
    assert steps["altitude_control"]["armed"] is False, steps["altitude_control"]
    assert steps["arm"] == {"step": "arm", "result": "SUCCESS", "armed": True}
    rc, out, err = procs.finish(sitl)
    assert rc == 0, err
    ap.send_signal(15)
    rc, out, err = procs.finish(ap)
    assert rc == 0, err
    assert "rho=2 xi=0.7" in err  # the orbit flown: 1.4 m/s on 2 m


def _loss_percent(tlog, sysid: int, compid: int) -> float:
    """mavloss.py's loss% of one component's stream in a .tlog, read in the links' dialect
    (``development``: in its default, ardupilotmega, CURRENT_MODE is unknown and counted as lost)."""
    p = subprocess.run([str(BIN / "mavloss.py"), "--dialect", "development", str(tlog)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    for line in p.stdout.splitlines():
        f = line.split()
        if len(f) == 5 and f[0] == str(sysid) and f[1] == str(compid):
            return float(f[4].rstrip("%"))
    pytest.fail(p.stdout)


def _sitl_loss_percent(tlog, sysid: int) -> float:
    """mavloss.py's loss% of the SITL's stream (its component, MAV_COMP_ID_USER1) in the autopilot's .tlog."""
    return _loss_percent(tlog, sysid, 25)


@pytest.mark.parametrize("loss, expected", [("0", (0.0, 0.0)), ("0.2", (15.0, 25.0))])
def test_mavloss_counts_the_loss_the_link_has(procs, tmp_path, new_instance, loss, expected):
    """Every packet of an endpoint carries the next sequence number, so mavloss.py on the .tlog
    counts what the link lost: nothing without faults, about 20% with --loss 0.2."""
    vid = str(new_instance())
    tlog = tmp_path / "sim.tlog"
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--duration", "6", "--instance", vid, "--no-zenoh",
                     "--tlog", str(tlog))
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--duration", "6", "--instance", vid, "--loss", loss,
                       "--seed", "2")
    assert procs.finish(sitl)[0] == 0 and procs.finish(ap)[0] == 0
    lo, hi = expected
    assert lo <= _sitl_loss_percent(tlog, autopilot_sysid(int(vid))) <= hi


class MavProxy:
    """MAVProxy itself, headless, on a pipe: commands in, its console lines out (a reader thread)."""

    def __init__(self, port: int, state_dir, master: str | None = None):
        import queue
        import threading

        self.p = subprocess.Popen(
            [str(BIN / "mavproxy.py"), f"--master={master or f'udpin:127.0.0.1:{port}'}", "--source-system=255",
             f"--state-basedir={state_dir}", "--dialect=development",
             "--default-modules=param,mode,link,cmdlong,arm", "--load-module=rhcflight.ground.mavproxy_modes"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=state_dir)
        self.lines: "queue.Queue[str]" = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=lambda: [self.lines.put(ln) for ln in self.p.stdout], daemon=True).start()

    def send(self, cmd: str) -> None:
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()

    def expect(self, text: str, timeout: float = 10.0) -> str:
        import queue

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                ln = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            self.seen.append(ln)
            if text in ln:
                return ln
        pytest.fail(f"MAVProxy never printed {text!r}; it printed:\n" + "".join(self.seen[-30:]))

    def close(self) -> str:
        if self.p.poll() is None:
            self.p.stdin.close()  # MAVProxy ends at the end of its input
            try:
                self.p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        while not self.lines.empty():
            self.seen.append(self.lines.get())
        return "".join(self.seen)


def test_mavproxy_fetches_sets_parameters_switches_modes_and_sees_no_loss(procs, tmp_path, new_instance):
    """MAVProxy 1.8 as the user runs it: it detects the vehicle, fetches every parameter, sets the
    circle's radius (the vehicle flies the new circle), lists the modes the vehicle sends
    (AVAILABLE_MODES, through rhcflight.ground.mavproxy_modes) and switches to LQR, and its `link`
    counts no loss; no "fence breach" from honest SYS_STATUS bits."""
    import math
    import re

    vid = new_instance()
    ap, sitl = _realtime_pair(procs, vid, 40)
    mp = MavProxy(gcs_port(vid), tmp_path)
    try:
        mp.expect(f"Detected vehicle {autopilot_sysid(vid)}:1")
        mp.expect("modes: IDLE, RHC_CIRCLE, LQR_CIRCLE, FALLBACK, FAILSAFE, MISSION")
        mp.send("param fetch")
        mp.expect(f"Received {len(PARAMS)} parameters")
        mp.send("param set CIRC_RADIUS 1.5")
        mp.expect("reference changed: rho=1.5")
        mp.send(f"param save {tmp_path / 'saved.parm'}")
        mp.expect("Saved")
        # the component metadata over MAVLink FTP, as QGroundControl reads it: the general file
        # (COMPONENT_METADATA's URI) names the parameter file by its URI and CRC32
        mp.send("module load ftp")
        mp.send(f"ftp get general.json {tmp_path / 'general.json'}")
        mp.expect("Wrote")
        mp.send(f"ftp get parameters.json {tmp_path / 'parameters.json'}")
        mp.expect("Wrote")
        mp.send("mode")
        mp.expect("Available modes:  IDLE, RHC_CIRCLE, LQR_CIRCLE")
        mp.send("mode LQR_CIRCLE")
        mp.expect("DO_SET_MODE: ACCEPTED")
        mp.expect("Mode LQR_CIRCLE")
        # the vehicle reaches the new circle: MAVProxy's own view of LOCAL_POSITION_NED
        r, end = None, time.monotonic() + 20
        while time.monotonic() < end and not (r is not None and abs(r - 1.5) < 0.05):
            time.sleep(1.0)
            mp.send("status LOCAL_POSITION_NED")
            ln = mp.expect("LOCAL_POSITION_NED {")
            x, y = (float(re.search(rf"\b{k} : (-?[0-9.e+-]+)", ln).group(1)) for k in ("x", "y"))
            r = math.hypot(x, y)
        assert r is not None and abs(r - 1.5) < 0.05, r
        mp.send("link")
        assert "0.0% loss" in mp.expect("link 1 OK")
        # MAVProxy's signing commands on a vehicle that does not sign: it goes on (it crashed on the
        # development dialect's missing RADIO id before rhcflight.ground.mavproxy_modes names it)
        mp.send("module load signing")
        mp.send("signing key somepassphrase")
        mp.expect("Setup signing key")
        mp.send("param set CIRC_RADIUS 1.6")
        mp.expect("reference changed: rho=1.6")
        mp.send("signing remove")
        mp.expect("Removed signing")
    finally:
        text = mp.close()
    assert "fence breach" not in text.lower() and "FTP: request timed out" not in text
    assert "Traceback" not in text
    import json
    import zlib

    general = json.loads((tmp_path / "general.json").read_text())
    (meta,) = general["metadataTypes"]
    raw = (tmp_path / "parameters.json").read_bytes()
    assert meta["uri"] == "mftp://parameters.json" and meta["fileCrc"] == zlib.crc32(raw)
    assert [p["name"] for p in json.loads(raw)["parameters"]] == [p.name for p in PARAMS]
    out, _ = _stop_pair(procs, ap, sitl)  # both end on SIGTERM with their summaries
    assert last_json(out)["controller"] == "lqr"
    # MAVProxy's `param save` file, read back by the README's `--params`: every parameter it holds
    # loaded, the read-only one skipped with a note; a short lockstep flight on it
    saved = (tmp_path / "saved.parm").read_text()
    assert "CIRC_RADIUS" in saved and "FS_STALE_TICKS" in saved
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--instance", str(vid), "--json", "--no-zenoh",
                     "--params", str(tmp_path / "saved.parm"))
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--duration", "1", "--instance", str(vid), "--json")
    rc, out, err = procs.finish(sitl)
    assert rc == 0, err
    ap.send_signal(15)
    rc, out, err = procs.finish(ap)
    assert rc == 0, err
    assert "FS_STALE_TICKS is read only (its value is 5): skipped" in err
    assert "reference changed: rho=1.5" in err, err


def test_mavproxy_signing_with_a_wrong_key_says_so_and_goes_on(procs, tmp_path, new_instance):
    """A vehicle that signs (--gcs-signing-key), MAVProxy given another key: it says the vehicle's
    packets fail the signature (rhcflight.ground.mavproxy_modes) and goes on; with the right key
    (the passphrase's sha256, as MAVProxy makes it) a parameter change goes through."""
    import hashlib

    vid = new_instance()
    key = tmp_path / "key.hex"
    key.write_text(hashlib.sha256(b"rightpass").hexdigest())
    ap, sitl = _realtime_pair(procs, vid, 30, "--gcs-signing-key", str(key))
    mp = MavProxy(gcs_port(vid), tmp_path)
    try:
        mp.expect(f"Detected vehicle {autopilot_sysid(vid)}:1")
        mp.send("module load signing")
        mp.send("signing key wrongpass")
        mp.expect("failed the signature", timeout=10)
        mp.send("signing key rightpass")
        mp.send("param fetch")
        mp.expect(f"Received {len(PARAMS)} parameters", timeout=20)
        mp.send("param set CIRC_RADIUS 1.5")
        mp.expect("reference changed: rho=1.5")
    finally:
        text = mp.close()
    assert "Traceback" not in text
    _stop_pair(procs, ap, sitl)


def test_two_mavproxies_on_one_vehicle_both_see_it_and_both_command_it(procs, tmp_path, new_instance):
    """MAVProxy A on the GCS port (udpin 14550 + i), MAVProxy B by udpout to the autopilot's own
    end of the link (18570 + i): both detect the vehicle; A sets a parameter, B switches the mode;
    each sees the other's change (STATUSTEXT, HEARTBEAT) and its link counts no loss."""
    from rhcflight.common.link import gcs_local_port

    vid = new_instance()
    ap, sitl = _realtime_pair(procs, vid, 30)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = MavProxy(gcs_port(vid), tmp_path / "a")
    b = MavProxy(0, tmp_path / "b", master=f"udpout:127.0.0.1:{gcs_local_port(vid)}")
    try:
        for mp in (a, b):
            mp.expect(f"Detected vehicle {autopilot_sysid(vid)}:1")
        for mp in (a, b):  # each fetches the parameters at connect (both lists answered to both)
            mp.expect(f"Received {len(PARAMS)} parameters", timeout=20)
        a.send("param set CIRC_RADIUS 1.5")
        for mp in (a, b):
            mp.expect("reference changed: rho=1.5")
        b.send("mode LQR_CIRCLE")
        b.expect("DO_SET_MODE: ACCEPTED")
        for mp in (a, b):
            mp.expect("Mode LQR_CIRCLE")
        for mp in (a, b):
            mp.send("link")
            assert "0.0% loss" in mp.expect("link 1 OK")
    finally:
        a.close()
        b.close()
    out, _ = _stop_pair(procs, ap, sitl)
    assert last_json(out)["controller"] == "lqr"


def test_one_ground_station_on_one_port_sees_and_commands_a_fleet(procs, new_instance):
    """Three vehicles told ``--gcs-host 127.0.0.2 --gcs-port P`` (another address than the
    autopilots' own, as a GCS on another host; one port for all, PX4's 14550 convention): one
    pymavlink GCS there hears all three, told apart by system id, and commands each by its id
    at its own end of the link, 18570 + i (the ACK from that vehicle only)."""
    from rhcflight.common.link import gcs_local_port

    vids = [new_instance() for _ in range(3)]
    port = gcs_port(vids[0])
    for v in vids:
        procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", str(v), "--json",
                    "--no-zenoh", "--controller", "lqr", "--gcs-host", "127.0.0.2", "--gcs-port", str(port))
        procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "20", "--instance", str(v),
                    "--json")
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.2:{port}", source_system=255, source_component=190)
    try:
        where: dict = {}
        end = time.monotonic() + 15
        while len(where) < 3 and time.monotonic() < end:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None and m.get_srcComponent() == 1:
                where[m.get_srcSystem()] = ("127.0.0.1", gcs_local_port(m.get_srcSystem() - 1))
        assert sorted(where) == sorted(autopilot_sysid(v) for v in vids), where
        for sysid, addr in where.items():
            msg = gcs.mav.command_long_encode(sysid, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                              mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
            gcs.port.sendto(msg.pack(gcs.mav), addr)
            ack = _wait(gcs, lambda m: m.get_type() == "COMMAND_ACK" and m.target_system == 255)
            assert ack.get_srcSystem() == sysid and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()


def test_mavproxy_loads_and_lists_a_fence_the_rhc_then_keeps(procs, tmp_path, new_instance):
    """MAVProxy's `fence load FILE` (a QGC WPL 110 file with a 0.3 m exclusion circle where
    Example 2's RHC flies at t = 7 s, in latitude and longitude from the vehicle's home) uploads
    it over the mission protocol; `fence list` shows it back; the flight keeps it (the SITL's
    clearance) and reports the geofence present in SYS_STATUS ("fence present", no "fence
    breach")."""
    from rhcflight.common import link

    vid = new_instance()
    ap = procs.start("rhc-autopilot", "--scenario", "example2", "--realtime", "--instance", str(vid), "--json",
                     "--no-zenoh")
    # the SITL told of the same disc (its obstacles are its start's: docs/fences.md) to record the clearance
    disc = (1.5896, -1.8557, 0.3)
    lat, lon = link.local_to_global(link.CALTECH_HOME, disc[0], disc[1])
    sitl = procs.start("rhc-sitl", "--scenario", "example2", "--realtime", "--duration", "12",
                       "--instance", str(vid), "--json", f"--keepout={disc[0]},{disc[1]},{disc[2]}")
    wpl = tmp_path / "fence.txt"
    wpl.write_text("QGC WPL 110\n"
                   f"0\t0\t0\t5004\t0.3\t0\t0\t0\t{lat:.9f}\t{lon:.9f}\t0\t1\n")
    mp = MavProxy(gcs_port(vid), tmp_path)
    try:
        mp.expect(f"Detected vehicle {autopilot_sysid(vid)}:1")
        mp.send("module load fence")
        mp.send(f"fence load {wpl}")
        mp.expect("Sent all 1 fence items")
        mp.expect("fences: 1 keep-outs")  # the autopilot's STATUSTEXT: the change applied
        mp.expect("fence present")
        mp.send("fence list")
        ln = mp.expect("p1=0.3")
        cmd, frame, got_lat, got_lon = ln.split()[:4]
        assert (cmd, frame) == ("5004", "0"), ln  # back in MAV_FRAME_GLOBAL
        assert abs(float(got_lat) - lat) < 1e-6 and abs(float(got_lon) - lon) < 1e-6, ln
    finally:
        text = mp.close()
    assert "fence breach" not in text.lower()
    rc, out, err = procs.finish(sitl)
    assert rc == 0, err
    s = last_json(out)
    # uploaded within the first seconds, before the vehicle reaches the disc (~7 s): kept
    assert s["fence_violation_m"] <= 1e-3 and s["fence_clearance_m"][0] >= -1e-3, s["fence_clearance_m"]
    ap.send_signal(15)
    rc, out, err = procs.finish(ap)
    assert rc == 0, err


def test_missions_loaded_with_mavproxy_and_with_mavsdk_are_flown_in_order_and_the_fence_kept(
        procs, tmp_path, new_instance):
    """Issue 26 against the outside references. MAVProxy: `wp load` of a QGC WPL 110 file (home, a
    speed, three circles) is held and flown by `mode MISSION`, an infeasible file refused at upload
    with the reason. MAVSDK (the API port): a geofence uploaded and read back, the mission MAVProxy
    loaded downloaded, then a mission of three circles uploaded with `mission_raw` and started
    (`start_mission`) and followed to its end (`mission_progress`). Every circle reached in order
    (MISSION_ITEM_REACHED: MAVSDK's progress; the autopilot's STATUSTEXT in MAVProxy; the
    summary's legs) and the fence kept."""
    import json
    import sys

    from rhcflight.common import link

    vid = new_instance()
    home = link.CALTECH_HOME
    disc = (0.0, -1.2, 0.15)  # inside every circle flown
    lat, lon = link.local_to_global(home, disc[0], disc[1])
    ap, sitl = _realtime_pair(procs, vid, 80, sitl=(f"--keepout={disc[0]},{disc[1]},{disc[2]}",))

    def wpl(rows):
        return "QGC WPL 110\n" + "".join(
            f"{k}\t{int(k == 0)}\t{frame}\t{cmd}\t{p1}\t{p2}\t{p3}\t0\t{home[0]:.7f}\t{home[1]:.7f}\t0\t1\n"
            for k, (frame, cmd, p1, p2, p3) in enumerate(rows))

    bad, good = tmp_path / "bad.txt", tmp_path / "mission.txt"
    bad.write_text(wpl([(0, 16, 0, 0, 0), (3, 19, 1, 0, 2.9)]))
    # from the start at r = 3 m: 2.8 m, 2.6 m, 2.4 m at 1.4 m/s, a second each once reached
    good.write_text(wpl([(0, 16, 0, 0, 0), (2, 178, 0, 1.4, -1), (3, 19, 1, 0, 2.8), (3, 19, 1, 0, 2.6),
                         (3, 19, 1, 0, 2.4)]))
    mp = MavProxy(gcs_port(vid), tmp_path)
    try:
        mp.expect(f"Detected vehicle {autopilot_sysid(vid)}:1")
        mp.send("module load wp")
        mp.send(f"wp load {bad}")
        ln = mp.expect("mission upload: mission item 1:")
        assert "trim force" in ln, ln
        mp.send(f"wp load {good}")
        mp.expect("mission: 3 legs held")
        mp.send("mode MISSION")
        mp.expect("DO_SET_MODE: ACCEPTED")
        mp.expect("mission complete", timeout=40)
        client = subprocess.run(
            [sys.executable, str(Path(__file__).with_name("mavsdk_client.py")), str(api_port(vid)),
             f"geofence:{round(lat * 1e7)},{round(lon * 1e7)},{disc[2]}", "download",
             f"upload:{round(home[0] * 1e7)},{round(home[1] * 1e7)},2.2,2.0,1.8", "start"],
            capture_output=True, text=True, timeout=120)
        steps = {s["step"]: s for s in map(json.loads, (ln for ln in client.stdout.splitlines() if ln.startswith("{")))}
        assert steps["connect"]["ok"], client.stdout + client.stderr
        assert steps["geofence"]["result"] == "SUCCESS", steps["geofence"]
        assert [(i[2], i[6], i[7]) for i in steps["geofence"]["back"]] == [(5004, round(lat * 1e7), round(lon * 1e7))]
        assert [i[2] for i in steps["download"]["items"]] == [16, 178, 19, 19, 19], steps["download"]
        assert [i[5] for i in steps["download"]["items"]] == pytest.approx([0, -1, 2.8, 2.6, 2.4])
        assert steps["upload"]["result"] == "SUCCESS", steps["upload"]
        assert steps["start"]["result"] == "SUCCESS", steps["start"]
        assert steps["start"]["progress"][-1] == [3, 3], steps["start"]
        mp.expect("mission complete", timeout=5)
    finally:
        text = mp.close()
    reached = [int(ln.rsplit("item ", 1)[1].split()[0]) for ln in text.splitlines() if "reached" in ln and "mission: item" in ln]
    assert reached == [2, 3, 4, 0, 1, 2], reached  # MAVProxy's mission, then MAVSDK's
    sitl.send_signal(15)  # both missions flown: both end on SIGTERM with their summaries
    rc, out, err = procs.finish(sitl)
    assert rc == 0, err
    s = last_json(out)
    assert s["fence_violation_m"] <= 1e-3 and s["fence_clearance_m"][0] > 0.3, s["fence_clearance_m"]
    ap.send_signal(15)
    rc, out, err = procs.finish(ap)
    assert rc == 0, err
    legs = last_json(out)["legs"]
    assert [(g["item"], g["rho"]) for g in legs] == [(2, 2.8), (3, 2.6), (4, 2.4), (0, 2.2), (1, 2.0), (2, 1.8)]
    assert all(g["reached_s"] is not None for g in legs) and legs[0]["xi"] == pytest.approx(0.5)
    assert legs[3]["xi"] == pytest.approx(1.4 / 2.4)  # MAVSDK's mission: the rate of the circle flown
