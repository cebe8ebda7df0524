"""The MAVLink contract between ``rhc-sitl``, ``rhc-autopilot`` and a ground station: one source of
truth for the ports and ids of every instance, the message mapping with its unit and frame
conversions, and every encoder of a message the stack sends (the transport is
:mod:`rhcflight.common.transport`).

Frames: the paper's ``(x, y, theta)`` is MAVLink ``LOCAL_NED`` ``(x, y, yaw)`` with ``z = 0``
(the floor is the N-E plane; yaw about the down axis). Velocities travel in the same local frame
(``child_frame_id = MAV_FRAME_LOCAL_NED``), so no rotation happens on the link.

Ports follow PX4's instance offsets: simulator link ``4560 + i`` (the autopilot listens, the
SITL connects from its own fixed port ``4660 + i``, so that a restarted SITL is the same peer) and
ground station ``14550 + i`` and PX4's API port ``14540 + i`` (the autopilot sends to both; a
GCS and an API client at once; instances 10-99 use ``14650 + i`` for the API). docs/mavlink.md
lists every message.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 framing; must be set before pymavlink loads

import numpy as np  # noqa: E402
# The development dialect: common plus the standard-modes messages (AVAILABLE_MODES, CURRENT_MODE)
# that a GCS lists a vehicle's modes from; every common message is the same there.
from pymavlink.dialects.v20 import development as mavlink  # noqa: E402

from .defaults import DEFAULT_HOME  # noqa: E402
from .timebase import usec  # noqa: E402  (the time_usec rule, pure, shared with the autopilot's tick)

__all__ = [
    "mavlink", "usec", "check_instance", "sim_port", "sitl_port", "gcs_port", "api_port", "autopilot_sysid",
    "SITL_COMPID", "AUTOPILOT_COMPID", "HOST", "ODOMETRY", "ACTUATOR_CONTROLS", "odometry_msg", "odometry_fields",
    "state_from_odometry", "actuator_msg", "actuator_fields", "forces_from_actuator", "heartbeat_msg",
    "sitl_heartbeat_msg", "sys_status_msg", "extended_sys_state_msg", "home_position_msg", "gps_global_origin_msg",
    "global_position_msg", "autopilot_version_msg", "local_to_global", "MAV_TYPE", "MAV_AUTOPILOT", "CALTECH_HOME",
    "DEFAULT_HOME", "position_msgs", "statustext_msg", "statustext_msgs", "available_modes_msg", "current_mode_msg", "command_ack_msg",
    "param_value_msg", "read_signing_key", "api_tlog_path", "gcs_local_port", "api_local_port",
]


HOST = "127.0.0.1"
SIM_PORT_BASE = 4560
SITL_PORT_BASE = 4660
GCS_PORT_BASE = 14550
API_PORT_BASE = 14540
API_HIGH_BASE = 14650  # the API ports of instances 10-99 (api_port)
GCS_LOCAL_BASE = 18570  # the autopilot's end of the GCS link (gcs_local_port)
API_LOCAL_BASE = 18670  # the autopilot's end of the API link (api_local_port)
AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
SITL_COMPID = mavlink.MAV_COMP_ID_USER1
#: HIL_ACTUATOR_CONTROLS.flags bit: the simulator advances only when these controls arrive.
LOCKSTEP_FLAG = 1
#: HIL_ACTUATOR_CONTROLS.controls index of each fan (normalized force, F / f_max).
FAN_STARBOARD, FAN_PORT = 0, 1
#: Plausibility bounds: a state or command beyond them is a fault, dropped and counted. (The
#: floor is 3 m across; controls are normalized to [0, 1], MAVLink allows [-1, 1].)
MAX_POSITION_M = 100.0
MAX_SPEED_M_S = 100.0
MAX_YAW_RATE = 100.0
MAX_CONTROL = 1.0


def check_instance(i: int) -> int:
    """The vehicle instance, checked: ports and system id are offset by it."""
    if isinstance(i, bool) or not isinstance(i, int) or not (0 <= i <= 99):
        raise ValueError(f"instance={i!r} must be a whole number in [0, 99]")
    return i


def sim_port(i: int = 0) -> int:
    return SIM_PORT_BASE + check_instance(i)


def sitl_port(i: int = 0) -> int:
    """The SITL's own port (it sends its states from here): fixed, so a restarted SITL is the peer
    the autopilot pinned."""
    return SITL_PORT_BASE + check_instance(i)


def api_port(i: int = 0) -> int:
    """PX4's API port (MAVSDK, MAVROS) of an instance: served as the GCS port is.

    PX4's ``14540 + i`` for the first ten instances; from instance 10 on that would be another
    instance's GCS port (``14550 + i - 10``: a client there hears two vehicles), so instances 10-99
    take ``14650 + i`` (14660-14749), past every GCS port (14550-14649)."""
    i = check_instance(i)
    return API_PORT_BASE + i if i < 10 else API_HIGH_BASE + i


def gcs_port(i: int = 0) -> int:
    return GCS_PORT_BASE + check_instance(i)


def gcs_local_port(i: int = 0) -> int:
    """The autopilot's own end of the GCS link (PX4's 18570 + i): fixed, so a second client can
    reach it (``mavproxy.py --master=udpout:127.0.0.1:18570``)."""
    return GCS_LOCAL_BASE + check_instance(i)


def api_local_port(i: int = 0) -> int:
    """The autopilot's own end of the API link (18670 + i, past every GCS one)."""
    return API_LOCAL_BASE + check_instance(i)


