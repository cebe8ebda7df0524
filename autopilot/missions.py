"""The MAVLink mission protocol, both types: the geofence and the mission of circles (upload,
download, clear).

No sockets and no clock (:class:`~rhcflight.autopilot.gcs.GcsHandler` feeds it the MISSION_*
messages of its GCS and API ports and sends what it returns). ``MAV_MISSION_TYPE_FENCE`` items
are keep-outs and the inclusion circle (docs/fences.md); an upload, once complete, replaces the
flight's whole fence set through the one command layer
(:meth:`~rhcflight.autopilot.commands.CommandHandler.fence_change`: the same rule as ``cmd/fence``)
and is answered by MISSION_ACK when the control loop has applied it or refused it.

Items (``MISSION_ITEM_INT``; the float ``MISSION_ITEM`` the same):

- ``MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION`` (a keep-out) and ``_INCLUSION`` (the inclusion circle,
  at most one): ``param1`` the radius, m; the centre in ``MAV_FRAME_LOCAL_NED`` (``x``, ``y``
  north and east of the floor's origin, m; ``x 1e4`` in the INT message, as MAVLink says) or in
  a global frame (latitude and longitude, ``1e7`` degrees in the INT message), taken to the floor
  through home (flat earth: the floor is 6 m across). A download gives them in MAV_FRAME_GLOBAL.
- anything else (polygon vertices, a return point): ``MAV_MISSION_UNSUPPORTED``.

``MAV_MISSION_TYPE_MISSION`` items are the circles of common/mission.py (LOITER_TURNS,
LOITER_TIME, LOITER_UNLIM about the floor's origin, DO_CHANGE_SPEED, item 0 a home waypoint), the
centre in the same frames. An upload, once complete, is checked whole (each item's rules, then
each leg's circle by ``cmd/circle``'s: :meth:`~rhcflight.autopilot.commands.CommandHandler.mission_change`)
and answered by MISSION_ACK: ACCEPTED once the control loop holds it, else the MAV_MISSION_RESULT
of the first item refused (INVALID_PARAM3 for a circle the floor, the trim or a fence forbids),
the reason said in STATUSTEXT. A download gives the items back as they came. Rally points: an
upload or list is answered UNSUPPORTED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rhcflight.common import link
from rhcflight.common.fences import MAX_FENCES, clearances
from rhcflight.common.link import mavlink
from rhcflight.common.mission import (ACTIVE, COMPLETE, DO_CHANGE_SPEED, IDLE, MAX_ITEMS, PAUSED, MissionItem,
                                     MissionItemError)

__all__ = ["MissionProtocol", "FenceItem", "floor_xy", "geofence_state", "submit_fences", "submit_mission", "item_to_mission"]

_EXCLUSION, _INCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
_LOCAL = (mavlink.MAV_FRAME_LOCAL_NED,)
_GLOBAL = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
           mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
           mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
_EARTH_R = 6378137.0
#: MISSION_CURRENT's mission_state of each mission state (common/mission.py); no mission: NO_MISSION.
_MISSION_STATE = {IDLE: mavlink.MISSION_STATE_NOT_STARTED, ACTIVE: mavlink.MISSION_STATE_ACTIVE,
                  PAUSED: mavlink.MISSION_STATE_PAUSED, COMPLETE: mavlink.MISSION_STATE_COMPLETE}


@dataclass(frozen=True)
class FenceItem:
    """One fence item: ``(x, y, radius)`` in the floor frame, m, and whether it is the inclusion."""

    x: float
    y: float
    radius: float
    inclusion: bool


class MissionError(ValueError):
    """An item refused: ``result`` is the MAV_MISSION_RESULT to answer."""

    def __init__(self, result: int, text: str):
        super().__init__(text)
        self.result = result


def floor_xy(frame: int, x: float, y: float, home, is_int: bool) -> tuple[float, float] | None:
    """A position given in MAVLink ``frame`` as the floor frame's (x, y), m; None for a frame that
    is neither LOCAL_NED (m; 1e-4 m in an INT message) nor a global one (degrees; 1e-7 degrees in an
    INT message), turned from WGS-84 about ``home`` on a flat earth."""
    if frame in _LOCAL:
        return (x * 1e-4, y * 1e-4) if is_int else (x, y)
    if frame in _GLOBAL:
        lat, lon = (x * 1e-7, y * 1e-7) if is_int else (x, y)
        return (math.radians(lat - home[0]) * _EARTH_R,
                math.radians(lon - home[1]) * _EARTH_R * math.cos(math.radians(home[0])))
    return None


def _floor_xy(m, home, what: str) -> tuple[float, float, tuple]:
    """An item's position in the floor frame (m) and ``(frame, x, y)`` as given (m or degrees)."""
    is_int = m.get_type() == "MISSION_ITEM_INT"
    xy = floor_xy(m.frame, m.x, m.y, home, is_int)
    if xy is None:
        raise MissionError(mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                           f"{what} {m.seq}: frame {m.frame} (LOCAL_NED or a global frame)")
    scale = (1e-7 if m.frame in _GLOBAL else 1e-4) if is_int else 1.0
    return float(xy[0]), float(xy[1]), (m.frame, float(m.x * scale), float(m.y * scale))


