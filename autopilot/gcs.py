"""The ground-station side of the autopilot over MAVLink: commands, parameters, modes, telemetry.

No sockets and no clock: :class:`GcsHandler` takes decoded MAVLink messages and the time, and
returns the messages to send (built with :mod:`rhcflight.common.link`'s encoders); the ground
service (``autopilot.service``) moves them over UDP, on the GCS port 14550+i and the API port
14540+i alike, on a thread of its own. It reads the flight only through its
:class:`~rhcflight.autopilot.tick.FlightView` and changes it only by submitting a prepared change
(:class:`~rhcflight.autopilot.commands.CommandHandler`, the one command layer of the Zenoh commands
too), which the control loop applies between two ticks; the reply goes out once it has been.
The mapping is documented in ``docs/mavlink.md``.
"""

from __future__ import annotations

import importlib.metadata
import math
import struct
import time
import zlib

from typing import Callable

from rhcflight.common import link
from .commands import ArmChange, Changes, CommandError, CommandHandler, MissionControl, printable
from .config import GcsConfig
from . import gcs_connect
from .missions import MissionProtocol, floor_xy, geofence_state
from rhcflight.common.mission import ACTIVE, COMPLETE
from rhcflight.common.link import mavlink
from .gcs_ftp import FtpServer
from .params import INT32, PARAMS, param_index, param_metadata, param_values
from .tick import WARNING, FlightView

__all__ = ["GcsHandler", "MODES", "mode_of", "intended_mode", "mode_request", "orbit_circle", "HEARTBEAT_PERIOD_S", "POSITION_PERIOD_S"]

#: HEARTBEAT, SYS_STATUS and EXTENDED_SYS_STATE period (MAVLink's 1 Hz), wall s.
HEARTBEAT_PERIOD_S = 1.0
#: LOCAL_POSITION_NED, ATTITUDE and GLOBAL_POSITION_INT period, wall s.
POSITION_PERIOD_S = 0.1
#: HOME_POSITION and GPS_GLOBAL_ORIGIN period, wall s.
HOME_PERIOD_S = 5.0
#: CURRENT_MODE period (MAVLink's nominal 0.5 Hz; also sent at every mode change), wall s.
CURRENT_MODE_PERIOD_S = 2.0
#: PARAM_REQUEST_LIST is answered one PARAM_VALUE per this many wall s (the whole list in ~40 ms),
#: and a new list starts at most every PARAM_LIST_EVERY_S (a request meanwhile is merged into the
#: list under way): a flood of requests is answered with at most ~2 kB/s, not 57 bytes per byte.
PARAM_PACE_S = 0.002
PARAM_LIST_EVERY_S = 0.5

_STD = mavlink.MAV_STANDARD_MODE_NON_STANDARD
#: HEARTBEAT.custom_mode: (number, name, commandable by MAV_CMD_DO_SET_MODE, MAVLink standard mode).
#: RHC_CIRCLE is the vehicle's standard ORBIT (MAV_CMD_DO_SET_STANDARD_MODE); a standard mode names
#: one custom mode at most, so the LQR circle is non-standard.
MODES = ((0, "IDLE", True, _STD), (1, "RHC_CIRCLE", True, mavlink.MAV_STANDARD_MODE_ORBIT),
         (2, "LQR_CIRCLE", True, _STD), (3, "FALLBACK", False, _STD), (4, "FAILSAFE", False, _STD),
         (5, "MISSION", True, mavlink.MAV_STANDARD_MODE_MISSION), (6, "DEGRADED", False, _STD))
_MODE_NUMBER = {md[1]: md[0] for md in MODES}
#: PX4's main and sub mode of its mission (px4_custom_mode.h: AUTO 4, AUTO_MISSION 4): MAVSDK's
#: ``start_mission`` sends them to an autopilot it does not know, taken as MISSION.
_PX4_AUTO_MISSION = (4, 4.0)
_INT32_MAX = 2**31 - 1
#: A DO_ORBIT's centre given in COMMAND_INT is the floor's origin within this (m): 1e-7 degrees of
#: latitude is 1.1 cm.
ORBIT_CENTRE_TOL_M = 0.05
#: The messages a GCS may ask for (MAV_CMD_REQUEST_MESSAGE) or set the rate of
#: (MAV_CMD_SET_MESSAGE_INTERVAL): id -> default period, wall s.
STREAMS = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: HEARTBEAT_PERIOD_S, mavlink.MAVLINK_MSG_ID_SYS_STATUS: HEARTBEAT_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: HEARTBEAT_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: POSITION_PERIOD_S, mavlink.MAVLINK_MSG_ID_ATTITUDE: POSITION_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: POSITION_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: HOME_PERIOD_S, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: HOME_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_CURRENT_MODE: CURRENT_MODE_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: HEARTBEAT_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_FENCE_STATUS: HEARTBEAT_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: HOME_PERIOD_S,
}