def autopilot_sysid(i: int = 0) -> int:
    return check_instance(i) + 1



# ---------------------------------------------------------------------------- message mapping
#: The state's and the controls' message classes (:func:`odometry_fields`, :func:`actuator_fields`
#: give their fields; :meth:`Endpoint.send_fields` sends them).
ODOMETRY = mavlink.MAVLink_odometry_message
ACTUATOR_CONTROLS = mavlink.MAVLink_hil_actuator_controls_message
_NAN21 = (math.nan,) + (0.0,) * 20  # covariance unknown (MAVLink: first element NaN)


def odometry_fields(time_usec: int, X) -> tuple:
    """ODOMETRY's fields (in ``odometry_encode``'s order) for the Cartesian state ``X = (x, y,
    theta, xdot, ydot, thetadot)``.

    Conversion at the boundary: theta becomes a yaw-only quaternion ``(cos(theta/2), 0, 0,
    sin(theta/2))`` (w, x, y, z); positions and velocities go as float32 in LOCAL_NED.
    """
    x, y, th, xd, yd, thd = X.tolist() if isinstance(X, np.ndarray) else (float(v) for v in X)
    q = (math.cos(0.5 * th), 0.0, 0.0, math.sin(0.5 * th))
    return (time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED,
            x, y, 0.0, q, xd, yd, 0.0, 0.0, 0.0, thd, _NAN21, _NAN21, 0, mavlink.MAV_ESTIMATOR_TYPE_NAIVE, 100)


def odometry_msg(mav: "mavlink.MAVLink", time_usec: int, X) -> "mavlink.MAVLink_odometry_message":
    """ODOMETRY for the Cartesian state ``X`` (:func:`odometry_fields`)."""
    return mav.odometry_encode(*odometry_fields(time_usec, X))


