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


def _raw_message(conn, sysid, msgid: int, crc_extra: int, length: int, timeout=5.0) -> bytes:
    """A message pymavlink's dialect does not define, off the raw datagrams, checked from its
    definition (frame, CRC with its CRC_EXTRA): its payload, ``length`` bytes (MAVLink 2 trims
    trailing zeros)."""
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
            mid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            frame = data[i:i + 10 + n + 2]
            if mid == msgid and data[i + 5] == sysid and len(frame) == 12 + n:
                crc = mavcrc.x25crc(frame[1:10 + n])
                crc.accumulate(bytes([crc_extra]))
                assert struct.unpack("<H", frame[10 + n:12 + n])[0] == crc.crc
                return frame[10:10 + n] + bytes(length - n)
            i = data.find(b"\xfd", i + 1)
    pytest.fail(f"no message {msgid} came")


def _raw_protocol_version(conn, sysid, timeout=5.0):
    """PROTOCOL_VERSION (id 300, CRC_EXTRA 217): version, min and max."""
    return struct.unpack("<HHH", _raw_message(conn, sysid, 300, 217, 22, timeout)[:6])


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
        # COMPONENT_METADATA (397, CRC_EXTRA 182) and COMPONENT_INFORMATION (395, 0): the general
        # metadata file's URI and CRC32, the file itself over MAVLink FTP (tests/test_gcs_clients.py)
        for mid, extra, length, fmt in ((397, 182, 108, "<II100s"), (395, 0, 212, "<III100s100s")):
            gcs.mav.command_long_send(sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, mid, 0, 0, 0, 0, 0, 0)
            fields = struct.unpack(fmt, _raw_message(gcs, sysid, mid, extra, length))
            uri = fields[2 if mid == 397 else 3].rstrip(b"\0")
            assert uri == b"mftp://general.json" and fields[1] != 0, fields
    finally:
        gcs.close()


def test_the_ftp_server_serves_its_files_read_only():
    """autopilot/gcs_ftp.py in-process: OpenFileRO (the client's session kept), ReadFile,
    BurstReadFile to the end, EOF past it, ListDirectory, CalcFileCRC32, TerminateSession; a
    write, an unknown file and an unknown opcode NAKed with their errors."""
    import zlib

    from rhcflight.autopilot.gcs_ftp import ACK, NAK, FtpServer
    from rhcflight.common.link import mavlink as dialect

    body = bytes(range(256)) * 3  # 768 bytes: four packets of 239 and one of 51
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    server = FtpServer(mav, {"a.json": body, "b.json": b"{}"})
    seq = [0]

    def ftp(op, data=b"", session=0, offset=0, size=None):
        seq[0] += 1
        p = struct.pack("<HBBBBBBI", seq[0], session, op, len(data) if size is None else size, 0, 0, 0, offset) + data
        m = mav.file_transfer_protocol_encode(0, 1, 1, list(p + bytes(251 - len(p))))
        m._header = dialect.MAVLink_header(m.id, srcSystem=255, srcComponent=190)
        out = []
        for r in server.handle(m):
            raw = bytes(r.payload)
            h = struct.unpack_from("<HBBBBBBI", raw)
            assert h[0] == (seq[0] + 1 + len(out)) & 0xFFFF and h[4] == op  # seq + 1 (a burst counts on)
            out.append((h, raw[12:12 + h[3]]))
        return out

    ((h, d),) = ftp(4, b"/a.json", session=7)
    assert h[2] == ACK and h[1] == 7 and struct.unpack("<I", d) == (768,)
    ((h, d),) = ftp(5, session=7, offset=100, size=50)
    assert h[2] == ACK and d == body[100:150]
    burst = ftp(15, session=7, offset=0, size=239)
    assert b"".join(d for _, d in burst) == body and [h[5] for h, _ in burst] == [0, 0, 0, 1]
    assert ftp(5, session=7, offset=768)[0][1] == bytes([6])  # EOF
    assert ftp(5, session=9)[0][1] == bytes([4])  # no such session
    ((h, d),) = ftp(3, b"/")
    assert d == b"Fa.json\t768\x00Fb.json\t2\x00"
    assert ftp(3, b"/", offset=2)[0][1] == bytes([6])
    assert struct.unpack("<I", ftp(14, b"a.json")[0][1]) == (zlib.crc32(body),)
    assert ftp(1, session=7)[0][0][2] == ACK and ftp(1, session=7)[0][1] == bytes([4])
    ((h, d),) = ftp(4, b"nope")
    assert h[2] == NAK and d == bytes([10])  # FileNotFound
    assert ftp(7, b"a.json")[0][1] == bytes([9])  # WriteFile: FileProtected
    assert ftp(200)[0][1] == bytes([7])  # UnknownCommand


