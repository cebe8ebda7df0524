"""What QGroundControl and MAVSDK ask at connect (issue 29, part), asked with pymavlink on the GCS
port of a flying autopilot: each request ACCEPTED (or answered) and the message it asks for."""

import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.generator import mavcrc

from rhcflight.common.link import autopilot_sysid, gcs_port

from .test_gcs_clients import _client, _wait

M = mavutil.mavlink


def _ack(conn, command):
    return _wait(conn, lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)


def _raw_protocol_version(conn, sysid, timeout=5.0):
    """PROTOCOL_VERSION (id 300) off the raw datagrams: pymavlink's dialect does not define it, so
    it is checked here from its definition (frame, CRC with CRC_EXTRA 217, the fields)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            data, _ = conn.port.recvfrom(65535)
        except (BlockingIOError, OSError):
            time.sleep(0.01)
            continue
        i = data.find(b"\xfd")
        while i >= 0 and i + 10 <= len(data):
            n = data[i + 1]
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            frame = data[i:i + 10 + n + 2]
            if msgid == 300 and data[i + 5] == sysid and len(frame) == 12 + n:
                crc = mavcrc.x25crc(frame[1:10 + n])
                crc.accumulate(bytes([217]))
                assert struct.unpack("<H", frame[10 + n:12 + n])[0] == crc.crc
                payload = frame[10:10 + n] + bytes(22 - n)  # MAVLink 2 trims trailing zeros
                return struct.unpack("<HHH", payload[:6])
            i = data.find(b"\xfd", i + 1)
    pytest.fail("no PROTOCOL_VERSION came")


def test_the_connect_requests_are_answered(procs, new_instance):
    vid = new_instance()
    sysid = autopilot_sysid(vid)
    gcs = _client(gcs_port(vid))
    try:
        procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", str(vid), "--json",
                    "--no-zenoh")
        procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "30", "--instance", str(vid))
        _wait(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid)
        for mid, typ in ((M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION"),
                         (M.MAVLINK_MSG_ID_SYSTEM_TIME, "SYSTEM_TIME"),
                         (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, "EXTENDED_SYS_STATE"),
                         (M.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION")):
            gcs.mav.command_long_send(sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, mid, 0, 0, 0, 0, 0, 0)
            assert _ack(gcs, M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED, typ
            got = _wait(gcs, lambda m: m.get_type() == typ)
            if typ == "AUTOPILOT_VERSION":
                assert got.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            if typ == "SYSTEM_TIME":
                assert abs(got.time_unix_usec / 1e6 - time.time()) < 5.0 and got.time_boot_ms > 0
        # MESSAGE_INTERVAL: a stream's period, and 0 for a message that is not one
        gcs.mav.command_long_send(sysid, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_HEARTBEAT,
                                  0, 0, 0, 0, 0, 0)
        assert _ack(gcs, M.MAV_CMD_GET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
        mi = _wait(gcs, lambda m: m.get_type() == "MESSAGE_INTERVAL")
        assert (mi.message_id, mi.interval_us) == (M.MAVLINK_MSG_ID_HEARTBEAT, 1_000_000)
        gcs.mav.command_long_send(sysid, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_RAW_IMU,
                                  0, 0, 0, 0, 0, 0)
        mi = _wait(gcs, lambda m: m.get_type() == "MESSAGE_INTERVAL")
        assert (mi.message_id, mi.interval_us) == (M.MAVLINK_MSG_ID_RAW_IMU, 0)
        # TIMESYNC (a request: tc1 = 0) and PING (a request: target 0, 0) answered
        gcs.mav.timesync_send(0, 123456789)
        ts = _wait(gcs, lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789)
        assert ts.tc1 > 0
        gcs.mav.ping_send(987654, 42, 0, 0)
        p = _wait(gcs, lambda m: m.get_type() == "PING" and m.seq == 42)
        assert (p.time_usec, p.target_system, p.target_component) == (987654, 255, 190)
        # a disarm addressed to another component (a gimbal, 154) is not the autopilot's
        gcs.mav.command_long_send(sysid, 154, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        time.sleep(0.5)
        hb = _wait(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid)
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # PROTOCOL_VERSION, both ways of asking for it
        gcs.mav.command_long_send(sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 300, 0, 0, 0, 0, 0, 0)
        assert _raw_protocol_version(gcs, sysid) == (200, 100, 200)
        gcs.mav.command_long_send(sysid, 1, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 1, 0, 0, 0, 0, 0, 0)
        assert _raw_protocol_version(gcs, sysid) == (200, 100, 200)
    finally:
        gcs.close()
