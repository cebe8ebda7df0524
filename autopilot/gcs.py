"""The ground-station side of the autopilot over MAVLink: commands, parameters, modes, telemetry.

No sockets and no clock: :class:`GcsHandler` takes decoded MAVLink messages and the time, and
returns the messages to send (built with :mod:`rhcflight.autopilot.link`'s encoders); the process
shell moves them over UDP, on the GCS port 14550+i and the API port 14540+i alike. Every change a
message asks for goes through :class:`~rhcflight.autopilot.commands.CommandHandler`, the one
command layer of the Zenoh commands too. The mapping is documented in ``docs/mavlink.md``.
"""

from __future__ import annotations

import math

from . import link
from .commands import CommandHandler
from .config import GcsConfig
from .link import mavlink
from .params import PARAMS, param_index, param_values
from .tick import WARNING, ControllerTick

__all__ = ["GcsHandler", "MODES", "mode_of", "intended_mode", "HEARTBEAT_PERIOD_S", "POSITION_PERIOD_S"]

#: HEARTBEAT, SYS_STATUS and EXTENDED_SYS_STATE period (MAVLink's 1 Hz), wall s.
HEARTBEAT_PERIOD_S = 1.0
#: LOCAL_POSITION_NED, ATTITUDE and GLOBAL_POSITION_INT period, wall s.
POSITION_PERIOD_S = 0.1
#: HOME_POSITION and GPS_GLOBAL_ORIGIN period, wall s.
HOME_PERIOD_S = 5.0
#: CURRENT_MODE period (MAVLink's nominal 0.5 Hz; also sent at every mode change), wall s.
CURRENT_MODE_PERIOD_S = 2.0

_STD = mavlink.MAV_STANDARD_MODE_NON_STANDARD
#: HEARTBEAT.custom_mode: (number, name, commandable by MAV_CMD_DO_SET_MODE, MAVLink standard mode).
#: RHC_CIRCLE is the vehicle's standard ORBIT (MAV_CMD_DO_SET_STANDARD_MODE); a standard mode names
#: one custom mode at most, so the LQR circle is non-standard.
MODES = ((0, "IDLE", True, _STD), (1, "RHC_CIRCLE", True, mavlink.MAV_STANDARD_MODE_ORBIT),
         (2, "LQR_CIRCLE", True, _STD), (3, "FALLBACK", False, _STD), (4, "FAILSAFE", False, _STD))
_MODE_NUMBER = {md[1]: md[0] for md in MODES}
_INT32_MAX = 2**31 - 1
#: The messages a GCS may ask for (MAV_CMD_REQUEST_MESSAGE) or set the rate of
#: (MAV_CMD_SET_MESSAGE_INTERVAL): id -> default period, wall s.
STREAMS = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: HEARTBEAT_PERIOD_S, mavlink.MAVLINK_MSG_ID_SYS_STATUS: HEARTBEAT_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: HEARTBEAT_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: POSITION_PERIOD_S, mavlink.MAVLINK_MSG_ID_ATTITUDE: POSITION_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: POSITION_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: HOME_PERIOD_S, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: HOME_PERIOD_S,
    mavlink.MAVLINK_MSG_ID_CURRENT_MODE: CURRENT_MODE_PERIOD_S,
}


def mode_of(tick: ControllerTick) -> int:
    """The custom mode now: IDLE disarmed, FAILSAFE open loop, FALLBACK while the QP fails,
    else the controller's circle mode."""
    if not tick.armed:
        return _MODE_NUMBER["IDLE"]
    if tick.stale:
        return _MODE_NUMBER["FAILSAFE"]
    last = tick.last
    if last is not None and last.out is not None and last.out.qp_failed:
        return _MODE_NUMBER["FALLBACK"]
    return intended_mode(tick)


def intended_mode(tick: ControllerTick) -> int:
    """The mode last commanded: IDLE disarmed, else the controller's circle mode (CURRENT_MODE's
    ``intended_custom_mode``: it differs from :func:`mode_of` in FALLBACK and FAILSAFE)."""
    if not tick.armed:
        return _MODE_NUMBER["IDLE"]
    return _MODE_NUMBER["RHC_CIRCLE" if tick.settings.controller == "rhc" else "LQR_CIRCLE"]