def item_to_mission(m, home) -> MissionItem:
    """The :class:`~rhcflight.common.mission.MissionItem` of a MISSION_ITEM(_INT) of the mission
    type (its centre in the floor frame; a DO item's position is not one)."""
    if m.command == DO_CHANGE_SPEED:
        x, y, raw = 0.0, 0.0, (m.frame, 0.0, 0.0)  # a DO item's x, y mean nothing
    else:
        x, y, raw = _floor_xy(m, home, "mission item")
    p = [_decimal(v) for v in (m.param1, m.param2, m.param3, m.param4)]
    return MissionItem(m.seq, m.command, *p, x, y, float(m.z), m.frame, raw)


def _decimal(v: float) -> float:
    """A float32 parameter as the decimal a ground station wrote (1.7, not 1.7000000476837158:
    the shortest decimal that is the same float32)."""
    return float(str(np.float32(v)))


def item_to_fence(m, home) -> FenceItem:
    """The :class:`FenceItem` of a MISSION_ITEM(_INT), or :class:`MissionError`."""
    if m.command not in (_EXCLUSION, _INCLUSION):
        raise MissionError(mavlink.MAV_MISSION_UNSUPPORTED,
                           f"fence item {m.seq}: command {m.command} is not a fence circle (5003 inclusion, "
                           f"5004 exclusion: polygons and return points are not supported)")
    x, y, _ = _floor_xy(m, home, "fence item")
    r = float(m.param1)
    if not (math.isfinite(r) and r > 0.0 and math.isfinite(x) and math.isfinite(y)):
        raise MissionError(mavlink.MAV_MISSION_INVALID_PARAM1, f"fence item {m.seq}: radius={r:g} m must be > 0")
    return FenceItem(float(x), float(y), r, m.command == _INCLUSION)


def fences_of(items: list[FenceItem]) -> tuple[tuple, tuple | None]:
    """``(keepouts, inclusion)`` of a fence upload, or :class:`MissionError`."""
    inc = [i for i in items if i.inclusion]
    if len(inc) > 1:
        raise MissionError(mavlink.MAV_MISSION_NO_SPACE, f"{len(inc)} inclusion circles: at most one")
    keep = tuple((i.x, i.y, i.radius) for i in items if not i.inclusion)
    if len(keep) > MAX_FENCES:
        raise MissionError(mavlink.MAV_MISSION_NO_SPACE, f"{len(keep)} keep-outs: at most {MAX_FENCES}")
    return keep, ((inc[0].x, inc[0].y, inc[0].radius) if inc else None)