def test_the_gcs_lost_failsafe_acts_once_per_silence_and_only_when_set():
    """In-process: off by default, silent before any ground station, once per silence."""
    from rhcflight.autopilot.gcs_lost import GcsLostWatch

    w = GcsLostWatch()
    assert w.update(100.0, None, True, "disarm", 5.0) is None  # never heard: not lost
    assert w.update(100.0, 10.0, True, "continue", 5.0) is None  # the default: off
    assert w.update(100.0, 10.0, False, "disarm", 5.0) is None  # disarmed: nothing to do
    assert w.update(14.9, 10.0, True, "disarm", 5.0) is None  # within the timeout
    lost = w.update(15.5, 10.0, True, "hold", 5.0)
    assert lost.action == "hold" and "no ground station for 5.5 s: hold" in lost.text
    assert w.update(20.0, 10.0, True, "hold", 5.0) is None  # acted once for this silence
    assert w.update(30.0, 26.0, True, "disarm", 3.0).action == "disarm"  # heard again, silent again
    assert w.losses == 2
    # its change refused (busy): asked again RETRY_S later while silent, the same loss
    from rhcflight.autopilot.gcs_lost import RETRY_S

    w.refused(30.0)
    assert w.update(30.0 + 0.5 * RETRY_S, 26.0, True, "disarm", 3.0) is None
    again = w.update(30.0 + RETRY_S, 26.0, True, "disarm", 3.0)
    assert again.action == "disarm" and w.losses == 2
    assert w.update(31.0 + 2 * RETRY_S, 26.0, True, "disarm", 3.0) is None  # it took: once
    w.refused(40.0)
    assert w.update(40.5 + RETRY_S, 40.2, True, "disarm", 3.0) is None  # heard meanwhile: no loss
    assert w.update(44.0, 40.2, True, "disarm", 3.0).action == "disarm" and w.losses == 3  # a new one


def test_a_silent_ground_station_holds_then_disarms_the_vehicle(procs, new_instance):
    """FS_GCS_ACTION hold: the LQR's vehicle handed to the RHC on its circle; set to disarm by a
    PARAM_SET (which is heard: the loss ends), the next silence disarms it."""
    vid = new_instance()
    sysid = autopilot_sysid(vid)
    gcs = _client(gcs_port(vid))
    try:
        procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", str(vid), "--json",
                    "--no-zenoh", "--controller", "lqr", "--gcs-lost", "hold", "--gcs-lost-s", "1.5")
        procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "40", "--instance", str(vid))
        hb = _wait(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid)
        assert hb.custom_mode == 2 and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # LQR_CIRCLE, armed
        time.sleep(3.0)  # silent, but never heard: no failsafe yet
        hb = _wait(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid)
        assert hb.custom_mode == 2
        gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # a GCS, then silence
        t0 = time.monotonic()
        st = _wait(gcs, lambda m: m.get_type() == "STATUSTEXT" and "no ground station" in m.text)
        assert "hold" in st.text and 1.4 < time.monotonic() - t0 < 6.0, (st.text, time.monotonic() - t0)
        hb = _wait(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 1)  # RHC_CIRCLE
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        gcs.mav.param_set_send(sysid, 1, b"FS_GCS_ACTION", 2.0, M.MAV_PARAM_TYPE_INT32)
        pv = _wait(gcs, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "FS_GCS_ACTION")
        assert pv.param_value == 2.0
        st = _wait(gcs, lambda m: m.get_type() == "STATUSTEXT" and "no ground station" in m.text)
        assert "disarm" in st.text
        hb = _wait(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid
                   and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.custom_mode == 0  # IDLE
    finally:
        gcs.close()


def test_under_required_signing_a_strangers_unsigned_heartbeats_do_not_hold_off_the_failsafe(procs, tmp_path,
                                                                                             new_instance):
    """--gcs-signing-key: a stranger's unsigned heartbeats (every 0.2 s, by udpout to the
    autopilot's own GCS port) make it a client that gets the telemetry, but not a ground station
    heard: the signed GCS falls silent and the failsafe disarms as if the stranger were not there."""
    import os

    from rhcflight.common.link import gcs_local_port

    vid = new_instance()
    sysid = autopilot_sysid(vid)
    raw = os.urandom(32)
    key = tmp_path / "gcs.key"
    key.write_bytes(raw)
    gcs = _client(gcs_port(vid))
    gcs.setup_signing(raw, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
    stranger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_local_port(vid)}", source_system=200,
                                          source_component=190)
    try:
        procs.start("rhc-autopilot", "--scenario", "example1", "--realtime", "--instance", str(vid), "--no-zenoh",
                    "--gcs-signing-key", str(key), "--gcs-lost", "disarm", "--gcs-lost-s", "1.5")
        procs.start("rhc-sitl", "--scenario", "example1", "--realtime", "--duration", "30", "--instance", str(vid))
        hb = _wait(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == sysid)
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # signed: heard, then silence
        t0 = time.monotonic()
        st = None
        while st is None and time.monotonic() - t0 < 8.0:  # bounded: the failsafe is due at 1.5 s
            stranger.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
            if m is not None and "no ground station" in m.text:
                st = m
        assert st is not None, "the stranger's unsigned heartbeats held off the failsafe"
        assert "disarm" in st.text and time.monotonic() - t0 > 1.4, st.text
        # a client all the same: the telemetry reaches it
        assert stranger.recv_match(type="HEARTBEAT", blocking=True, timeout=3) is not None
    finally:
        gcs.close()
        stranger.close()