def mode_of(tick: FlightView) -> int:
    """The custom mode now: IDLE disarmed, FAILSAFE open loop, FALLBACK while the QP fails,
    else the controller's circle mode."""
    if not tick.armed:
        return _MODE_NUMBER["IDLE"]
    if tick.stale:
        return _MODE_NUMBER["FAILSAFE"]
    if tick.qp_failed:
        return _MODE_NUMBER["FALLBACK"]
    if tick.degraded:  # a weakened fan: the circle slowed (autopilot/damage.py)
        return _MODE_NUMBER["DEGRADED"]
    return intended_mode(tick)


def intended_mode(tick: FlightView) -> int:
    """The mode last commanded: IDLE disarmed, else the controller's circle mode (CURRENT_MODE's
    ``intended_custom_mode``: it differs from :func:`mode_of` in FALLBACK and FAILSAFE)."""
    if not tick.armed:
        return _MODE_NUMBER["IDLE"]
    if tick.mission is not None and tick.mission.state in (ACTIVE, COMPLETE):
        return _MODE_NUMBER["MISSION"]  # flown by the controller chosen (RHC or LQR)
    return _MODE_NUMBER["RHC_CIRCLE" if tick.settings.controller == "rhc" else "LQR_CIRCLE"]


class GcsHandler:
    """MAVLink messages in, replies out (see ``docs/mavlink.md``); periodic telemetry.

    Parameters
    ----------
    cfg : GcsConfig
    flight : object with a ``view`` attribute
        The flight's :class:`~rhcflight.autopilot.tick.FlightView` is read from it (a
        ControllerTick in-process; the ground service's shared snapshot in the autopilot).
    commands : CommandHandler
        The command layer every change goes through.
    mav : pymavlink MAVLink
        The encoder of the link the messages go out on (its system and component ids).
    submit : callable, optional
        ``submit(change, done)``: have the control loop apply ``change`` and then call
        ``done(ok, body)`` (default: at once, in this thread).
    say : callable, optional
        ``say(text, severity)`` for the operator (default: the flight's ``say``).
    param_bytewise : bool
        Integer parameters encoded bytewise in PARAM_VALUE (their int32 bytes as the float's) and
        so declared in AUTOPILOT_VERSION, instead of cast to float (:class:`ParamProtocol`).
    """

    def __init__(self, cfg: GcsConfig, flight, commands: CommandHandler, mav, *,
                 submit: Callable | None = None, say: Callable | None = None, param_bytewise: bool = False):
        self.cfg, self.flight, self.commands, self.mav = cfg, flight, commands, mav
        self._submit = submit or (lambda change, done: done(*commands.apply_now(change)))
        self._say = say or flight.say
        self.invalid = 0  # commands refused as malformed (a NaN arm parameter, ...)
        self.periods = dict(STREAMS)  # message id -> period (s), None: off
        self._next = {mid: 0.0 for mid in STREAMS}
        self._mode = None  # the custom mode last reported (a change sends CURRENT_MODE at once)
        self.params = ParamProtocol(mav, commands, lambda: self.view, self._submit, lambda t: self._say(t, WARNING),
                                    bytewise=param_bytewise)
        self._now = 0.0  # the wall time of the last periodic() call
        self._boot = time.monotonic()  # SYSTEM_TIME's time since boot counts from here
        # the component metadata (general and parameters), read over MAVLink FTP (gcs_ftp.py)
        self.ftp = FtpServer(mav, gcs_connect.metadata_files(param_metadata(flight.view), _version()))
        # the mission protocol, both types (fences, circles), and the mission's progress reports
        self.missions = MissionProtocol(mav, cfg.home, commands, lambda: self.view, self._submit,
                                        lambda text: self._say(text, WARNING))

    @property
    def view(self) -> FlightView:
        return self.flight.view

    # ------------------------------------------------------------------ incoming
    def for_us(self, m) -> bool:
        """A message addressed to this system and its component (or broadcast, or addressed to
        no one: TIMESYNC): a command for another component of ours (a gimbal, 154) is not ours."""
        target = getattr(m, "target_system", None)
        comp = getattr(m, "target_component", None)
        return target in (None, 0, self.cfg.sysid) and comp in (None, 0, self.mav.srcComponent)

    def handle(self, msgs, reply: Callable | None = None) -> list:
        """A batch received on a GCS or API port; each reply to ``reply`` when ready (a command's once
        the control loop applied it); without ``reply`` returned (in-process: applied at once)."""
        out: list = []
        send = reply or out.append
        for m in msgs:
            typ = m.get_type()
            if not self.for_us(m):
                continue
            if typ in ("COMMAND_LONG", "COMMAND_INT"):
                self.command(m, send)
            elif typ.startswith("PARAM_"):
                out += self.params.handle(m, send, self._now, whole_list=reply is None)
            elif typ == "MISSION_SET_CURRENT":  # the message form of MAV_CMD_DO_SET_MISSION_CURRENT
                self._mission_control("set_current", m.seq, lambda r: send(*self._message(
                    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT)) if r == mavlink.MAV_RESULT_ACCEPTED else None)
            elif typ.startswith("MISSION_"):
                self.missions.handle(m, send)
            elif typ == "FILE_TRANSFER_PROTOCOL":
                for r in self.ftp.handle(m):
                    send(r)
            elif typ in ("TIMESYNC", "PING"):  # a ground station's clock and link checks (gcs_connect.py)
                r = (gcs_connect.timesync_reply if typ == "TIMESYNC" else gcs_connect.ping_reply)(self.mav, m)
                if r is not None:
                    send(r)
        return out

    def _mission_control(self, action: str, item, ack) -> None:
        """MISSION_START, DO_SET_MISSION_CURRENT, the MISSION mode; DENIED with the reason."""
        why = self.missions.check_control(action, item)
        if why is not None:
            return ack(self._deny(why))
        self._change(MissionControl(action, None if item is None else int(item)), ack, f"mission {action}: ")

    def command(self, m, send=None) -> list:
        """COMMAND_ACK for one COMMAND_LONG or COMMAND_INT (and the messages it asks for), passed to
        ``send`` when ready; without ``send`` returned (in-process)."""
        out: list = []
        send = send or out.append
        c = m.command

        def ack(result, extra=()):
            send(link.command_ack_msg(self.mav, m, result))
            for e in extra:
                send(e)

        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 not in (0.0, 1.0):  # MAVLink: 1 arms, 0 disarms; anything else (NaN) is refused
                self.invalid += 1
                ack(mavlink.MAV_RESULT_DENIED)
            else:
                self._change(ArmChange(m.param1 == 1.0), ack)
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            self._set_mode(m, ack)
        elif c == mavlink.MAV_CMD_DO_SET_STANDARD_MODE:
            self._set_standard_mode(m, ack)
        elif c == mavlink.MAV_CMD_DO_ORBIT:
            self._orbit(m, ack)
        elif c == mavlink.MAV_CMD_MISSION_START:  # param1 the first item (0: the mission's first)
            self._mission_control("start", m.param1 if math.isfinite(m.param1) else 0.0, ack)
        elif c == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            self._mission_control("set_current", m.param1, ack)
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg = self._message(int(m.param1), m.param2) if math.isfinite(m.param1) else None
            ack(mavlink.MAV_RESULT_ACCEPTED if msg else mavlink.MAV_RESULT_DENIED, msg or ())
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            ack(self._set_interval(m.param1, m.param2))
        elif c == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            ok = math.isfinite(m.param1) and 0 <= m.param1 < 2**24
            ack(mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED,
                [gcs_connect.message_interval_msg(self.mav, int(m.param1), self.periods)] if ok else ())
        elif c == mavlink.MAV_CMD_GET_HOME_POSITION:
            ack(mavlink.MAV_RESULT_ACCEPTED, self._message(mavlink.MAVLINK_MSG_ID_HOME_POSITION))
        elif c == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:  # the deprecated form of REQUEST_MESSAGE(300)
            ack(mavlink.MAV_RESULT_ACCEPTED, [gcs_connect.ProtocolVersion()])
        elif c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            ack(mavlink.MAV_RESULT_ACCEPTED, [self._autopilot_version()])
        else:
            ack(mavlink.MAV_RESULT_UNSUPPORTED)
        return out

    def _change(self, change, ack, what: str = "") -> None:
        """Submit a prepared change; ACCEPTED once applied, DENIED (with the reason said) if not."""
        def done(ok, body):
            if ok:
                ack(mavlink.MAV_RESULT_ACCEPTED)
            else:
                ack(self._deny(f"{what}{body}"))

        self._submit(change, done)

    def _prepared(self, name: str, payload: bytes, ack, what: str) -> None:
        try:
            change = self.commands.prepare(name, payload, self.view)
        except CommandError as exc:
            ack(self._deny(f"{what}{exc}"))
            return
        self._change(change, ack, what)

    def _deny(self, text: str) -> int:
        self._say(text, WARNING)
        return mavlink.MAV_RESULT_DENIED

    def _set_mode(self, m, ack) -> None:
        """MAV_CMD_DO_SET_MODE (:func:`mode_request`); DENIED with the reason."""
        try:
            mode = mode_request(m)
        except ValueError as exc:
            return ack(self._deny(str(exc)))
        self._enter(mode, ack)

    def _set_standard_mode(self, m, ack) -> None:
        """MAV_CMD_DO_SET_STANDARD_MODE: param1 a MAV_STANDARD_MODE; only ORBIT (RHC_CIRCLE) is one."""
        n = int(m.param1) if math.isfinite(m.param1) else -1
        mode = next((md for md in MODES if md[3] == n and n != _STD), None)
        if mode is None:
            return ack(self._deny(f"set standard mode: {m.param1:g} is not one of this vehicle's (ORBIT)"))
        self._enter(mode, ack)

    def _enter(self, mode, ack) -> None:
        if not mode[2]:
            return ack(self._deny(f"set mode: {mode[1]} is not commandable"))
        if mode[1] == "IDLE":
            return self._change(ArmChange(False), ack)
        if mode[1] == "MISSION":  # the mission held, from the leg it is on, by the controller flying
            return self._mission_control("start", None, ack)  # it does not arm: an arm command does
        payload = f'{{"controller": "{"rhc" if mode[1] == "RHC_CIRCLE" else "lqr"}"}}'.encode()
        try:
            change = self.commands.prepare("controller", payload, self.view)
        except CommandError as exc:
            return ack(self._deny(f"set mode: {exc}"))
        # a circle mode leaves a mission flying (its leg's circle flown on); it does not arm (only
        # MAV_CMD_COMPONENT_ARM_DISARM does): a disarmed vehicle flies the mode chosen once armed
        self._change(Changes((MissionControl("pause"), change)), ack, "set mode: ")

    def _orbit(self, m, ack) -> None:
        """MAV_CMD_DO_ORBIT: the same circle command and check as Zenoh's (:func:`orbit_circle`)."""
        try:
            payload = orbit_circle(m, self.view.circle.xi, self.cfg.home)
        except ValueError as exc:
            return ack(self._deny(f"orbit: {exc}"))
        self._prepared("circle", payload, ack, "orbit: ")

    def _set_interval(self, msg_id, interval_us) -> int:  # MAV_CMD_SET_MESSAGE_INTERVAL
        if not (math.isfinite(msg_id) and int(msg_id) in STREAMS and math.isfinite(interval_us)):
            return self._deny(f"message interval: message {msg_id:g} is not one this vehicle streams")
        mid = int(msg_id)
        self.periods[mid] = _period(interval_us, STREAMS[mid])
        self._next[mid] = 0.0
        return mavlink.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ outgoing
    def heartbeat_due(self, now: float) -> bool:
        p = self.periods[mavlink.MAVLINK_MSG_ID_HEARTBEAT]
        return p is not None and now >= self._next[mavlink.MAVLINK_MSG_ID_HEARTBEAT]

    def heartbeat(self):
        v = self.view
        return link.heartbeat_msg(self.mav, v.armed, mode_of(v))

    def _message(self, mid: int, index: float = 0.0) -> list:
        """The message ``mid`` now (a list: empty when it has nothing to say yet); ``index`` is
        MAV_CMD_REQUEST_MESSAGE's param2 (AVAILABLE_MODES: 0 all modes, k the k-th)."""
        tk, mav, home = self.view, self.mav, self.cfg.home
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return [self.heartbeat()]
        if mid == mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES:
            return available_modes(mav, index)
        if mid == mavlink.MAVLINK_MSG_ID_CURRENT_MODE:
            mode = mode_of(tk)
            std = next(md[3] for md in MODES if md[0] == mode)
            return [link.current_mode_msg(mav, std, mode, intended_mode(tk))]
        if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            fenced, breached = geofence_state(tk.settings, tk.X)
            return [link.sys_status_msg(mav, camera_ok=tk.X is not None and not tk.stale, fences=fenced,
                                        fence_breached=breached)]
        if mid == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            return [self.missions.current_msg(mode_of(tk) == _MODE_NUMBER["MISSION"])]
        if mid == mavlink.MAVLINK_MSG_ID_FENCE_STATUS:
            return self.missions.fence_status_msg()
        if mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return [link.extended_sys_state_msg(mav, tk.armed)]
        if mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return [link.home_position_msg(mav, home)]
        if mid == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return [link.gps_global_origin_msg(mav, home)]
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self._autopilot_version()]
        if mid == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
            return [gcs_connect.system_time_msg(mav, self._boot)]
        if mid == gcs_connect.PROTOCOL_VERSION_ID:
            return [gcs_connect.ProtocolVersion()]
        if mid in (gcs_connect.COMPONENT_METADATA_ID, gcs_connect.COMPONENT_INFORMATION_ID):
            boot_ms = int((time.monotonic() - self._boot) * 1000.0)
            general = self.ftp.files[gcs_connect.GENERAL_FILE]
            cls = (gcs_connect.ComponentMetadata if mid == gcs_connect.COMPONENT_METADATA_ID
                   else gcs_connect.ComponentInformation)
            return [cls(boot_ms, zlib.crc32(general), f"mftp://{gcs_connect.GENERAL_FILE}")]
        if tk.X is None:
            return []
        if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return link.position_msgs(mav, tk.time_usec, tk.X)[:1]
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return link.position_msgs(mav, tk.time_usec, tk.X)[1:]
        if mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return [link.global_position_msg(mav, tk.time_usec, tk.X, home)]
        return []

    def _autopilot_version(self):
        return link.autopilot_version_msg(self.mav, self.cfg.sysid, param_bytewise=self.params.bytewise)

    def periodic(self, now: float) -> list:
        """The telemetry due at wall time ``now`` (s), each message at its own period, and the
        PARAM_VALUEs of a list under way that are due."""
        self._now = now
        reached, due = self.missions.progress()  # MISSION_ITEM_REACHED now, and MISSION_CURRENT with it
        if due:
            self._next[mavlink.MAVLINK_MSG_ID_MISSION_CURRENT] = now
        out = self.params.due(now) + reached
        mode = mode_of(self.view)
        if mode != self._mode:  # MAVLink's standard modes: CURRENT_MODE at every change
            self._mode = mode
            self._next[mavlink.MAVLINK_MSG_ID_CURRENT_MODE] = now
        for mid, period in self.periods.items():
            if period is not None and now >= self._next[mid]:
                msgs = self._message(mid)
                if msgs or mid not in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                                       mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
                    self._next[mid] = now + period
                out += msgs
        return out