def geofence_state(settings, X) -> tuple[bool, bool]:
    """``(fenced, breached)``: the flight has fences; the vehicle at ``X`` (x, y first; None:
    unknown) is inside a keep-out or outside the inclusion circle (SYS_STATUS's geofence bits)."""
    fenced = bool(settings.keepouts) or settings.inclusion is not None
    return fenced, fenced and X is not None and bool(
        (clearances(X[0], X[1], settings.keepouts, settings.inclusion) < 0.0).any())


def submit_fences(commands, view, submit, warn, keepouts, inclusion, done) -> None:
    """A complete fence upload (or clear) through the command layer
    (:meth:`~rhcflight.autopilot.commands.CommandHandler.fence_change`, ``submit(change, done)`` as
    the GCS handler's); ``done`` gets the MAV_MISSION_RESULT once the control loop applied it
    (DENIED with the reason given to ``warn``)."""
    from .commands import CommandError

    try:
        change = commands.fence_change(keepouts, inclusion, view, "fence upload")
    except CommandError as exc:
        commands.reject(str(exc))
        warn(str(exc))
        done(mavlink.MAV_MISSION_DENIED)
        return
    _submit_upload(change, submit, warn, "fence upload", done)


def submit_mission(commands, view, submit, warn, items, done) -> None:
    """A complete mission upload (or clear, no items) through the command layer; ``done`` gets the
    MAV_MISSION_RESULT once the control loop holds it (the first item refused's, its reason given
    to ``warn``)."""
    try:
        change = commands.mission_change(items, view)
    except MissionItemError as exc:
        warn(f"mission upload: {exc}")
        done(getattr(mavlink, f"MAV_MISSION_{exc.result}"))
        return
    _submit_upload(change, submit, warn, "mission upload", done)


def _submit_upload(change, submit, warn, what: str, done) -> None:
    """A validated upload's change to the control loop; ``done`` gets ACCEPTED once applied, else
    DENIED with the reason given to ``warn``."""
    def applied(ok, body):
        if not ok:
            warn(f"{what}: {body}")
        done(mavlink.MAV_MISSION_ACCEPTED if ok else mavlink.MAV_MISSION_DENIED)

    submit(change, applied)


