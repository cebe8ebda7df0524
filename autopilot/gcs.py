"""The ground-station side of the autopilot over MAVLink: commands answered, telemetry due.

No sockets and no clock: :class:`GcsHandler` takes decoded MAVLink messages and the time, and
returns the messages to send (built with :mod:`rhcflight.autopilot.link`'s encoders); the process
shell moves them over UDP. Arming goes through :meth:`ControllerTick.set_armed`, the one switch
the Zenoh commands use too.
"""

from __future__ import annotations

from . import link
from .config import GcsConfig
from .link import mavlink
from .tick import ControllerTick

__all__ = ["GcsHandler", "HEARTBEAT_PERIOD_S", "POSITION_PERIOD_S"]

#: HEARTBEAT and SYS_STATUS period (MAVLink's 1 Hz), wall s.
HEARTBEAT_PERIOD_S = 1.0
#: LOCAL_POSITION_NED and ATTITUDE period, wall s.
POSITION_PERIOD_S = 0.1


class GcsHandler:
    """COMMAND_LONG arm/disarm answered with COMMAND_ACK (anything else UNSUPPORTED); periodic
    HEARTBEAT, SYS_STATUS, LOCAL_POSITION_NED and ATTITUDE.

    Parameters
    ----------
    cfg : GcsConfig
    tick : ControllerTick
        The flight whose arming and state this handler serves.
    mav : pymavlink MAVLink
        The encoder of the link the messages go out on (its system and component ids).
    """

    def __init__(self, cfg: GcsConfig, tick: ControllerTick, mav):
        self.cfg, self.tick, self.mav = cfg, tick, mav
        self.invalid = 0  # commands refused as malformed (a NaN arm parameter, ...)
        self._hb_next = 0.0
        self._pos_next = 0.0

    def for_us(self, m) -> bool:
        """A COMMAND_LONG addressed to this system (or broadcast)."""
        return m.get_type() == "COMMAND_LONG" and m.target_system in (0, self.cfg.sysid)

    def command(self, m):
        """The COMMAND_ACK answering one COMMAND_LONG (acted on when accepted)."""
        if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if m.param1 not in (0.0, 1.0):  # MAVLink: 1 arms, 0 disarms; anything else (NaN) is refused
                self.invalid += 1
                result = mavlink.MAV_RESULT_DENIED
            else:
                self.tick.set_armed(m.param1 == 1.0)
                result = mavlink.MAV_RESULT_ACCEPTED
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        return link.command_ack_msg(self.mav, m, result)

    def handle(self, msgs) -> list:
        """The replies to a batch received on the GCS port (only commands for us are answered)."""
        return [self.command(m) for m in msgs if self.for_us(m)]

    def heartbeat_due(self, now: float) -> bool:
        return now >= self._hb_next

    def periodic(self, now: float) -> list:
        """The telemetry due at wall time ``now`` (s)."""
        out = []
        if now >= self._hb_next:
            out += [link.heartbeat_msg(self.mav, self.tick.armed), link.sys_status_msg(self.mav)]
            self._hb_next = now + HEARTBEAT_PERIOD_S
        last = self.tick.last
        if now >= self._pos_next and last is not None:
            out += link.position_msgs(self.mav, last.time_usec, last.X)
            self._pos_next = now + POSITION_PERIOD_S
        return out