class GcsHandler:
    """MAVLink messages in, replies out (see ``docs/mavlink.md``); periodic telemetry.

    Parameters
    ----------
    cfg : GcsConfig
    tick : ControllerTick
        The flight this handler serves.
    commands : CommandHandler
        The command layer every change goes through.
    mav : pymavlink MAVLink
        The encoder of the link the messages go out on (its system and component ids).
    """

    def __init__(self, cfg: GcsConfig, tick: ControllerTick, commands: CommandHandler, mav):
        self.cfg, self.tick, self.commands, self.mav = cfg, tick, commands, mav
        self.invalid = 0  # commands refused as malformed (a NaN arm parameter, ...)
        self.periods = dict(STREAMS)  # message id -> period (s), None: off
        self._next = {mid: 0.0 for mid in STREAMS}
        self._mode = None  # the custom mode last reported (a change sends CURRENT_MODE at once)

    # ------------------------------------------------------------------ incoming
    def for_us(self, m) -> bool:
        """A message addressed to this system (or broadcast)."""
        target = getattr(m, "target_system", None)
        return target in (0, self.cfg.sysid)

    def handle(self, msgs) -> list:
        """The replies to a batch received on a GCS or API port."""
        out = []
        for m in msgs:
            typ = m.get_type()
            if not self.for_us(m):
                continue
            if typ in ("COMMAND_LONG", "COMMAND_INT"):
                out += self.command(m)
            elif typ == "PARAM_REQUEST_LIST":
                out += [self._param_value(i) for i in range(len(PARAMS))]
            elif typ == "PARAM_REQUEST_READ":
                i = m.param_index if m.param_index >= 0 else param_index(_param_name(m.param_id))
                if i is not None and 0 <= i < len(PARAMS):
                    out.append(self._param_value(i))
            elif typ == "PARAM_SET":
                out += self._param_set(m)
        return out

    def _param_value(self, i: int):
        name, value, kind = param_values(self.tick)[i]
        return self.mav.param_value_encode(name.encode(), value, kind, len(PARAMS), i)

    def _param_set(self, m) -> list:
        name = _param_name(m.param_id)
        i = param_index(name)
        if i is None:
            self.tick.say(f"PARAM_SET {name}: no such parameter", WARNING)
            return []
        ok, reason = self.commands.set_param(name, float(m.param_value))
        if not ok:
            self.tick.say(f"param {reason}", WARNING)
        return [self._param_value(i)]  # the value now: the new one, or the unchanged one when refused

    def command(self, m) -> list:
        """COMMAND_ACK for one COMMAND_LONG or COMMAND_INT (and the messages it asks for)."""
        c = m.command
        extra = []
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 not in (0.0, 1.0):  # MAVLink: 1 arms, 0 disarms; anything else (NaN) is refused
                self.invalid += 1
                result = mavlink.MAV_RESULT_DENIED
            else:
                self.tick.set_armed(m.param1 == 1.0)
                result = mavlink.MAV_RESULT_ACCEPTED
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            result = self._set_mode(m)
        elif c == mavlink.MAV_CMD_DO_SET_STANDARD_MODE:
            result = self._set_standard_mode(m)
        elif c == mavlink.MAV_CMD_DO_ORBIT:
            result = self._orbit(m)
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg = self._message(int(m.param1), m.param2) if math.isfinite(m.param1) else None
            result = mavlink.MAV_RESULT_ACCEPTED if msg else mavlink.MAV_RESULT_DENIED
            extra = msg or []
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(m.param1, m.param2)
        elif c == mavlink.MAV_CMD_GET_HOME_POSITION:
            extra, result = self._message(mavlink.MAVLINK_MSG_ID_HOME_POSITION), mavlink.MAV_RESULT_ACCEPTED
        elif c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra, result = [self._autopilot_version()], mavlink.MAV_RESULT_ACCEPTED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        return [link.command_ack_msg(self.mav, m, result)] + extra

    def _deny(self, text: str) -> int:
        self.tick.say(text, WARNING)
        return mavlink.MAV_RESULT_DENIED

    def _set_mode(self, m) -> int:
        """MAV_CMD_DO_SET_MODE: param1 the base mode (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED set), param2
        the custom mode. IDLE disarms; RHC_CIRCLE / LQR_CIRCLE choose the controller (and arm)."""
        if not (math.isfinite(m.param1) and int(m.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return self._deny("set mode: only custom modes (base mode with CUSTOM_MODE_ENABLED)")
        n = int(m.param2) if math.isfinite(m.param2) else -1
        mode = next((md for md in MODES if md[0] == n), None)
        if mode is None:
            return self._deny(f"set mode: no custom mode {m.param2:g}")
        return self._enter(mode)

    def _set_standard_mode(self, m) -> int:
        """MAV_CMD_DO_SET_STANDARD_MODE: param1 a MAV_STANDARD_MODE; only ORBIT (RHC_CIRCLE) is one."""
        n = int(m.param1) if math.isfinite(m.param1) else -1
        mode = next((md for md in MODES if md[3] == n and n != _STD), None)
        if mode is None:
            return self._deny(f"set standard mode: {m.param1:g} is not one of this vehicle's (ORBIT)")
        return self._enter(mode)

    def _enter(self, mode) -> int:
        if not mode[2]:
            return self._deny(f"set mode: {mode[1]} is not commandable")
        if mode[1] == "IDLE":
            self.tick.set_armed(False)
            return mavlink.MAV_RESULT_ACCEPTED
        ok, reason = self.commands.handle(
            "controller", f'{{"controller": "{"rhc" if mode[1] == "RHC_CIRCLE" else "lqr"}"}}'.encode())
        if not ok:
            return self._deny(f"set mode: {reason}")
        self.tick.set_armed(True)
        return mavlink.MAV_RESULT_ACCEPTED

    def _orbit(self, m) -> int:
        """MAV_CMD_DO_ORBIT: param1 radius (m; > 0 clockwise seen from above, which in LOCAL_NED is
        the paper's xi > 0), param2 tangential speed (m/s; NaN keeps the rate), params 5, 6 the
        centre (the floor's origin: 0 or NaN; in COMMAND_INT x, y 0 or INT32_MAX). The same circle
        command and check as Zenoh's."""
        radius, speed = m.param1, m.param2
        if m.get_type() == "COMMAND_INT":  # x, y are int32; INT32_MAX means "unset"
            centre = tuple(math.nan if v == _INT32_MAX else v for v in (m.x, m.y))
        else:
            centre = (m.param5, m.param6)
        if any(math.isfinite(v) and v != 0 for v in centre):
            return self._deny(f"orbit: the centre must be the floor's origin (0 or NaN), got {centre}")
        if not (math.isfinite(radius) and radius != 0.0):
            return self._deny(f"orbit: radius {radius} must be finite and non-zero")
        rho = abs(radius)
        xi = abs(self.tick.circle.xi) if not math.isfinite(speed) else abs(speed) / rho
        xi = math.copysign(xi, radius)
        ok, reason = self.commands.handle("circle", f'{{"rho": {rho!r}, "xi": {xi!r}}}'.encode())
        return mavlink.MAV_RESULT_ACCEPTED if ok else self._deny(f"orbit: {reason}")

    def _set_interval(self, msg_id, interval_us) -> int:
        if not (math.isfinite(msg_id) and int(msg_id) in STREAMS and math.isfinite(interval_us)):
            return self._deny(f"message interval: message {msg_id:g} is not one this vehicle streams")
        mid = int(msg_id)
        if interval_us < 0:
            self.periods[mid] = None  # -1: off
        elif interval_us == 0:
            self.periods[mid] = STREAMS[mid]  # 0: the default rate
        else:
            self.periods[mid] = max(0.01, interval_us * 1e-6)  # at most 100 Hz
        self._next[mid] = 0.0
        return mavlink.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ outgoing
    def heartbeat_due(self, now: float) -> bool:
        p = self.periods[mavlink.MAVLINK_MSG_ID_HEARTBEAT]
        return p is not None and now >= self._next[mavlink.MAVLINK_MSG_ID_HEARTBEAT]

    def heartbeat(self):
        return link.heartbeat_msg(self.mav, self.tick.armed, mode_of(self.tick))

    def _message(self, mid: int, index: float = 0.0) -> list:
        """The message ``mid`` now (a list: empty when it has nothing to say yet); ``index`` is
        MAV_CMD_REQUEST_MESSAGE's param2 (AVAILABLE_MODES: 0 all modes, k the k-th)."""
        tk, mav, home = self.tick, self.mav, self.cfg.home
        last = tk.last
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return [self.heartbeat()]
        if mid == mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES:
            k = int(index) if math.isfinite(index) else -1
            if not 0 <= k <= len(MODES):
                return []
            return [link.available_modes_msg(mav, len(MODES), i + 1, md[3], md[0], md[2], md[1])
                    for i, md in enumerate(MODES) if k in (0, i + 1)]
        if mid == mavlink.MAVLINK_MSG_ID_CURRENT_MODE:
            mode = mode_of(tk)
            std = next(md[3] for md in MODES if md[0] == mode)
            return [link.current_mode_msg(mav, std, mode, intended_mode(tk))]
        if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            return [link.sys_status_msg(mav, camera_ok=last is not None and not tk.stale)]
        if mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return [link.extended_sys_state_msg(mav, tk.armed)]
        if mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return [link.home_position_msg(mav, home)]
        if mid == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            return [link.gps_global_origin_msg(mav, home)]
        if last is None:
            return []
        if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return link.position_msgs(mav, last.time_usec, last.X)[:1]
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            return link.position_msgs(mav, last.time_usec, last.X)[1:]
        if mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return [link.global_position_msg(mav, last.time_usec, last.X, home)]
        return []

    def _autopilot_version(self):
        return link.autopilot_version_msg(self.mav, self.cfg.sysid)

    def periodic(self, now: float) -> list:
        """The telemetry due at wall time ``now`` (s), each message at its own period."""
        out = []
        mode = mode_of(self.tick)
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


def _param_name(raw) -> str:
    """A PARAM_* message's ``param_id`` as text (pymavlink gives str or bytes, NUL-padded)."""
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()
