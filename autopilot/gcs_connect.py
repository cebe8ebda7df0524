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
- PROTOCOL_VERSION (id 300): MAVLink 2 (version 200, min 100, max 200), no hashes.
- COMPONENT_METADATA (397) and the older COMPONENT_INFORMATION (395): the general metadata file's
  ``mftp://general.json`` and CRC32; it lists the parameter metadata, ``mftp://parameters.json``,
  generated from the one parameter table (:func:`~rhcflight.autopilot.params.param_metadata`);
  both read over MAVLink FTP (:mod:`rhcflight.autopilot.gcs_ftp`).

pymavlink's dialect here defines none of the last three, so they are framed by hand from their
definitions in common.xml (CRC_EXTRA 217, 182 and 0, from pymavlink's own generator on them).
"""

from __future__ import annotations

import json
import struct
import time
import zlib

from rhcflight.common.link import mavlink

__all__ = ["timesync_reply", "ping_reply", "system_time_msg", "message_interval_msg", "ProtocolVersion",
           "ComponentMetadata", "ComponentInformation", "metadata_files", "PROTOCOL_VERSION_ID",
           "COMPONENT_METADATA_ID", "COMPONENT_INFORMATION_ID", "GENERAL_FILE", "PARAMS_FILE"]

PROTOCOL_VERSION_ID = 300
COMPONENT_INFORMATION_ID = 395
COMPONENT_METADATA_ID = 397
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


class _HandFramed(mavlink.MAVLink_message):
    """A common.xml message pymavlink's dialect here lacks, framed as the dialect's own are: its
    id, its CRC_EXTRA (from its definition: pymavlink's generator, mavparse, on the XML) and its
    payload in wire order (``_wire_payload``)."""

    id = 0
    msgname = ""
    fieldnames: list = []
    crc_extra = 0

    def __init__(self):
        super().__init__(self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self._wire_payload(), force_mavlink1=force_mavlink1)


class ProtocolVersion(_HandFramed):
    """PROTOCOL_VERSION (id 300): MAVLink 2 (200, from 100 to 200), no hashes."""

    id, msgname, crc_extra = PROTOCOL_VERSION_ID, "PROTOCOL_VERSION", _PROTOCOL_VERSION_CRC_EXTRA
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]

    def __init__(self, version: int = 200, min_version: int = 100, max_version: int = 200):
        super().__init__()
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = self.library_version_hash = [0] * 8

    def _wire_payload(self) -> bytes:
        return struct.pack("<HHH8B8B", self.version, self.min_version, self.max_version,
                           *self.spec_version_hash, *self.library_version_hash)


class ComponentMetadata(_HandFramed):
    """COMPONENT_METADATA (id 397, CRC_EXTRA 182): the general metadata file's CRC32 and URI
    (``mftp://``: read by MAVLink FTP, :mod:`rhcflight.autopilot.gcs_ftp`)."""

    id, msgname, crc_extra = COMPONENT_METADATA_ID, "COMPONENT_METADATA", 182
    fieldnames = ["time_boot_ms", "file_crc", "uri"]

    def __init__(self, time_boot_ms: int, file_crc: int, uri: str):
        super().__init__()
        self.time_boot_ms, self.file_crc, self.uri = time_boot_ms & 0xFFFFFFFF, file_crc, uri

    def _wire_payload(self) -> bytes:
        return struct.pack("<II100s", self.time_boot_ms, self.file_crc, self.uri.encode()[:100])


class ComponentInformation(_HandFramed):
    """COMPONENT_INFORMATION (id 395, CRC_EXTRA 0; deprecated for COMPONENT_METADATA, which
    QGroundControl asks for first): the same general metadata file, no peripherals."""

    id, msgname, crc_extra = COMPONENT_INFORMATION_ID, "COMPONENT_INFORMATION", 0
    fieldnames = ["time_boot_ms", "general_metadata_file_crc", "peripherals_metadata_file_crc",
                  "general_metadata_uri", "peripherals_metadata_uri"]

    def __init__(self, time_boot_ms: int, file_crc: int, uri: str):
        super().__init__()
        self.time_boot_ms, self.general_metadata_file_crc, self.general_metadata_uri = (
            time_boot_ms & 0xFFFFFFFF, file_crc, uri)
        self.peripherals_metadata_file_crc, self.peripherals_metadata_uri = 0, ""

    def _wire_payload(self) -> bytes:
        return struct.pack("<III100s100s", self.time_boot_ms, self.general_metadata_file_crc,
                           self.peripherals_metadata_file_crc, self.general_metadata_uri.encode()[:100], b"")


#: The files served by MAVLink FTP: the general metadata (MAVLink's component-information schema,
#: version 1) and the parameter metadata it lists (QGroundControl's, from the parameter table).
GENERAL_FILE, PARAMS_FILE = "general.json", "parameters.json"
COMP_METADATA_TYPE_PARAMETER = 1


def metadata_files(param_metadata: dict, version: str) -> dict[str, bytes]:
    """``{GENERAL_FILE: ..., PARAMS_FILE: ...}``: the general metadata points at the parameter
    metadata by its ``mftp://`` URI and CRC32 (zlib's, as QGroundControl checks it)."""
    params = json.dumps(param_metadata, indent=1).encode()
    general = {
        "version": 1, "vendorName": "rhcflight", "modelName": "MVWT ducted-fan vehicle (planar, SITL)",
        "firmwareVersion": version, "hardwareVersion": "sitl",
        "metadataTypes": [{"type": COMP_METADATA_TYPE_PARAMETER, "uri": f"mftp://{PARAMS_FILE}",
                           "fileCrc": zlib.crc32(params), "uriFallback": "", "fileCrcFallback": 0}],
    }
    return {GENERAL_FILE: json.dumps(general, indent=1).encode(), PARAMS_FILE: params}