def state_from_odometry(msg) -> np.ndarray:
    """The Cartesian state carried by an ODOMETRY message (theta in (-pi, pi] from the quaternion).

    Raises ValueError when a field is not finite or the quaternion is not yaw-only and unit.
    """
    w, qx, qy, qz = msg.q
    vals = (msg.x, msg.y, msg.vx, msg.vy, msg.yawspeed, w, qz)
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("ODOMETRY has a non-finite field")
    if abs(qx) > 1e-3 or abs(qy) > 1e-3 or abs(w * w + qz * qz - 1.0) > 1e-3:
        raise ValueError(f"ODOMETRY quaternion {tuple(msg.q)} is not a unit yaw-only rotation")
    if max(abs(msg.x), abs(msg.y)) > MAX_POSITION_M or max(abs(msg.vx), abs(msg.vy)) > MAX_SPEED_M_S \
            or abs(msg.yawspeed) > MAX_YAW_RATE:
        raise ValueError(f"ODOMETRY state out of range (|x|, |y| <= {MAX_POSITION_M} m, speed <= "
                         f"{MAX_SPEED_M_S} m/s, |yaw rate| <= {MAX_YAW_RATE} rad/s)")
    th = 2.0 * math.atan2(qz, w)
    return np.array([msg.x, msg.y, math.atan2(math.sin(th), math.cos(th)), msg.vx, msg.vy, msg.yawspeed])


def actuator_fields(time_usec: int, forces, f_max: float, armed: bool, lockstep: bool) -> tuple:
    """HIL_ACTUATOR_CONTROLS's fields (in ``hil_actuator_controls_encode``'s order) echoing
    ``time_usec``: ``controls[0] = Fs/Fmax``, ``controls[1] = Fp/Fmax``."""
    controls = [0.0] * 16
    controls[FAN_STARBOARD] = float(forces[0]) / f_max  # N -> normalized thrust in [0, 1]
    controls[FAN_PORT] = float(forces[1]) / f_max
    mode = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return time_usec, controls, mode, LOCKSTEP_FLAG if lockstep else 0


def actuator_msg(mav, time_usec: int, forces, f_max: float, armed: bool, lockstep: bool):
    """HIL_ACTUATOR_CONTROLS echoing ``time_usec`` (:func:`actuator_fields`)."""
    return mav.hil_actuator_controls_encode(*actuator_fields(time_usec, forces, f_max, armed, lockstep))


def forces_from_actuator(msg, f_max: float) -> tuple[np.ndarray, bool]:
    """``(forces in N, armed)`` from HIL_ACTUATOR_CONTROLS. Raises ValueError on non-finite controls."""
    c = msg.controls
    fs, fp = c[FAN_STARBOARD], c[FAN_PORT]
    if not (math.isfinite(fs) and math.isfinite(fp)):
        raise ValueError(f"HIL_ACTUATOR_CONTROLS has non-finite fan controls ({fs}, {fp})")
    if max(abs(fs), abs(fp)) > MAX_CONTROL:
        raise ValueError(f"HIL_ACTUATOR_CONTROLS fan controls ({fs}, {fp}) outside [-{MAX_CONTROL}, {MAX_CONTROL}]")
    armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    return np.array([fs * f_max, fp * f_max]), armed  # normalized -> N


#: The vehicle type and autopilot in HEARTBEAT: no MAV_TYPE describes a planar ducted-fan vehicle
#: on a floor, and GROUND_ROVER made GCSs offer ArduRover's modes; GENERIC + GENERIC makes them
#: take this autopilot's own custom modes (docs/mavlink.md).
MAV_TYPE = mavlink.MAV_TYPE_GENERIC
MAV_AUTOPILOT = mavlink.MAV_AUTOPILOT_GENERIC
#: The MVWT lab at Caltech (Pasadena, CA): the default home, WGS-84 degrees and m above MSL.
CALTECH_HOME = DEFAULT_HOME  # the floor's origin by default (defaults.py)
_EARTH_R = 6378137.0  # WGS-84 equatorial radius, m: the floor is 3 m across, so a flat earth will do