def _period(interval_us: float, default_s: float) -> float | None:
    """MAV_CMD_SET_MESSAGE_INTERVAL's interval as a period, s: -1 off (None), 0 the default rate,
    else at most 100 Hz."""
    if interval_us < 0:
        return None
    return default_s if interval_us == 0 else max(0.01, interval_us * 1e-6)


def available_modes(mav, index: float) -> list:
    """AVAILABLE_MODES: MAV_CMD_REQUEST_MESSAGE's param2 ``index`` 0 all modes, k the k-th."""
    k = int(index) if math.isfinite(index) else -1
    if not 0 <= k <= len(MODES):
        return []
    return [link.available_modes_msg(mav, len(MODES), i + 1, md[3], md[0], md[2], md[1])
            for i, md in enumerate(MODES) if k in (0, i + 1)]


def orbit_circle(m, xi_now: float, home) -> bytes:
    """The ``cmd/circle`` payload of a MAV_CMD_DO_ORBIT: param1 radius (m; > 0 clockwise seen from
    above, which in LOCAL_NED is the paper's xi > 0), param2 tangential speed (m/s; NaN keeps the
    rate ``xi_now``), params 5, 6 the centre, which must be the floor's origin (the circles are
    about it) or "current": NaN in COMMAND_LONG (the floor frame, m), INT32_MAX in COMMAND_INT as
    MAVLink defines it (and INT32_MIN, what MAVSDK's ``do_orbit`` sends for a NaN latitude: no
    latitude is -214.7 degrees); in COMMAND_INT a global frame's centre is home's latitude and
    longitude (1e-7 degrees), LOCAL_NED's 0. ValueError with the reason."""
    radius, speed = m.param1, m.param2
    if m.get_type() == "COMMAND_INT":
        unset = [v in (_INT32_MAX, -_INT32_MAX - 1) for v in (m.x, m.y)]
        if any(unset) and not all(unset):
            raise ValueError(f"the centre ({m.x}, {m.y}) must be set in both coordinates or in neither")
        if not all(unset):
            xy = floor_xy(m.frame, m.x, m.y, home, is_int=True)
            if xy is None:
                raise ValueError(f"frame {m.frame}: the centre must be in LOCAL_NED or a global frame")
            if math.hypot(*xy) > ORBIT_CENTRE_TOL_M:
                raise ValueError(f"the centre must be the floor's origin (home), got ({xy[0]:.2f}, {xy[1]:.2f}) m "
                                 f"from it (at most {ORBIT_CENTRE_TOL_M} m)")
    elif any(math.isfinite(v) and v != 0 for v in (m.param5, m.param6)):
        raise ValueError(f"the centre must be the floor's origin (0 or NaN), got ({m.param5:g}, {m.param6:g})")
    if not (math.isfinite(radius) and radius != 0.0):
        raise ValueError(f"radius {radius} must be finite and non-zero")
    rho = abs(radius)
    xi = abs(xi_now) if not math.isfinite(speed) else abs(speed) / rho
    return f'{{"rho": {rho!r}, "xi": {math.copysign(xi, radius)!r}}}'.encode()


