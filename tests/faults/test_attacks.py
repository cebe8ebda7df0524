"""Attacks from a second socket on this machine's loopback, each refused with the flight unchanged.

Each lockstep flight under attack is compared with the same flight left alone: lockstep is
deterministic, so "unchanged" is bit-identical apart from the timing fields (``physical``).
"""

import errno
import math
import os
import signal
import socket
import subprocess
import threading
import time

import pytest

from rhcflight.common import link
from rhcflight.common.link import mavlink

from ..conftest import BIN, collect, finish_pair, last_json, physical, start_pair, wait_until

FLIGHT = ("--scenario", "example1", "--duration", "6")


def _pair(procs, i, *ap_extra, sitl_extra=()):
    return start_pair(procs, i, *FLIGHT, "--json", ap=("--no-zenoh", *ap_extra), sitl=sitl_extra)


def _attack_while_flying(i, packets, stop: threading.Event, period=0.002):
    """Send ``packets`` (bytes, cycled) to the autopilot's sim port from a socket of our own."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    try:
        while not stop.is_set():
            s.sendto(packets[sent % len(packets)], (link.HOST, link.sim_port(i)))
            sent += 1
            time.sleep(period)
    finally:
        s.close()
    return sent


def _run_attacked(procs, i, packets):
    stop = threading.Event()
    ap, sitl = _pair(procs, i)
    count = {}
    t = threading.Thread(target=lambda: count.setdefault("sent", _attack_while_flying(i, packets, stop)))
    t.start()
    try:
        plant, track = collect(procs, ap, sitl)
    finally:
        stop.set()
        t.join()
    return plant, track, count["sent"]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """The flight left alone (its own processes, its own instance)."""
    from ..conftest import Procs

    ps = Procs()
    try:
        ap, sitl = _pair(ps, 98)
        return collect(ps, ap, sitl)
    finally:
        ps.close()


def _mav(sysid=None):
    return mavlink.MAVLink(None, srcSystem=sysid or 1, srcComponent=link.SITL_COMPID)


def test_a_command_on_the_sim_port_is_not_obeyed(procs, clean, new_instance):
    i = new_instance()
    mav = _mav(link.autopilot_sysid(i))
    disarm = mav.command_long_encode(link.autopilot_sysid(i), 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                     0, 0, 0, 0, 0, 0, 0).pack(mav)
    plant, track, sent = _run_attacked(procs, i, [disarm])
    assert sent > 100
    assert physical(plant) == physical(clean[0]) and physical(track) == physical(clean[1])
    assert track["link"]["foreign"] >= sent // 2  # heard only as a stranger's, dropped unread


def test_forged_future_and_zero_time_usec_are_refused(procs, clean, new_instance):
    i = new_instance()
    mav = _mav(link.autopilot_sysid(i))
    X = [2.0, 0.5, 1.0, 0.0, 0.0, 0.0]
    forged = [link.odometry_msg(mav, 10**12, X).pack(mav), link.odometry_msg(mav, 0, X).pack(mav)]
    plant, track, sent = _run_attacked(procs, i, forged)
    assert physical(plant) == physical(clean[0]) and physical(track) == physical(clean[1])
    assert track["ticks"] == 300 and track["link"]["foreign"] >= sent // 2


def test_the_ports_cannot_be_shared(procs, new_instance):
    """No SO_REUSEADDR: a second process cannot bind a port in use, and a second autopilot or SITL
    of the same instance exits 2 naming the port."""
    i = new_instance()
    long = ("--scenario", "example1", "--duration", "600", "--instance", str(i))
    ap = procs.start("rhc-autopilot", *long, "--no-zenoh")
    ap.wait_for("autopilot up")
    sitl = procs.start("rhc-sitl", *long)
    sitl.wait_for("sitl up")
    for port in (link.sim_port(i), link.sitl_port(i)):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with pytest.raises(OSError) as exc:
            s.bind((link.HOST, port))
        s.close()
        assert exc.value.errno == errno.EADDRINUSE
    second = subprocess.run([str(BIN / "rhc-autopilot"), "--instance", str(i), "--no-zenoh"], capture_output=True,
                            text=True, timeout=60)
    assert second.returncode == 2  # the first port it meets taken: its ground link's own (the service starts first)
    assert f"UDP port {link.gcs_local_port(i)}" in second.stderr and f"instance {i}" in second.stderr
    assert "another rhc-autopilot of this instance is running" in second.stderr
    other = subprocess.run([str(BIN / "rhc-sitl"), "--instance", str(i)], capture_output=True, text=True, timeout=60)
    assert other.returncode == 2 and f"port {link.sitl_port(i)} (instance {i}) is in use" in other.stderr
    assert sitl.poll() is None and ap.poll() is None  # the flight goes on
    for p in (sitl, ap):
        p.send_signal(signal.SIGTERM)
        assert procs.finish(p)[0] == 0


def test_a_signed_peer_restarted_after_90_s_is_accepted():
    """MAVLink 2's timestamp rule: a sender's signing time never falls behind the clock, so a
    receiver that starts now (a restarted autopilot) accepts a stream that has run for 90 s,
    however many packets it sent (the first release advanced 10 us a packet and fell behind)."""
    key = os.urandom(32)
    rx = link.listen(0, sysid=1, compid=link.AUTOPILOT_COMPID)
    port = rx.sock.getsockname()[1]
    tx = link.connect(port, sysid=1, compid=link.SITL_COMPID)
    try:
        tx.setup_signing(key, link_id=1)
        tx.mav.signing.timestamp -= 90 * 100_000  # its clock as it was 90 s ago, 10 us units
        rx.setup_signing(key, link_id=0)
        stamps = []
        for k in range(50):
            buf = tx.pack(link.odometry_msg(tx.mav, 20_000 * k, [2.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
            stamps.append(int.from_bytes(buf[-12:-6], "little"))
            tx.send_bytes(buf)
        assert all(b > a for a, b in zip(stamps, stamps[1:]))  # strictly increasing
        assert stamps[0] >= link.signing_now() - 100_000  # not behind the clock (1 s of slack)
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < 50 and time.monotonic() < deadline:
            got += [m for m in rx.poll(0.1) if m.get_type() == "ODOMETRY"]
        assert len(got) == 50 and rx.counters.unsigned == 0
    finally:
        tx.close()
        rx.close()


def test_a_3_s_stall_counts_its_missed_deadlines(procs, new_instance):
    i = str(new_instance())
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", i, "--json", "--no-zenoh")
    ap.wait_for("autopilot up")
    # 14 s: the stall (2-5 s after real time starts) must end before the flight does, even when this
    # process is late to see the line. (CI counted 49 twice: a stop between reading a state and
    # flying it made 100 of the queued ones jumps; tests/test_autopilot_core.py has that case.)
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "14", "--instance", i, "--json")
    sitl.wait_for("real time starts", timeout=30)
    time.sleep(2.0)  # the condition: 2 s of flight, then a 3 s stall
    os.kill(ap.pid, signal.SIGSTOP)
    time.sleep(3.0)
    os.kill(ap.pid, signal.SIGCONT)
    plant, track = finish_pair(procs, ap, sitl)
    # 3 s at 50 Hz: ~150 (the suite's other worker's load adds a few of its own)
    assert 120 <= track["deadline_misses"] <= 190, track["deadline_misses"]
    assert len(plant["failsafes"]) == 1  # the SITL switched the fans off meanwhile, and on again


def test_killed_autopilot_leaves_a_readable_tlog_and_the_sitl_its_summary(procs, tmp_path, new_instance):
    i = str(new_instance())
    tlog = tmp_path / "ap.tlog"
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--instance", i, "--no-zenoh", "--tlog", str(tlog))
    ap.wait_for("autopilot up")
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--duration", "86400", "--instance", i, "--json",
                       "--link-timeout", "2")
    time.sleep(4.0)  # the condition: 4 s of flight in the log, then the kill
    ap.kill()
    rc, out, err = procs.finish(sitl, timeout=60)
    assert rc == 3 and "giving up" in err  # the survivor says so and prints its own summary
    assert last_json(out)["ticks"] > 100
    dump = subprocess.run([str(BIN / "mavlogdump.py"), "--types", "HIL_ACTUATOR_CONTROLS", str(tlog)],
                          capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0 and dump.stdout.count("HIL_ACTUATOR_CONTROLS") > 100  # up to ~its last second


def test_killed_sitl_ends_the_lockstep_autopilots_flight_with_its_summary(procs, new_instance):
    i = str(new_instance())
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--instance", i, "--no-zenoh", "--json",
                     "--link-timeout", "2")
    ap.wait_for("autopilot up")
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--duration", "86400", "--instance", i)
    time.sleep(3.0)  # the condition: 3 s of flight, then the kill
    sitl.kill()
    rc, out, err = procs.finish(ap, timeout=60)
    assert rc == 3 and "no state for 2 s: the SITL is gone" in err
    s = last_json(out)
    assert s["ticks"] > 100 and not math.isnan(s["cost"])


def test_every_packet_of_an_endpoint_has_the_next_sequence_number():
    """What MAVProxy's link loss and mavloss.py count from (the first release sent seq 0 always)."""
    rx = link.listen(0, sysid=9, compid=1)
    tx = link.connect(rx.sock.getsockname()[1], sysid=1, compid=link.SITL_COMPID)
    try:
        for k in range(300):
            tx.send(tx.mav.heartbeat_encode(0, 0, 0, 0, 0))
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < 300 and time.monotonic() < deadline:
            got += rx.poll(0.1)
        assert [m.get_seq() for m in got] == [k % 256 for k in range(300)]
    finally:
        tx.close()
        rx.close()


