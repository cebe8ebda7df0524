"""Missions: circles flown one after another, their sequencing and each leg's record (issue 26).

Pure. A mission is a sequence of items, numbered as MAVLink numbers them (``seq``); the items
that fly are loiters about the floor's origin (this vehicle's circles), the others change what
the next loiters fly:

- ``LOITER_TURNS`` (``param1`` turns, ``param3`` radius), ``LOITER_TIME`` (``param1`` s,
  ``param3`` radius), ``LOITER_UNLIM`` (``param3`` radius: the mission's last leg, flown for
  good): a leg, the circle of radius ``|param3|`` flown clockwise seen from above (``xi > 0``,
  as MAV_CMD_DO_ORBIT) when ``param3 > 0``, counter-clockwise when negative (MAVLink's rule);
- ``DO_CHANGE_SPEED`` (``param2`` the speed, m/s; -1 no change): the legs after it fly at that
  speed, ``|xi| = v / rho`` (before any: at the rate of the circle flown when the mission was
  given);
- ``NAV_WAYPOINT`` at the floor's origin as item 0 only: ArduPilot's home item, which ground
  stations put first (MAVProxy's ``wp load`` sends the file's item 0 as is); it flies nothing.

A leg's turns or time count from when the vehicle reaches its circle (the tracking error below
:data:`~rhcflight.common.summary.CONVERGED_TOL` for :data:`REACH_DWELL_S`), as PX4 and ArduPilot
count a loiter's from arrival; the next leg's circle is then commanded as ``cmd/circle`` commands
one (the reference point keeps its phase). After the last leg the vehicle flies on its circle.

References
----------
MAVLink mission protocol, https://mavlink.io/en/services/mission.html; MAV_CMD_NAV_LOITER_TURNS,
MAV_CMD_NAV_LOITER_TIME, MAV_CMD_DO_CHANGE_SPEED in MAVLink's common.xml.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .reference import tracking_error
from .summary import CONVERGED_TOL, TrackingStats

__all__ = ["MissionItem", "Leg", "Mission", "MissionView", "MissionItemError", "MissionRun", "legs_of", "leg_items",
           "legs_from_data", "mission_from_legs", "NAV_WAYPOINT", "LOITER_UNLIM", "LOITER_TURNS", "LOITER_TIME",
           "DO_CHANGE_SPEED", "MAX_ITEMS", "REACH_DWELL_S", "CENTRE_TOL_M", "IDLE", "ACTIVE", "PAUSED", "COMPLETE"]

#: MAVLink's MAV_CMD values of the items a mission may hold (tested equal to pymavlink's).
NAV_WAYPOINT, LOITER_UNLIM, LOITER_TURNS, LOITER_TIME, DO_CHANGE_SPEED = 16, 17, 18, 19, 178
_LEGS = (LOITER_UNLIM, LOITER_TURNS, LOITER_TIME)
#: Most items a mission holds (a ground station is told NO_SPACE beyond).
MAX_ITEMS = 64
#: The tracking error stays below the convergence tolerance this long (simulated s) for a leg's
#: circle to count as reached: a single tick below it, in a transient, is not arrival.
REACH_DWELL_S = 0.5
#: A loiter's centre must be the floor's origin within this (m): the vehicle's circles are about it.
CENTRE_TOL_M = 0.05
#: The mission's states (MAVLink's MISSION_STATE names).
IDLE, ACTIVE, PAUSED, COMPLETE = "not_started", "active", "paused", "complete"


class MissionItemError(ValueError):
    """An item refused at upload: ``result`` names the MAV_MISSION_RESULT (``"INVALID_PARAM1"``,
    ``"UNSUPPORTED"``, ...) a ground station is answered, the message says why."""

    def __init__(self, result: str, text: str, item: int | None = None):
        super().__init__(text if item is None else f"mission item {item}: {text}")
        self.result, self.reason, self.item = result, text, item


@dataclass(frozen=True)
class MissionItem:
    """One mission item as a ground station gave it (MAVLink's MISSION_ITEM_INT fields), the
    centre already in the floor frame: ``x``, ``y`` north and east of the floor's origin, m. Kept
    so that a download gives back what was uploaded (``raw``: the item's own ``frame``, ``x``,
    ``y`` as received)."""

    seq: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    frame: int = 1  # MAV_FRAME_LOCAL_NED
    raw: tuple | None = None  # (frame, x, y) as received over MAVLink (download them back); None: local


@dataclass(frozen=True)
class Leg:
    """One circle of a mission: the item that gives it, radius ``rho`` (m), rate ``xi`` (rad/s,
    signed: the direction), and how long it is flown once reached (``turns`` of the reference,
    or ``time_s``; neither: for good)."""

    item: int
    rho: float
    xi: float
    turns: float | None = None
    time_s: float | None = None

    @property
    def hold_s(self) -> float:
        """Simulated s the leg is flown once its circle is reached (inf: for good)."""
        if self.turns is not None:
            return 2.0 * math.pi * self.turns / abs(self.xi)
        return self.time_s if self.time_s is not None else math.inf

    def describe(self) -> str:
        way = f"{self.turns:g} turns" if self.turns is not None else (
            f"{self.time_s:g} s" if self.time_s is not None else "for good")
        return f"item {self.item}: rho={self.rho:g} m xi={self.xi:g} rad/s, {way}"


@dataclass(frozen=True)
class Mission:
    """The items as given and the legs they fly (:func:`legs_of`)."""

    items: tuple[MissionItem, ...]
    legs: tuple[Leg, ...]

    def leg_at(self, seq: int) -> int | None:
        """The index of the first leg at or after item ``seq`` (None: none is)."""
        return next((i for i, leg in enumerate(self.legs) if leg.item >= seq), None)


def _finite(v: float, what: str, result: str, seq: int) -> float:
    if not math.isfinite(v):
        raise MissionItemError(result, f"{what}={v} is not finite", seq)
    return float(v)


def legs_of(items, xi_now: float) -> tuple[Leg, ...]:
    """The legs a mission's ``items`` fly (see the module notes), each item checked on its own:
    :class:`MissionItemError` naming the item, the value and the rule. ``xi_now``: the rate of the
    circle flown now (the legs' before any speed item). The circles' feasibility (the floor, the
    trim, the fences, the parameters' ranges) is the command layer's to check, leg by leg."""
    if len(items) > MAX_ITEMS:
        raise MissionItemError("NO_SPACE", f"{len(items)} mission items: at most {MAX_ITEMS}")
    legs: list[Leg] = []
    speed: float | None = None  # m/s, from a DO_CHANGE_SPEED
    for k, it in enumerate(items):
        seq = it.seq
        if seq != k:
            raise MissionItemError("INVALID_SEQUENCE", f"expected item {k}", seq)
        if legs and legs[-1].turns is None and legs[-1].time_s is None:
            raise MissionItemError("INVALID", f"follows LOITER_UNLIM (item {legs[-1].item}), which never ends", seq)
        if it.command == DO_CHANGE_SPEED:
            v = _finite(it.param2, "speed (param2)", "INVALID_PARAM2", seq)
            if v == -1.0:
                continue  # MAVLink: -1 is "no change"
            if not v > 0.0:
                raise MissionItemError("INVALID_PARAM2", f"speed (param2) = {v:g} m/s must be > 0 (-1: no change)", seq)
            speed = v
            continue
        if it.command == NAV_WAYPOINT and k == 0:
            _check_centre(it)
            continue  # ArduPilot's home item
        if it.command not in _LEGS:
            raise MissionItemError("UNSUPPORTED", f"command {it.command} is not one this vehicle flies "
                                   f"(circles about the floor's origin: LOITER_TURNS 18, LOITER_TIME 19, "
                                   f"LOITER_UNLIM 17, DO_CHANGE_SPEED 178; NAV_WAYPOINT 16 as item 0, home)", seq)
        _check_centre(it)
        radius = _finite(it.param3, "radius (param3)", "INVALID_PARAM3", seq)
        if radius == 0.0:
            raise MissionItemError("INVALID_PARAM3", "radius (param3) = 0 m: it must be non-zero "
                                   "(> 0 clockwise, < 0 counter-clockwise)", seq)
        rho = abs(radius)
        rate = speed / rho if speed is not None else abs(xi_now)
        xi = math.copysign(rate, radius)
        turns = time_s = None
        if it.command == LOITER_TURNS:
            turns = _finite(it.param1, "turns (param1)", "INVALID_PARAM1", seq)
            if not turns > 0.0:
                raise MissionItemError("INVALID_PARAM1", f"turns (param1) = {turns:g} must be > 0", seq)
        elif it.command == LOITER_TIME:
            time_s = _finite(it.param1, "time (param1)", "INVALID_PARAM1", seq)
            if not time_s > 0.0:
                raise MissionItemError("INVALID_PARAM1", f"time (param1) = {time_s:g} s must be > 0", seq)
        legs.append(Leg(it.seq, rho, xi, turns, time_s))
    if not legs:
        raise MissionItemError("INVALID", "the mission has no leg (no LOITER_TURNS, LOITER_TIME or LOITER_UNLIM item)")
    return tuple(legs)


def _check_centre(it: MissionItem) -> None:
    for v, name, result in ((it.x, "x", "INVALID_PARAM5_X"), (it.y, "y", "INVALID_PARAM6_Y")):
        if not (math.isfinite(v) and abs(v) <= CENTRE_TOL_M):
            where = "north" if name == "x" else "east"
            raise MissionItemError(result, f"the centre is {v:g} m {where} of the floor's origin: this vehicle "
                                   f"circles the origin (within {CENTRE_TOL_M:g} m)", it.seq)


def leg_items(legs) -> tuple[MissionItem, ...]:
    """The MAVLink items of legs given as legs (``cmd/mission``), for a download: a
    DO_CHANGE_SPEED before each leg whose speed ``|xi| rho`` differs from the last, then its loiter."""
    items: list[MissionItem] = []
    speed = None
    for leg in legs:
        v = abs(leg.xi) * leg.rho
        if speed is None or abs(v - speed) > 1e-12:
            items.append(MissionItem(len(items), DO_CHANGE_SPEED, 0.0, v, -1.0))
            speed = v
        radius = math.copysign(leg.rho, leg.xi)
        if leg.turns is not None:
            items.append(MissionItem(len(items), LOITER_TURNS, leg.turns, 0.0, radius))
        elif leg.time_s is not None:
            items.append(MissionItem(len(items), LOITER_TIME, leg.time_s, 0.0, radius))
        else:
            items.append(MissionItem(len(items), LOITER_UNLIM, 0.0, 0.0, radius))
    return tuple(items)


_LEG_KEYS = ("rho", "xi", "turns", "time_s")


def legs_from_data(data, xi_now: float) -> tuple[Leg, ...]:
    """Legs given as data (``cmd/mission``'s ``legs``, a scenario file's ``mission``, ``--mission``):
    a list of ``{"rho": m, "xi": rad/s (default: the leg before's, the first's ``xi_now``),
    "turns": n | "time_s": s (neither: for good, the last leg)}``. ValueError naming
    ``legs.K.FIELD``, the value and the rule; the circles are checked by :func:`mission_from_legs`'s
    callers (the command layer, ``check_flight``)."""
    if not isinstance(data, (list, tuple)) or not data:
        raise ValueError(f"legs: expected a non-empty list of legs, got {data!r:.60}")
    if len(data) > MAX_ITEMS // 2:
        raise ValueError(f"legs: {len(data)} legs: at most {MAX_ITEMS // 2}")
    legs, xi = [], xi_now
    for k, g in enumerate(data):
        if not isinstance(g, dict):
            raise ValueError(f"legs.{k}: expected a table {{rho, xi, turns | time_s}}, got {g!r:.40}")
        extra = sorted(set(g) - set(_LEG_KEYS))
        if extra:
            raise ValueError(f"legs.{k}: unknown keys {extra} (the keys are {', '.join(_LEG_KEYS)})")
        if "rho" not in g:
            raise ValueError(f"legs.{k}: rho is required")
        for name in _LEG_KEYS:
            v = g.get(name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise ValueError(f"legs.{k}.{name}={v!r}: must be a finite number")
        if g.get("turns") is not None and g.get("time_s") is not None:
            raise ValueError(f"legs.{k}: turns or time_s, not both")
        xi = float(g["xi"]) if g.get("xi") is not None else xi
        if xi == 0.0:
            raise ValueError(f"legs.{k}.xi=0: a leg's rate must be non-zero")
        turns, time_s = (None if g.get(n) is None else float(g[n]) for n in ("turns", "time_s"))
        legs.append(Leg(0, float(g["rho"]), xi, turns, time_s))
    return tuple(legs)


def mission_from_legs(legs, xi_now: float) -> Mission:
    """The mission of legs given as legs: their MAVLink items (:func:`leg_items`, what a download
    gives) and the legs those items fly (:func:`legs_of`, numbered by item).
    :class:`MissionItemError` for a leg's own rules (turns, time), naming its item."""
    items = leg_items(legs)
    return Mission(items, legs_of(items, xi_now))


class MissionView(NamedTuple):
    """The mission as the ground service sees it (plain values): its state, the current item
    (MISSION_CURRENT's ``seq``), the items as given (a download), the legs, the items reached."""

    state: str
    current: int
    items: tuple
    legs: tuple
    reached: tuple


class MissionRun:
    """A mission in flight: which leg flies, when its circle is reached and when it ends, and each
    leg's record (its cost and convergence, as the flight's, over the leg's ticks).

    Parameters
    ----------
    mission : Mission
    Q, R, tick_s, f_max :
        The cost's weights and the tick, as the flight's :class:`~rhcflight.common.summary.TrackingStats`.

    Notes
    -----
    :meth:`update` takes each tick's time and tracking error (of what the controller flew against
    the circle it tracked: the flight's own convergence test) and returns the next leg when the
    one flying ends. A leg's record: ``started_s`` (its circle commanded), ``reached_s`` (the
    first time of the dwell below the tolerance), ``ended_s``, and over ``[started_s, ended_s)``
    the summary's ``converged_s`` (from when the error stays below the tolerance to the leg's end)
    and ``cost``.
    """

    def __init__(self, mission: Mission, Q, R, tick_s: float, f_max: float):
        self.mission = mission
        self._weights = (Q, R, tick_s, f_max)
        self.state = IDLE
        self.index = 0  # the leg flying (or to fly at the next start)
        self.reached: list[int] = []  # items reached, in order (MISSION_ITEM_REACHED)
        self.records: list[dict] = []  # the legs ended, and the one flying as it stands
        self._stats: TrackingStats | None = None
        self._started = self._reached_at = self._below = None

    @property
    def leg(self) -> Leg | None:
        return self.mission.legs[self.index] if self.index < len(self.mission.legs) else None

    @property
    def current_item(self) -> int:
        """MISSION_CURRENT's ``seq``: the item of the leg flying (the last one's once complete)."""
        legs = self.mission.legs
        return legs[min(self.index, len(legs) - 1)].item

    def start(self, t: float, index: int | None = None) -> Leg:
        """Fly leg ``index`` (default: the current one, from its start) from ``t``: its circle is
        the caller's to command."""
        if index is not None:
            self.index = index
        if self.index >= len(self.mission.legs):
            self.index = 0  # a complete mission started again flies from its first leg
        self._close(t)
        self.state = ACTIVE
        self._started, self._reached_at, self._below = t, None, None
        self._stats = TrackingStats(*self._weights)
        return self.mission.legs[self.index]

    def pause(self, t: float) -> None:
        """Another circle commanded (a mode, ``cmd/circle``): the leg's record ends here; a start
        flies the leg again from its beginning."""
        if self.state == ACTIVE:
            self._close(t)
            self.state = PAUSED

    def record_tick(self, t: float, Z, forces, circle, compute_s: float) -> None:
        """This tick in the leg's record (the same arguments as the flight's record)."""
        if self._stats is not None:
            self._stats.add_tick(t, Z, forces, circle, compute_s)

    def tick(self, t: float, Z, forces, circle, compute_s: float, progress: bool = True) -> Leg | None:
        """A tick flown: in the leg's record (:meth:`record_tick`) and, with ``progress`` (closed
        loop), through :meth:`update` with its tracking error against ``circle``; the next leg
        when the one flying has ended."""
        if self.state != ACTIVE:
            return None
        self.record_tick(t, Z, forces, circle, compute_s)
        if not progress:
            return None
        return self.update(t, float(np.linalg.norm(tracking_error(Z, circle, t))))

    def update(self, t: float, err: float) -> Leg | None:
        """A tick at ``t`` with tracking error ``err`` flown (armed, closed loop): the next leg when
        the one flying has ended, else None (the mission complete: :attr:`state` says so)."""
        if self.state != ACTIVE:
            return None
        leg = self.mission.legs[self.index]
        if self._reached_at is None:
            if err < CONVERGED_TOL:
                self._below = t if self._below is None else self._below
                if t - self._below >= REACH_DWELL_S - 1e-9:
                    self._reached_at = self._below
                    self.reached.append(leg.item)
            else:
                self._below = None
            return None
        if t < self._reached_at + leg.hold_s - 1e-9:
            return None
        self._close(t)
        self.index += 1
        if self.index >= len(self.mission.legs):
            self.state = COMPLETE
            return None
        return self.start(t)

    def _close(self, t: float) -> None:
        """The flying leg's record ended at ``t``."""
        if self._stats is None:
            return
        self.records.append(self._record(t))
        self._stats = None

    def _record(self, t_end: float | None) -> dict:
        leg = self.mission.legs[min(self.index, len(self.mission.legs) - 1)]
        f = self._stats.fields() if self._stats.ticks else {"converged_s": None, "cost": 0.0}
        return {"leg": self.index, "item": leg.item, "rho": leg.rho, "xi": leg.xi, "started_s": self._started,
                "reached_s": self._reached_at, "ended_s": t_end, "converged_s": f["converged_s"], "cost": f["cost"]}

    def legs_summary(self) -> list[dict]:
        """Every leg flown so far, the one flying last (``ended_s`` None)."""
        out = list(self.records)
        if self._stats is not None:
            out.append(self._record(None))
        return out

    def snapshot(self) -> MissionView:
        """Plain values for the ground service."""
        return MissionView(self.state, self.current_item, self.mission.items, self.mission.legs, tuple(self.reached))