def heartbeat_msg(mav, armed: bool, custom_mode: int = 0):
    """HEARTBEAT: :data:`MAV_TYPE`, :data:`MAV_AUTOPILOT`, the custom mode (gcs.MODES), armed flag."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    if armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    state = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
    return mav.heartbeat_encode(MAV_TYPE, MAV_AUTOPILOT, base, custom_mode, state)


def sys_status_msg(mav, camera_ok: bool = True, fences: bool = False, fence_breached: bool = False):
    """SYS_STATUS: the fans (motor outputs) and the camera (vision position) present and enabled;
    the camera healthy while states arrive; the geofence (docs/fences.md) present and enabled when
    the flight has keep-outs or an inclusion circle, and healthy unless the vehicle is inside one
    (healthy with no fence too: MAVProxy says "fence breach" when the bit is clear). No battery
    (UINT16_MAX voltage, -1 current and remaining: "not sent"), no GPS."""
    fence = mavlink.MAV_SYS_STATUS_GEOFENCE
    present = (mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
               | (fence if fences else 0))
    health = (mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
              | (mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION if camera_ok else 0)
              | (0 if fence_breached else fence))
    return mav.sys_status_encode(present, present, health, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0)


def extended_sys_state_msg(mav, armed: bool):
    """EXTENDED_SYS_STATE: not a VTOL; on the ground disarmed, 'in air' (flying its circle) armed."""
    landed = mavlink.MAV_LANDED_STATE_IN_AIR if armed else mavlink.MAV_LANDED_STATE_ON_GROUND
    return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)


def local_to_global(home, x: float, y: float) -> tuple[float, float]:
    """(lat, lon) in degrees of the LOCAL_NED point (x north, y east) from ``home`` (flat earth)."""
    lat0, lon0 = home[0], home[1]
    return (lat0 + math.degrees(x / _EARTH_R), lon0 + math.degrees(y / (_EARTH_R * math.cos(math.radians(lat0)))))


def home_position_msg(mav, home):
    """HOME_POSITION: ``home`` (the floor's origin) in WGS-84 and as local (0, 0, 0)."""
    lat, lon, alt = home
    return mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)),
                                    0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)


def gps_global_origin_msg(mav, home):
    """GPS_GLOBAL_ORIGIN: the local frame's origin, the same point as home."""
    lat, lon, alt = home
    return mav.gps_global_origin_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)))


def global_position_msg(mav, time_usec: int, X, home):
    """GLOBAL_POSITION_INT of the Cartesian state: lat/lon from the local frame (1e-7 deg), the
    floor's altitude (mm), velocities in cm/s (north, east, down), heading in centidegrees."""
    x, y, th, xd, yd, _ = (float(v) for v in X)
    lat, lon = local_to_global(home, x, y)
    hdg = int(round(math.degrees(th) % 360.0 * 100.0)) % 36000
    return mav.global_position_int_encode(int(time_usec / 1000) & 0xFFFFFFFF, int(round(lat * 1e7)),
                                          int(round(lon * 1e7)), int(round(home[2] * 1e3)), 0,
                                          int(round(xd * 100)), int(round(yd * 100)), 0, hdg)


def autopilot_version_msg(mav, sysid: int, param_bytewise: bool = False):
    """AUTOPILOT_VERSION: MAVLink 2, the parameter encoding of the port (C cast, or bytewise with
    ``param_bytewise``), COMMAND_INT, the mission protocol with MISSION_ITEM_INT for missions and
    fences, MAVLink FTP (read only: the component metadata); what it really does: no rally points,
    no offboard setpoints. MAVSDK refuses a mission transfer without MISSION_INT."""
    encoding = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if param_bytewise
                else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | encoding | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
            | mavlink.MAV_PROTOCOL_CAPABILITY_FTP)
    return mav.autopilot_version_encode(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, sysid, [0] * 18)