def _forged_telemetry() -> dict:
    """A well-formed telemetry sample (the autopilot's own), the vehicle drawn 9 m out: with a
    time no flight reaches, one such row in a recording is the attack succeeding."""
    from rhcflight.autopilot.config import FlightConfig
    from rhcflight.common.scenario import ScenarioSpec, example1
    from rhcflight.autopilot.tick import ControllerTick
    from rhcflight.common.vehicle import polar_to_cartesian

    tk = ControllerTick(FlightConfig.of(ScenarioSpec(example1())), clock=lambda: 0.0)
    ans = tk.receive([(0, polar_to_cartesian([9.0, 0.0, 0.0, 0.0, 0.0, 0.0]))]).answer
    return tk.sample(ans)


def _zenoh_attack(vid: int, stop: threading.Event, seen: dict, config_file=None, command="disarm"):
    """From a session of our own on the vehicle's Zenoh port (the one port a stranger can find):
    forge its telemetry, and send it ``command``, until ``stop``."""
    from rhcflight.autopilot.bus import default_endpoint, keys
    from rhcflight.autopilot.telemetry import decode, encode
    from rhcflight.ground.station import CommandRejected, GroundStation, NoReply

    forged = _forged_telemetry()

    gs = GroundStation([default_endpoint(vid)], config_file=config_file)
    try:
        def on_sample(_v, payload):  # the vehicle's own samples (a session also hears its own puts)
            if decode(payload)["t_s"] < 1000.0:
                seen["telemetry"] += 1

        sub = gs.subscribe(str(vid), on_sample)
        k = 0
        while not stop.is_set():
            gs.session.put(keys(str(vid)).telemetry, encode({**forged, "t_s": 1000.0 + k}))
            k += 1
            seen["forged"] = k
            if k % 50 == 0:
                try:
                    gs.command(str(vid), command, b"", timeout=0.2)
                    seen["obeyed"] += 1
                except (NoReply, CommandRejected):
                    seen["refused"] += 1
            time.sleep(0.005)
        sub.undeclare()
    finally:
        gs.close()