def mode_request(m):
    """The :data:`MODES` entry a MAV_CMD_DO_SET_MODE asks for, or ValueError with the reason.

    param1 the base mode (CUSTOM_MODE_ENABLED must be set; its SAFETY_ARMED bit, which MAVSDK sets
    on an armed vehicle, neither arms nor disarms), param2 our custom mode, param3 0 or NaN (we have
    no sub modes). A non-zero param3 is PX4's encoding (main, sub mode) and is refused, but for
    PX4's AUTO / AUTO_MISSION (4, 4), which MAVSDK's ``start_mission`` sends to an autopilot that
    is not ArduPilot and which names none of ours (our 4 is FAILSAFE, not commandable): MISSION.
    PX4's and ArduPilot's main modes without a sub mode cannot be told from ours (MAVSDK's altitude
    control is PX4's 2, our LQR_CIRCLE); a mode never arms, so they cannot arm the vehicle."""
    if not (math.isfinite(m.param1) and int(m.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
        raise ValueError("set mode: only custom modes (base mode with CUSTOM_MODE_ENABLED)")
    n = int(m.param2) if math.isfinite(m.param2) and m.param2 == int(m.param2) else -1
    sub = m.param3 if math.isfinite(m.param3) else 0.0
    ours = ", ".join(f"{md[1]} {md[0]}" for md in MODES if md[2])
    if (n, sub) == _PX4_AUTO_MISSION:
        n, sub = _MODE_NUMBER["MISSION"], 0.0
    if sub != 0.0:
        raise ValueError(f"set mode: custom mode {m.param2:g} sub mode {sub:g} is PX4's encoding, not one of "
                         f"this vehicle's modes ({ours}; no sub modes)")
    mode = next((md for md in MODES if md[0] == n), None)
    if mode is None:
        raise ValueError(f"set mode: no custom mode {m.param2:g} (this vehicle's: {ours})")
    return mode


class ParamProtocol:
    """MAVLink's parameter protocol on one port: PARAM_REQUEST_LIST (paced: one PARAM_VALUE per
    :data:`PARAM_PACE_S`, a new list at most every :data:`PARAM_LIST_EVERY_S`), PARAM_REQUEST_READ
    and PARAM_SET (the command layer's ``prepare_param``: the unchanged value and the reason when
    refused, the new value once applied).

    An INT32 parameter's value is sent cast to float (``bytewise`` False: 1 is 1.0) or bytewise
    (True: the int32's bytes as the float's, 1 is 1.4e-45), as AUTOPILOT_VERSION declares
    (PARAM_ENCODE_C_CAST or PARAM_ENCODE_BYTEWISE). Ground stations do not all read that bit:
    MAVProxy casts for any autopilot but PX4, MAVSDK decodes bytewise for any but ArduPilot
    (``mavlink_parameter_client.cpp``), so the service casts on the GCS port and sends bytewise on
    the API port. A PARAM_SET is read in either encoding on both: a cast int is a whole float, a
    bytewise one (of |k| < 2**23, our ints) a subnormal, never whole but for 0, which both read alike."""

    def __init__(self, mav, commands: CommandHandler, view: Callable, submit: Callable, warn: Callable,
                 bytewise: bool = False):
        self.mav, self.commands, self._view, self._submit, self._warn = mav, commands, view, submit, warn
        self.bytewise = bytewise
        # a PARAM_REQUEST_LIST under way: its next index (None: none), when it started, its next send
        self._list_at, self._list_started, self._list_next_s = None, -1e9, 0.0

    def handle(self, m, send, now: float, whole_list: bool = False) -> list:
        """A PARAM_* message at wall time ``now``; ``whole_list`` (in-process): a list answered at
        once and returned."""
        typ = m.get_type()
        if typ == "PARAM_REQUEST_LIST":
            if self._list_at is None and now - self._list_started >= PARAM_LIST_EVERY_S:
                self._list_at, self._list_started, self._list_next_s = 0, now, now
                if whole_list:
                    return self.due(float("inf"))
        elif typ == "PARAM_REQUEST_READ":
            i = m.param_index if m.param_index >= 0 else param_index(_param_name(m.param_id))
            if i is not None and 0 <= i < len(PARAMS):
                send(self.value(i))
        elif typ == "PARAM_SET":
            self._set(m, send)
        return []

    def due(self, now: float) -> list:
        """The PARAM_VALUEs of the list under way that are due at ``now`` (one per PARAM_PACE_S)."""
        out = []
        while self._list_at is not None and self._list_next_s <= now:
            out.append(self.value(self._list_at))
            self._list_at += 1
            self._list_next_s += PARAM_PACE_S
            if self._list_at >= len(PARAMS):
                self._list_at = None
        return out

    def value(self, i: int):
        name, value, kind = param_values(self._view())[i]
        if kind == INT32 and self.bytewise:
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return link.param_value_msg(self.mav, name, value, kind, len(PARAMS), i)

    def _set(self, m, send) -> None:
        name = _param_name(m.param_id)
        i = param_index(name)
        if i is None:
            self._warn(f"PARAM_SET {printable(name, 20)}: no such parameter")
            self.commands.reject("no such parameter")
            return
        try:
            change = self.commands.prepare_param(name, param_set_value(m.param_value, PARAMS[i].kind), self._view())
        except CommandError as exc:
            send(self.value(i))  # refused: the unchanged value, then the reason
            self._warn(f"param {exc}")
            return

        def done(ok, body):
            send(self.value(i))  # the value now: the new one, or the unchanged one when refused
            if not ok:
                self._warn(f"param {name}: {body}")

        self._submit(change, done)


def param_set_value(raw: float, kind: int) -> float:
    """A PARAM_SET's value as a number: an INT32 sent bytewise (a float that is not whole: the
    int32's bytes) turned back into the int, else the value as sent (:class:`ParamProtocol`)."""
    v = float(raw)
    if kind != INT32 or (math.isfinite(v) and v == int(v)):
        return v
    return float(struct.unpack("<i", struct.pack("<f", v))[0])


def _version() -> str:
    """The package's version, for the general metadata (``unknown`` from a tree not installed)."""
    try:
        return importlib.metadata.version("rhcflight")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _param_name(raw) -> str:
    """A PARAM_* message's ``param_id`` as text (pymavlink gives str or bytes, NUL-padded)."""
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()