class MissionProtocol:
    """One ground station's mission transactions (MAVLink's mission protocol, both directions,
    both types: fences and the mission).

    Parameters
    ----------
    mav : the link's encoder
    home : (lat, lon, alt)
        The floor's origin, for global frames.
    commands : CommandHandler
        The command layer an upload goes through (:func:`submit_fences`, :func:`submit_mission`).
    view : callable
        ``view()``: the flight now (its fences and mission: a download, the progress).
    submit : callable
        ``submit(change, done)``: have the control loop apply a change (the GCS handler's).
    warn : callable
        ``warn(text)``: say a refusal's reason to the operator.
    """

    def __init__(self, mav, home, commands, view, submit, warn):
        self.mav, self.home = mav, home
        self._commands, self._view, self._submit_change, self._warn = commands, view, submit, warn
        self._upload: list | None = None  # the items received of an upload under way
        self._type = mavlink.MAV_MISSION_TYPE_FENCE  # its mission type
        self._count = 0
        self.refused = 0  # uploads refused (an item, the set, the feasibility rule)
        self._reached_sent = 0  # MISSION_ITEM_REACHED sent of the mission held
        self._mission_seen = None  # its items, to know a new one
        self._current_sent = None  # its (current item, state) last seen
        # FENCE_STATUS: inside a fence now, how many entries, the last one's time (the flight's ms)
        self._breached, self._breaches, self._breach_ms = False, 0, 0

    def handle(self, m, send) -> None:
        """A MISSION_* message from the ground station; replies through ``send``."""
        typ, mtype = m.get_type(), getattr(m, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION)
        ack = lambda result: send(self.mav.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(), result, mtype))
        if mtype not in (mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_MISSION):
            if typ in ("MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_REQUEST_LIST"):
                ack(mavlink.MAV_MISSION_UNSUPPORTED)  # rally points
            return
        fence = mtype == mavlink.MAV_MISSION_TYPE_FENCE
        if typ == "MISSION_REQUEST_LIST":
            send(self.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), len(self._items(fence)), mtype))
        elif typ in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self._items(fence)
            if 0 <= m.seq < len(items):
                send(self._item_msg(m, items[m.seq], typ == "MISSION_REQUEST_INT", fence))
            else:
                ack(mavlink.MAV_MISSION_INVALID_SEQUENCE)
        elif typ == "MISSION_COUNT":
            if m.count == 0:
                self._submit([], ack, fence)
            elif m.count > (MAX_FENCES + 1 if fence else MAX_ITEMS):
                self.refused += 1
                ack(mavlink.MAV_MISSION_NO_SPACE)
            else:
                self._upload, self._count, self._type = [], m.count, mtype
                send(self._request(m, 0))
        elif typ in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if mtype == self._type:
                self._item(m, send, ack)
        elif typ == "MISSION_CLEAR_ALL":
            self._submit([], ack, fence)

    # ------------------------------------------------------------------ upload
    def _request(self, m, seq: int):
        return self.mav.mission_request_int_encode(m.get_srcSystem(), m.get_srcComponent(), seq, self._type)

    def _item(self, m, send, ack) -> None:
        if self._upload is None:
            return  # no upload under way: a late duplicate
        if m.seq != len(self._upload):
            if m.seq < len(self._upload):
                return  # a repeat of one we have: our next request stands
            self._upload, self.refused = None, self.refused + 1
            ack(mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        fence = self._type == mavlink.MAV_MISSION_TYPE_FENCE
        try:
            self._upload.append(item_to_fence(m, self.home) if fence else item_to_mission(m, self.home))
        except MissionError as exc:
            self._upload, self.refused = None, self.refused + 1
            ack(exc.result)
            return
        if len(self._upload) < self._count:
            send(self._request(m, len(self._upload)))
        else:
            items, self._upload = self._upload, None
            self._submit(items, ack, fence)

    def _submit(self, items: list, ack, fence: bool) -> None:
        def done(result: int) -> None:
            self.refused += result != mavlink.MAV_MISSION_ACCEPTED
            ack(result)

        if not fence:
            submit_mission(self._commands, self._view(), self._submit_change, self._warn, items, done)
            return
        try:
            keepouts, inclusion = fences_of(items)
        except MissionError as exc:
            self.refused += 1
            ack(exc.result)
            return
        submit_fences(self._commands, self._view(), self._submit_change, self._warn, keepouts, inclusion, done)

    # ------------------------------------------------------------------ download
    def _items(self, fence: bool) -> list:
        v = self._view()
        if not fence:
            return list(v.mission.items) if v.mission is not None else []
        st = v.settings
        items = [FenceItem(x, y, r, False) for x, y, r in st.keepouts]
        if st.inclusion is not None:
            items.append(FenceItem(*st.inclusion, True))
        return items

    def _item_msg(self, m, it, as_int: bool, fence: bool):
        """An item as we hold it. A fence circle in MAV_FRAME_GLOBAL through home (latitude and
        longitude; 1e7 degrees in the INT message): the frame every ground station reads a fence
        circle in (MAVProxy scales a fence circle's x, y by 1e7 whatever the frame). A mission
        item as it came (its frame; a ``cmd/mission`` leg's in LOCAL_NED at the origin)."""
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        if fence:
            lat, lon = link.local_to_global(self.home, it.x, it.y)
            frame, cmd, p, gx, gy, z = (mavlink.MAV_FRAME_GLOBAL, _INCLUSION if it.inclusion else _EXCLUSION,
                                        (it.radius, 0.0, 0.0, 0.0), lat, lon, 0.0)
        else:
            frame, gx, gy = it.raw if it.raw is not None else (mavlink.MAV_FRAME_LOCAL_NED, 0.0, 0.0)
            cmd, p, z = it.command, (it.param1, it.param2, it.param3, it.param4), it.z
        mtype = mavlink.MAV_MISSION_TYPE_FENCE if fence else mavlink.MAV_MISSION_TYPE_MISSION
        args = (sysid, compid, m.seq, frame, cmd, 0, 1, *p)
        if as_int:
            scale = 1e7 if frame in _GLOBAL else 1e4
            return self.mav.mission_item_int_encode(*args, int(round(gx * scale)), int(round(gy * scale)), z, mtype)
        return self.mav.mission_item_encode(*args, gx, gy, z, mtype)

    # ------------------------------------------------------------------ progress
    def check_control(self, action: str, item) -> str | None:
        """Why MISSION_START / DO_SET_MISSION_CURRENT / the MISSION mode (``action``, from
        ``item``; None: the leg it is on) cannot be done now, or None."""
        mission = self._view().mission
        if mission is None:
            return f"mission {action}: no mission is held (upload one: wp load, mission_raw)"
        if item is None:
            return None
        if not (math.isfinite(item) and item >= 0 and item == int(item)):
            return f"mission {action}: item {item} is not an item number"
        if not any(leg.item >= item for leg in mission.legs):
            return (f"mission {action}: no leg at or after item {int(item)} (items 0-{len(mission.items) - 1}, "
                    f"the last leg item {mission.legs[-1].item})")
        return None

    def current_msg(self, in_mission: bool):
        """MISSION_CURRENT now (``in_mission``: the vehicle is in the MISSION mode)."""
        ms = self._view().mission
        if ms is None:
            return self.mav.mission_current_encode(0, 0, mavlink.MISSION_STATE_NO_MISSION, 0)
        return self.mav.mission_current_encode(ms.current, len(ms.items), _MISSION_STATE[ms.state],
                                               1 if in_mission else 2)

    def fence_status_msg(self) -> list:
        """FENCE_STATUS when the flight has fences: breached (the vehicle inside a keep-out or out
        of the inclusion circle, as SYS_STATUS), the entries counted and the last one's time
        (the flight's ms), ``FENCE_MITIGATE_NONE`` (the RHC plans around fences; inside one it
        does nothing else)."""
        v = self._view()
        fenced, _ = geofence_state(v.settings, v.X)
        if not fenced:
            return []
        kind = mavlink.FENCE_BREACH_BOUNDARY if self._breached else mavlink.FENCE_BREACH_NONE
        return [self.mav.fence_status_encode(int(self._breached), min(self._breaches, 65535), kind,
                                             self._breach_ms & 0xFFFFFFFF, mavlink.FENCE_MITIGATE_NONE)]

    def progress(self) -> tuple[list, bool]:
        """``(MISSION_ITEM_REACHED for each item reached since the last call, MISSION_CURRENT due
        at once)``: due when the mission is new, its leg or state changed, or an item was reached.
        Each call also watches the fences (an entry counted for FENCE_STATUS)."""
        v = self._view()
        _, breached = geofence_state(v.settings, v.X)
        if breached and not self._breached:
            self._breaches += 1
            self._breach_ms = int((v.time_usec or 0) // 1000)
        self._breached = breached
        ms = v.mission
        items = ms.items if ms is not None else None
        due = False
        if items is not self._mission_seen and items != self._mission_seen:
            self._mission_seen, self._reached_sent, due = items, 0, True
        current = None if ms is None else (ms.current, ms.state)
        if current != self._current_sent:  # a new leg, a start, a pause: said at once
            self._current_sent, due = current, True
        if ms is None or len(ms.reached) <= self._reached_sent:
            return [], due
        out = [self.mav.mission_item_reached_encode(seq) for seq in ms.reached[self._reached_sent:]]
        self._reached_sent = len(ms.reached)
        return out, True