def _gcs_attack(vid: int, stop: threading.Event, seen: dict):
    """A stranger that binds the vehicle's GCS port (free until a GCS takes it) and sends unsigned
    arm and disarm commands, counting the COMMAND_ACKs it gets back."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((link.HOST, link.gcs_port(vid)))
    s.settimeout(0.05)
    peer = None
    try:
        while not stop.is_set():
            try:
                data, addr = s.recvfrom(65535)
                peer = peer or addr
                for m in mav.parse_buffer(data) or []:
                    if m.get_type() == "COMMAND_ACK" and m.result == mavlink.MAV_RESULT_ACCEPTED:
                        seen["acked"] += 1
            except socket.timeout:
                pass
            if peer is not None:
                sysid = link.autopilot_sysid(vid)
                for arm in (1.0,):  # arm: harmless to a flying vehicle, and shows who is obeyed
                    s.sendto(mav.command_long_encode(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, arm,
                                                     0, 0, 0, 0, 0, 0).pack(mav), peer)
                    seen["sent"] += 1
            time.sleep(0.05)
    finally:
        s.close()


@pytest.mark.parametrize("secure", [False, True], ids=["open", "secure"])
def test_forged_telemetry_and_unauthenticated_commands_under_the_demo(tmp_path, new_instance, secure):
    """A stranger's Zenoh session on the vehicle's port, while ``rhc-ground demo`` flies. Open (the
    default): it can read and command (Zenoh without access control: docs/reliability.md), but
    its forged telemetry never reaches the recorder, which listens nowhere and hears no gossip.
    ``--secure``: it is not let in at all, with no password or with the repository's sample one."""
    vid = new_instance()
    stop = threading.Event()
    seen = {"telemetry": 0, "forged": 0, "obeyed": 0, "refused": 0}
    sample_creds = os.path.join(os.path.dirname(__file__), "..", "..", "config", "zenoh", "operator.json5")
    attackers = []
    cmd = [str(BIN / "rhc-ground"), "demo", "--out", str(tmp_path / "f.rrd"), "--instance", str(vid), "--duration",
           "30", "--second-circle-at", "15", "--json", *(["--secure"] if secure else [])]
    demo = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        from rhcflight.autopilot.bus import ZENOH_PORT_BASE

        deadline = time.monotonic() + 60
        while True:  # the vehicle's Zenoh port is up (what a stranger would wait for, too)
            try:
                socket.create_connection((link.HOST, ZENOH_PORT_BASE + vid), timeout=0.5).close()
                break
            except OSError:
                assert time.monotonic() < deadline and demo.poll() is None, "the demo's vehicle never came up"
                time.sleep(0.1)
        configs = [None, sample_creds] if secure else [None]
        seens = [dict(seen) for _ in configs]
        # open: "arm" (the vehicle is armed: harmless, and it shows anyone is obeyed); secure: "disarm"
        command = "disarm" if secure else "arm"
        attackers = [threading.Thread(target=_zenoh_attack, args=(vid, stop, sn, cfg, command))
                     for sn, cfg in zip(seens, configs)]
        gcs_seen = {"sent": 0, "acked": 0}
        attackers.append(threading.Thread(target=_gcs_attack, args=(vid, stop, gcs_seen)))
        for t in attackers:
            t.start()
        out, err = demo.communicate(timeout=300)
    finally:
        stop.set()
        for t in attackers:
            t.join(timeout=30)
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    s = last_json(out)
    from rhcflight.ground.playback import entity_rows, trace_from_recording

    assert all(sn["forged"] > 200 for sn in seens), seens  # the attack ran through the flight
    rows = entity_rows(tmp_path / "f.rrd")
    assert rows[f"/data/{vid}/X"] == s["ticks"] == 1500  # one row per tick flown, not one more
    assert max(trace_from_recording(tmp_path / "f.rrd").t) < 30.0  # no forged row (t >= 1000 s)
    assert demo.returncode == 0, err
    assert gcs_seen["sent"] > 10  # the stranger on the GCS port ran through the flight
    if secure:
        assert s["zenoh"] == "secure" and s["commands"] == {"accepted": 1, "rejected": 1}  # the demo's own
        for sn in seens:
            assert sn["telemetry"] == 0 and sn["obeyed"] == 0 and sn["refused"] > 0
        # the GCS port signed too: the stranger's unsigned commands refused, never acknowledged
        assert gcs_seen["acked"] == 0 and s["gcs_link"]["unsigned"] >= gcs_seen["sent"] // 2
        assert "signing key" in err and "ground-station ports" in err  # the passphrase told to the operator
    else:
        assert seens[0]["telemetry"] > 0  # open Zenoh: anyone on this machine reads ...
        assert seens[0]["obeyed"] > 0  # ... and commands (use --secure or config/zenoh/)
        assert gcs_seen["acked"] > 0  # ... as does whoever binds the GCS port first
        assert s["commands"]["accepted"] >= 1 + seens[0]["obeyed"]  # (a late reply counts at the vehicle only)


