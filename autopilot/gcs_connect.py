"""What QGroundControl and MAVSDK ask of a vehicle when they connect (issue 29, part): TIMESYNC,
PING, SYSTEM_TIME, MESSAGE_INTERVAL and PROTOCOL_VERSION. The boundary (it reads the clock);
:class:`~rhcflight.autopilot.gcs.GcsHandler` calls it.

- TIMESYNC with ``tc1 = 0`` is a request: answered with ``tc1`` our time (ns, monotonic) and
  ``ts1`` the request's, as PX4 does (``mavlink_timesync.cpp``); one with ``tc1 != 0`` is an answer
  to a request we never make, ignored.
- PING with ``target_system = 0`` is a request: answered with its ``time_usec`` and ``seq``,
  addressed to the sender.
- SYSTEM_TIME: the Unix time (us) and the time since the ground service started (ms).
- MESSAGE_INTERVAL (MAV_CMD_GET_MESSAGE_INTERVAL): a stream's period in us, -1 when it is off, 0
  for a message that is not a stream.
- PROTOCOL_VERSION (id 300): MAVLink 2 (version 200, min 100, max 200), no hashes. pymavlink's
  dialect here does not define it, so it is framed by hand from its definition (common.xml: three
  uint16 and two uint8[8]; CRC_EXTRA 217).
"""

from __future__ import annotations

import struct
import time

from rhcflight.common.link import mavlink

__all__ = ["timesync_reply", "ping_reply", "system_time_msg", "message_interval_msg", "ProtocolVersion",
           "PROTOCOL_VERSION_ID"]

PROTOCOL_VERSION_ID = 300
_PROTOCOL_VERSION_CRC_EXTRA = 217


def timesync_reply(mav, m):
    """The answer to a TIMESYNC request (``tc1 == 0``), or None."""
    if m.tc1 != 0:
        return None
    return mav.timesync_encode(time.monotonic_ns(), m.ts1)


def ping_reply(mav, m):
    """The answer to a PING request (``target_system == 0``), or None (a reply to someone's ping)."""
    if m.target_system != 0:
        return None
    return mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent())


def system_time_msg(mav, boot_s: float):
    """SYSTEM_TIME now: the Unix time (us) and the time since ``boot_s`` (monotonic s), ms."""
    boot_ms = int((time.monotonic() - boot_s) * 1000.0) & 0xFFFFFFFF
    return mav.system_time_encode(time.time_ns() // 1000, boot_ms)


def message_interval_msg(mav, message_id: int, periods: dict):
    """MESSAGE_INTERVAL of ``message_id`` from the streams' periods (s; None: off)."""
    if message_id not in periods:
        interval = 0  # not a stream of this vehicle
    else:
        period = periods[message_id]
        interval = -1 if period is None else int(round(period * 1e6))
    return mav.message_interval_encode(message_id, interval)


class ProtocolVersion(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (common.xml id 300), framed as the dialect's own messages are."""

    id = PROTOCOL_VERSION_ID
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]

    def __init__(self, version: int = 200, min_version: int = 100, max_version: int = 200):
        super().__init__(PROTOCOL_VERSION_ID, "PROTOCOL_VERSION")
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = self.library_version_hash = [0] * 8

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<HHH8B8B", self.version, self.min_version, self.max_version,
                              *self.spec_version_hash, *self.library_version_hash)
        return self._pack(mav, _PROTOCOL_VERSION_CRC_EXTRA, payload, force_mavlink1=force_mavlink1)
