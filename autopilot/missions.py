"""The MAVLink mission protocol for the geofence: upload, download and clear of the flight's fences.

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

The ``MAV_MISSION_TYPE_MISSION`` type (a sequence of circles) is not built: a list has no items
and an upload is refused ``MAV_MISSION_UNSUPPORTED``, so a ground station says so instead of
waiting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rhcflight.common import link
from rhcflight.common.fences import MAX_FENCES, clearances
from rhcflight.common.link import mavlink

__all__ = ["MissionProtocol", "FenceItem", "geofence_state", "submit_fences"]

_EXCLUSION, _INCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
_LOCAL = (mavlink.MAV_FRAME_LOCAL_NED,)
_GLOBAL = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
           mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
           mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
_EARTH_R = 6378137.0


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


def item_to_fence(m, home) -> FenceItem:
    """The :class:`FenceItem` of a MISSION_ITEM(_INT), or :class:`MissionError`."""
    if m.command not in (_EXCLUSION, _INCLUSION):
        raise MissionError(mavlink.MAV_MISSION_UNSUPPORTED,
                           f"fence item {m.seq}: command {m.command} is not a fence circle (5003 inclusion, "
                           f"5004 exclusion: polygons and return points are not supported)")
    is_int = m.get_type() == "MISSION_ITEM_INT"
    if m.frame in _LOCAL:
        x, y = (m.x * 1e-4, m.y * 1e-4) if is_int else (m.x, m.y)
    elif m.frame in _GLOBAL:
        lat, lon = (m.x * 1e-7, m.y * 1e-7) if is_int else (m.x, m.y)
        x = math.radians(lat - home[0]) * _EARTH_R
        y = math.radians(lon - home[1]) * _EARTH_R * math.cos(math.radians(home[0]))
    else:
        raise MissionError(mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
                           f"fence item {m.seq}: frame {m.frame} (LOCAL_NED or a global frame)")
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

    def applied(ok, body):
        if not ok:
            warn(f"fence upload: {body}")
        done(mavlink.MAV_MISSION_ACCEPTED if ok else mavlink.MAV_MISSION_DENIED)

    submit(change, applied)


class MissionProtocol:
    """One ground station's mission transactions (MAVLink's mission protocol, both directions).

    Parameters
    ----------
    mav : the link's encoder
    home : (lat, lon, alt)
        The floor's origin, for global frames.
    fence_change : callable
        ``fence_change(keepouts, inclusion, done)``: submit the new fences; ``done(result, text)``
        with a MAV_MISSION_RESULT once applied or refused.
    settings : callable
        ``settings()``: the flight's settings now (their fences, for a download).
    """

    def __init__(self, mav, home, fence_change, settings):
        self.mav, self.home = mav, home
        self._fence_change, self._settings = fence_change, settings
        self._upload: list | None = None  # the items received of an upload under way
        self._count = 0
        self.refused = 0  # uploads refused (an item, the set, the feasibility rule)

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
            send(self.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(),
                                               len(self._items()) if fence else 0, mtype))
        elif typ in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self._items() if fence else []
            if 0 <= m.seq < len(items):
                send(self._item_msg(m, items[m.seq], typ == "MISSION_REQUEST_INT"))
            else:
                ack(mavlink.MAV_MISSION_INVALID_SEQUENCE)
        elif typ == "MISSION_COUNT":
            if not fence:
                ack(mavlink.MAV_MISSION_UNSUPPORTED)  # circles as a mission: not built (module notes)
            elif m.count == 0:
                self._submit([], ack)
            elif m.count > MAX_FENCES + 1:
                self.refused += 1
                ack(mavlink.MAV_MISSION_NO_SPACE)
            else:
                self._upload, self._count = [], m.count
                send(self._request(m, 0))
        elif typ in ("MISSION_ITEM_INT", "MISSION_ITEM") and fence:
            self._item(m, send, ack)
        elif typ == "MISSION_CLEAR_ALL":
            self._submit([], ack) if fence else ack(mavlink.MAV_MISSION_ACCEPTED)

    # ------------------------------------------------------------------ upload
    def _request(self, m, seq: int):
        return self.mav.mission_request_int_encode(m.get_srcSystem(), m.get_srcComponent(), seq,
                                                   mavlink.MAV_MISSION_TYPE_FENCE)

    def _item(self, m, send, ack) -> None:
        if self._upload is None:
            return  # no upload under way: a late duplicate
        if m.seq != len(self._upload):
            if m.seq < len(self._upload):
                return  # a repeat of one we have: our next request stands
            self._upload, self.refused = None, self.refused + 1
            ack(mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        try:
            self._upload.append(item_to_fence(m, self.home))
        except MissionError as exc:
            self._upload, self.refused = None, self.refused + 1
            ack(exc.result)
            return
        if len(self._upload) < self._count:
            send(self._request(m, len(self._upload)))
        else:
            items, self._upload = self._upload, None
            self._submit(items, ack)

    def _submit(self, items: list, ack) -> None:
        try:
            keepouts, inclusion = fences_of(items)
        except MissionError as exc:
            self.refused += 1
            ack(exc.result)
            return

        def done(result: int) -> None:
            self.refused += result != mavlink.MAV_MISSION_ACCEPTED
            ack(result)

        self._fence_change(keepouts, inclusion, done)

    # ------------------------------------------------------------------ download
    def _items(self) -> list[FenceItem]:
        st = self._settings()
        keepouts, inclusion = st.keepouts, st.inclusion
        items = [FenceItem(x, y, r, False) for x, y, r in keepouts]
        if inclusion is not None:
            items.append(FenceItem(*inclusion, True))
        return items

    def _item_msg(self, m, it: FenceItem, as_int: bool):
        """An item as we hold it, in MAV_FRAME_GLOBAL through home (latitude and longitude; 1e7
        degrees in the INT message): the frame every ground station reads a fence circle in
        (MAVProxy scales a fence circle's x, y by 1e7 whatever the frame)."""
        cmd = _INCLUSION if it.inclusion else _EXCLUSION
        lat, lon = link.local_to_global(self.home, it.x, it.y)
        args = (m.get_srcSystem(), m.get_srcComponent(), m.seq, mavlink.MAV_FRAME_GLOBAL, cmd, 0, 1,
                it.radius, 0.0, 0.0, 0.0)
        if as_int:
            return self.mav.mission_item_int_encode(*args, int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0,
                                                    mavlink.MAV_MISSION_TYPE_FENCE)
        return self.mav.mission_item_encode(*args, lat, lon, 0.0, mavlink.MAV_MISSION_TYPE_FENCE)