def _tlog_packets(path, msg_id: int) -> list[bytes]:
    """The raw MAVLink 2 packets of one message id in a .tlog (8-byte timestamp, then the packet)."""
    data = open(path, "rb").read()
    out, k = [], 0
    while k + 8 + 12 <= len(data):
        p = data[k + 8:]
        if p[0] != 253:
            break
        n = 12 + p[1] + (13 if p[2] & 1 else 0)
        if (p[7] | p[8] << 8 | p[9] << 16) == msg_id:
            out.append(bytes(p[:n]))
        k += 8 + n
    return out


def test_a_replayed_signed_log_is_refused(procs, tmp_path, new_instance):
    """The sim link's signed .tlog is its owner's only (0600); replayed into a new autopilot with
    the same key more than SIGNING_WINDOW_S later, from the SITL's own port, every state is refused
    (its timestamps are outside the window of the receiver's clock): not one tick flown."""
    i = new_instance()
    key = tmp_path / "k"
    key.write_text(os.urandom(32).hex())
    tlog = tmp_path / "sim.tlog"
    ap = procs.start("rhc-autopilot", *FLIGHT, "--instance", str(i), "--json", "--no-zenoh", "--signing-key", str(key),
                     "--tlog", str(tlog))
    ap.wait_for("autopilot up")
    sitl = procs.start("rhc-sitl", *FLIGHT, "--instance", str(i), "--json", "--signing-key", str(key))
    collect(procs, ap, sitl)
    assert os.stat(tlog).st_mode & 0o777 == 0o600
    states = _tlog_packets(tlog, mavlink.MAVLINK_MSG_ID_ODOMETRY)
    assert len(states) >= 300 and all(p[2] & 1 for p in states)  # every state signed
    ended = time.monotonic()
    j = new_instance()
    ap2 = procs.start("rhc-autopilot", "--scenario", "example1", "--instance", str(j), "--json", "--no-zenoh",
                      "--signing-key", str(key))
    ap2.wait_for("autopilot up")
    time.sleep(max(0.0, link.SIGNING_WINDOW_S + 0.5 - (time.monotonic() - ended)))
    # the SITL's port: the one the autopilot hears (no SITL runs); a signing endpoint of our own
    fresh = link.connect(link.sim_port(j), sysid=link.autopilot_sysid(i), compid=link.SITL_COMPID,
                         local_port=link.sitl_port(j))
    fresh.setup_signing(bytes.fromhex(key.read_text()), link_id=1)
    try:
        for p in states:
            fresh.send_bytes(p)
            time.sleep(0.001)  # the replay's pace (a log replayed, not a flood)
        # then one state signed now: answered (the key is right), and it comes after every replayed one
        fresh.send(link.odometry_msg(fresh.mav, 0, [2.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
        answers = wait_until(lambda: [m for m in fresh.poll(0.05) if m.get_type() == "HIL_ACTUATOR_CONTROLS"], 10,
                             "the answer to the fresh state")
    finally:
        fresh.close()
    assert answers[0].time_usec == 0
    ap2.send_signal(signal.SIGTERM)
    rc, out, err = procs.finish(ap2)
    assert rc == 0, err
    summary = last_json(out)
    assert summary["ticks"] == 1  # the fresh state only: not one replayed state flown ...
    # ... each refused as a stale signature
    assert summary["link"]["unsigned"] == summary["link"]["stale_signature"] == len(states), summary["link"]


def test_a_process_that_takes_the_autopilots_port_is_reported_within_a_second(procs, new_instance):
    """The moment after a SIGKILL, before the autopilot is restarted, another process binds its
    sim port and answers the SITL (unsigned: it could fly the vehicle). The SITL says so within a
    second of the first answer; the real autopilot, restarted, finds the port taken and exits 2
    saying so."""
    i = new_instance()
    common = ("--scenario", "example1", "--realtime", "--instance", str(i))
    ap = procs.start("rhc-autopilot", *common, "--no-zenoh")
    ap.wait_for("autopilot up")
    sitl = procs.start("rhc-sitl", *common, "--duration", "30", "--json")
    sitl.wait_for("real time starts", timeout=30)
    time.sleep(1.0)  # the condition: a second of genuine flight, then the kill
    ap.kill()
    squat = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    squat.bind((link.HOST, link.sim_port(i)))  # in the window the SIGKILL left
    squat.settimeout(0.1)
    mav = mavlink.MAVLink(None, srcSystem=link.autopilot_sysid(i), srcComponent=link.AUTOPILOT_COMPID)
    mav.seq = 0  # a new process's own count, as pymavlink's and ours start
    first = None
    try:
        end = time.monotonic() + 8.0
        while time.monotonic() < end:
            try:
                data, addr = squat.recvfrom(65535)
            except socket.timeout:
                continue
            msgs = [m for m in (mav.parse_buffer(data) or []) if m.get_type() == "ODOMETRY"]
            for m in msgs:
                squat.sendto(mav.hil_actuator_controls_encode(m.time_usec, [0.4, 0.4] + [0.0] * 14,
                                                              mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0).pack(mav), addr)
                mav.seq = (mav.seq + 1) % 256
                first = first or time.monotonic()
            if first is not None and any("from a new process" in line or "another process" in line
                                         for line in sitl.stderr_text.splitlines()):
                break
        said = time.monotonic()
        assert first is not None and said - first <= 1.0, sitl.stderr_text[-1500:]
        restarted = subprocess.run([str(BIN / "rhc-autopilot"), *common, "--no-zenoh"], capture_output=True,
                                   text=True, timeout=60)
        assert restarted.returncode == 2 and f"UDP port {link.sim_port(i)}" in restarted.stderr
    finally:
        squat.close()
    sitl.send_signal(signal.SIGTERM)
    rc, out, err = procs.finish(sitl)
    assert last_json(out)["peer_changes"] >= 1