def position_msgs(mav, time_usec: int, X) -> list:
    """LOCAL_POSITION_NED and ATTITUDE of the Cartesian state ``X``.

    The paper's ``(x, y, theta)`` is LOCAL_NED ``(x, y, z = 0)`` and yaw, as on the sim link;
    ``time_boot_ms`` is the simulated time in ms (wrapping at 2**32 as MAVLink's uint32).
    """
    t_ms = int(time_usec / 1000) & 0xFFFFFFFF
    x, y, th, xd, yd, thd = (float(v) for v in X)
    return [mav.local_position_ned_encode(t_ms, x, y, 0.0, xd, yd, 0.0),
            mav.attitude_encode(t_ms, 0.0, 0.0, th, 0.0, 0.0, thd)]


def available_modes_msg(mav, count: int, index: int, standard_mode: int, custom_mode: int, selectable: bool,
                        name: str):
    """AVAILABLE_MODES: mode ``index`` (1-based) of ``count``; a mode the autopilot enters by itself
    carries MAV_MODE_PROPERTY_NOT_USER_SELECTABLE."""
    props = 0 if selectable else mavlink.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE
    return mav.available_modes_encode(count, index, standard_mode, custom_mode, props, name.encode()[:35])


def current_mode_msg(mav, standard_mode: int, custom_mode: int, intended_custom_mode: int):
    """CURRENT_MODE: the mode flown and the one last commanded (they differ in FALLBACK/FAILSAFE)."""
    return mav.current_mode_encode(standard_mode, custom_mode, intended_custom_mode)


def statustext_msg(mav, severity: int, text: str):
    """STATUSTEXT: the text cut to MAVLink's 50 bytes."""
    return mav.statustext_encode(severity, text.encode()[:50])


#: STATUSTEXT's text field, bytes.
STATUSTEXT_LEN = 50


def statustext_msgs(mav, severity: int, text: str, text_id: int) -> list:
    """STATUSTEXT for a text of any length: one message with ``id`` 0 when it fits in 50 bytes,
    else MAVLink 2's chunks, ``id`` ``text_id`` (1..65535) and ``chunk_seq`` 0, 1, ..., the last
    one shorter than 50 bytes (an empty one after a whole last chunk), which is how a ground
    station (MAVProxy, QGroundControl) knows the text is complete."""
    raw = text.encode()
    if len(raw) <= STATUSTEXT_LEN:
        return [mav.statustext_encode(severity, raw, 0, 0)]
    chunks = [raw[i:i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return [mav.statustext_encode(severity, c, text_id, k) for k, c in enumerate(chunks)]


def command_ack_msg(mav, cmd, result: int):
    """COMMAND_ACK answering the COMMAND_LONG ``cmd`` (to its sender)."""
    return mav.command_ack_encode(cmd.command, result, 0, 0, cmd.get_srcSystem(), cmd.get_srcComponent())


def api_tlog_path(gcs_tlog: str) -> str:
    """The API link's ``.tlog`` beside the GCS link's ``--gcs-tlog`` file: ``gcs.tlog`` ->
    ``gcs.api.tlog`` (``.api.tlog`` appended to a name without the suffix)."""
    stem = gcs_tlog[:-5] if gcs_tlog.endswith(".tlog") else gcs_tlog
    return stem + ".api.tlog"


def read_signing_key(path: str) -> bytes:
    """A 32-byte MAVLink signing key from a file: 32 raw bytes, or 64 hexadecimal characters."""
    try:
        data = open(path, "rb").read()
    except OSError as exc:
        raise ValueError(f"signing key file {path!r}: {exc.strerror}") from None
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    if len(data) == 32:
        return data
    raise ValueError(f"signing key file {path!r} must hold 32 bytes or 64 hex characters, it holds {len(data)} bytes")


def sitl_heartbeat_msg(mav):
    """The SITL's HEARTBEAT: a generic vehicle, no autopilot of its own, active."""
    return mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)


def param_value_msg(mav, name: str, value: float, kind: int, count: int, index: int):
    """PARAM_VALUE: the parameter ``name`` (at most 16 bytes) with its value, MAV_PARAM_TYPE, the
    table's size and its index."""
    return mav.param_value_encode(name.encode()[:16], value, kind, count, index)
