"""MAVLink 2 signing on the sim link (and for GCS commands): forged, unsigned, replayed packets."""

import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from rhcflight.common import link  # noqa: E402

from ..conftest import finish_pair, physical  # noqa: E402


def _key(tmp_path, name="key", raw=None):
    f = tmp_path / name
    f.write_bytes(raw if raw is not None else os.urandom(32))
    return str(f)


def test_signed_lockstep_flight_is_the_unsigned_flight(procs, tmp_path, new_instance):
    vid_a = str(new_instance())
    vid_b = str(new_instance())
    key = _key(tmp_path)
    plain = finish_pair(procs, procs.start("rhc-autopilot", "--instance", vid_a, "--json", "--no-zenoh"),
                        procs.start("rhc-sitl", "--instance", vid_a, "--duration", "10", "--json"))
    signed = finish_pair(procs, procs.start("rhc-autopilot", "--instance", vid_b, "--json", "--no-zenoh",
                                            "--signing-key", key),
                         procs.start("rhc-sitl", "--instance", vid_b, "--duration", "10", "--json",
                                     "--signing-key", key))
    assert physical(signed[0]) == physical(plain[0]) and physical(signed[1]) == physical(plain[1])
    assert signed[0]["link"]["unsigned"] == 0 and signed[1]["link"]["unsigned"] == 0


def test_unsigned_and_forged_packets_change_nothing(procs, tmp_path, new_instance):
    key = _key(tmp_path)
    i = new_instance()
    ap = procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", str(i), "--json",
                     "--no-zenoh", "--signing-key", key)
    sitl = procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "12", "--instance", str(i),
                       "--json", "--signing-key", key)
    sitl.wait_for("real time starts", timeout=30)  # flying (the autopilot's start-up is not a fixed time)
    time.sleep(1.0)  # the condition: a second of genuine flight before the forgeries
    X = [2.0, 0.0, 1.0, 0.0, 0.0, 0.0]  # a plausible state far from the vehicle's
    plain = link.connect(link.sim_port(i), sysid=i + 1, compid=link.SITL_COMPID)
    forger = link.connect(link.sim_port(i), sysid=i + 1, compid=link.SITL_COMPID)
    forger.setup_signing(os.urandom(32), link_id=1)  # the SITL's link id, the wrong key
    forger.mav.signing.timestamp += 10**12  # far in the future: must not poison the real stream
    try:
        for k in range(200):
            plain.send(link.odometry_msg(plain.mav, 4_000_000 + k, X))
            forger.send(link.odometry_msg(forger.mav, 4_000_000 + k, X))
            time.sleep(0.005)
    finally:
        plain.close()
        forger.close()
    plant, track = finish_pair(procs, ap, sitl)
    # the sim port hears only the SITL it pinned: both streams are dropped unread, as foreign
    assert track["link"]["foreign"] + track["link"]["unsigned"] >= 400
    assert plant["failsafes"] == [] and plant["ticks"] == 600  # genuine traffic went on being accepted
    assert plant["radius_violation_m"] == 0.0 and track["final_error"] < 0.3


def test_gcs_commands_must_be_signed_when_required(procs, tmp_path, new_instance):
    vid = str(new_instance())
    raw = os.urandom(32)
    key = _key(tmp_path, raw=raw.hex().encode())  # the hex form of a key works too
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{link.gcs_port(int(vid))}", source_system=255, source_component=190)
    try:
        procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", vid, "--no-zenoh",
                    "--signing-key", key, "--gcs-require-signing", "--start-disarmed")
        procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "20", "--instance", vid,
                    "--signing-key", key)
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10) is not None
        gcs.mav.command_long_send(link.autopilot_sysid(int(vid)), 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=3) is None  # unsigned: ignored
        gcs.setup_signing(raw, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
        gcs.mav.command_long_send(link.autopilot_sysid(int(vid)), 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()
