"""Ground-station commands: their schemas, validation and the change each makes (pure; the Zenoh
and MAVLink shells call these).

Every command payload is JSON. A command is either accepted (the returned object says what was
accepted) or rejected with a :class:`CommandError` whose message names the field, the value and
the rule; a rejected command changes nothing.

- ``cmd/circle``: ``{"rho": m, "xi": rad/s, "beta0": rad (optional)}``. Without ``beta0`` the new
  circle keeps the current reference's phase at the time it takes effect (no jump of the
  reference point); with it, ``beta0`` is the phase at ``t = 0`` as in eq. 19.
- ``cmd/controller``: ``{"controller": "rhc" | "lqr", "model": "ltv" | "lti" (optional)}``.
- ``cmd/param``: ``{"name": "Q_R", "value": 2.0}``: one parameter of :data:`~.params.PARAMS`, as
  MAVLink's ``PARAM_SET``.
- ``cmd/arm``, ``cmd/disarm``: empty payload or ``{}``.
- ``cmd/fence``: the flight's keep-outs and inclusion circle (docs/fences.md).
- ``cmd/mission``: ``{"legs": [{"rho": m, "xi": rad/s, "turns": n | "time_s": s}, ...], "start":
  true}`` a mission of circles (common/mission.py), or ``{"start": true, "item": k}`` /
  ``{"pause": true}`` the mission held started again or left.
- reads: ``status`` (the flight now) and ``params`` (every parameter's value and declaration).

A command is handled in steps, so that the control loop never does a command's work:
:meth:`CommandHandler.prepare` validates it against a :class:`~.tick.FlightView` (in the ground
service's process) and returns a :class:`Change` of plain values; a settings change is a
:class:`SettingsRequest`, whose controller :func:`materialize` builds off the control loop (the
autopilot's builder thread); :meth:`CommandHandler.apply` applies the change between two ticks,
which only swaps references. :meth:`CommandHandler.handle` does it all at once (tests, ``--params``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass
from typing import Callable

from .control import carry_over
from .factory import compensator_refusal, make_controller
from rhcflight.common.fences import check_circle_against_fences
from rhcflight.common.mission import (DO_CHANGE_SPEED, Leg, Mission, MissionItemError, leg_items, legs_from_data,
                                     legs_of)
from .params import PARAMS, ParamError, param, param_index, param_metadata, param_values
from rhcflight.common.reference import DEFAULT_TRIM_MARGIN, InfeasibleReference, ReferenceCircle, check_reference
from rhcflight.common.scenario import check_flight

__all__ = ["CommandError", "CommandHandler", "Change", "CircleChange", "ArmChange", "MissionChange",
           "MissionControl", "SettingsRequest",
           "SettingsChange", "NoChange", "Changes", "materialize", "needs_build",
           "parse_circle", "parse_controller", "parse_empty", "parse_param", "circle_reply", "printable",
           "COMMANDS", "READS", "MAX_PAYLOAD", "MAX_FLIGHT_STEPS"]

#: The commands, ``rhc/<id>/cmd/<name>``.
COMMANDS = ("circle", "arm", "disarm", "controller", "param", "fence", "mission")
#: The reads, ``rhc/<id>/<name>``: answered, never a change.
READS = ("status", "params")

#: Largest command payload accepted, bytes.
MAX_PAYLOAD = 4096
#: A settings change in flight may not give the RHC's plan more steps than this (or than it has):
#: a tick's work grows with N faster than linearly (hard ticks of N = 100 took 20-300 ms here, N = 30
#: 1-12 ms), so a longer plan is chosen at the start (``--horizon``, ``--dt-pred``), not in flight.
MAX_FLIGHT_STEPS = 60


class CommandError(ValueError):
    """A rejected command; the message is the reason sent back to the ground station."""


def printable(text, limit: int = 200) -> str:
    """``text`` safe to print and to send as STATUSTEXT: every character outside printable ASCII
    escaped (``\\x1b``, ``\\n``: a name from the wire must not drive a terminal), cut to ``limit``."""
    s = str(text)
    if s.isascii() and s.isprintable():
        return s[:limit]
    return "".join(c if (" " <= c <= "~") else c.encode("unicode_escape").decode("ascii") for c in s)[:limit]


def _load(payload: bytes | None, what: str) -> dict:
    if payload is None or len(payload) == 0:
        raise CommandError(f"{what}: empty payload; expected a JSON object")
    if len(payload) > MAX_PAYLOAD:
        raise CommandError(f"{what}: payload of {len(payload)} bytes exceeds the limit of {MAX_PAYLOAD}")
    try:
        # NaN and Infinity are not JSON; Python's parser would accept them, so refuse them here
        data = json.loads(payload, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"{c} is not JSON")))
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise CommandError(f"{what}: malformed JSON: {exc}") from None
    if not isinstance(data, dict):
        raise CommandError(f"{what}: expected a JSON object, got {type(data).__name__}")
    return data


def _validate(model: str, data: dict, what: str):
    # pydantic is imported when the first payload is parsed (in the ground service), not at start:
    # a restarted autopilot flies ~80 ms sooner
    from pydantic import ValidationError

    from . import payloads

    try:
        return getattr(payloads, model).model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        field = ".".join(str(p) for p in e["loc"]) or "(payload)"
        raise CommandError(f"{what}: {field}: {e['msg']} (got {printable(repr(e.get('input')), 80)})") from None


# ---------------------------------------------------------------------------- the changes
@dataclass(frozen=True)
class CircleChange:
    """A new circle from the next tick on; ``beta0`` None keeps the reference point's phase."""

    rho: float
    xi: float
    beta0: float | None = None

    def circle(self, current: ReferenceCircle, t_now: float, settings=None) -> ReferenceCircle:
        """The circle this change makes of ``current`` at ``t_now`` (checked: eq. 19's rules and,
        given the flight's ``settings``, its fences: common/fences.py, the rule at start)."""
        try:
            if settings is not None:
                check_circle_against_fences(self.rho, settings.keepouts, settings.inclusion)
            if self.beta0 is None:
                new = current.retarget(self.rho, self.xi, t_now)  # keep the reference point where it is
            else:
                new = ReferenceCircle(self.rho, self.xi, self.beta0, current.params)
            return check_reference(new)
        except InfeasibleReference as exc:
            raise CommandError(f"cmd/circle: {exc}") from None

    def apply(self, tick) -> dict:
        t_next = tick.t_next
        new = self.circle(tick.circle, t_next)
        tick.missions.pause("a circle commanded")  # the operator's circle replaces the mission's leg
        tick.set_circle(new)
        tick.say(f"reference changed: rho={new.rho:g} xi={new.xi:g}")
        return circle_reply(new, t_next)


@dataclass(frozen=True)
class CircleRequest:
    """A new circle whose controller must be built first: a compensator's RHC synthesizes its cost
    for the circle's linearization (an SDP, ~0.2 s), off the control loop (:func:`materialize`).
    ``circle`` is the one checked when it was asked for (its path is what gets built)."""

    change: CircleChange
    circle: ReferenceCircle
    settings: object

    def apply(self, tick) -> dict:
        raise RuntimeError("a circle request must be materialized (its controller built) before it is applied")


@dataclass(frozen=True)
class CircleBuilt:
    """A new circle with its controller built for its path: applied, the controller replaces the
    flight's and the circle is taken as :class:`CircleChange` takes it (a phase move: no rebuild)."""

    change: CircleChange
    controller: object
    settings: object

    def apply(self, tick) -> dict:
        if tick.settings != self.settings:  # another change came first: this controller is of other settings
            raise RuntimeError("the settings changed while the circle's controller was built; command it again")
        tick.ctrl = carry_over(self.controller, tick.ctrl)  # a compensator's integrators go on
        tick.faults.until = None
        return self.change.apply(tick)


@dataclass(frozen=True)
class MissionChange:
    """A new mission (None: cleared) held from the next tick on, flown at once with ``start``."""

    mission: Mission | None
    start: bool = False

    def apply(self, tick) -> dict:
        tick.missions.set(self.mission, self.start)
        return mission_reply(self.mission)


@dataclass(frozen=True)
class MissionControl:
    """The mission held: ``start`` it (from the leg at or after item ``item``; None: the leg it is
    on), ``pause`` it, or make ``item`` the current one (``set_current``: flown now if the mission
    is, else at its next start)."""

    action: str
    item: int | None = None
    why: str = "commanded"

    def apply(self, tick) -> dict:
        if self.action == "start":
            tick.missions.start(self.item)
        elif self.action == "pause":
            tick.missions.pause(self.why)
        else:
            tick.missions.set_current(self.item)
        view = tick.view.mission
        return {"state": view.state, "item": view.current} if view is not None else {"state": None}


def mission_reply(mission: Mission | None) -> dict:
    if mission is None:
        return {"legs": []}
    return {"legs": [{"item": g.item, "rho": g.rho, "xi": g.xi, "turns": g.turns, "time_s": g.time_s}
                     for g in mission.legs], "items": len(mission.items)}


@dataclass(frozen=True)
class ArmChange:
    arm: bool

    def apply(self, tick) -> dict:
        tick.set_armed(self.arm)
        return {"armed": tick.armed}


@dataclass(frozen=True)
class SettingsRequest:
    """Other controller settings, validated, their controller not built yet (:func:`materialize`
    builds it; only plain values, so that it crosses from the ground service's process)."""

    settings: object
    circle: ReferenceCircle
    text: str
    reply: dict

    def apply(self, tick) -> dict:
        raise RuntimeError("a settings request must be materialized (its controller built) before it is applied")


@dataclass(frozen=True)
class SettingsChange:
    """Other controller settings, with the controller already built for them (off the control
    loop) about ``built_for``; applied, it replaces the flight's controller."""

    settings: object
    controller: object
    built_for: ReferenceCircle
    text: str
    reply: dict

    def apply(self, tick) -> dict:
        tick.swap_controller(self.settings, self.controller, self.built_for, self.text)
        return dict(self.reply)


#: The controller settings only the ground service reads (the GCS-lost failsafe): changed
#: without a controller built.
SERVICE_FIELDS = ("gcs_lost", "gcs_lost_s")


@dataclass(frozen=True)
class SettingsOnly:
    """Controller settings that differ only in :data:`SERVICE_FIELDS`: the controller kept."""

    settings: object
    text: str
    reply: dict

    def apply(self, tick) -> dict:
        tick.settings = self.settings
        tick.say(self.text)
        return dict(self.reply)


@dataclass(frozen=True)
class NoChange:
    """A command that asks for what the flight already has (a mode it is in, a parameter's value):
    answered as accepted, no controller rebuilt."""

    reply: dict

    def apply(self, tick) -> dict:
        return dict(self.reply)


@dataclass(frozen=True)
class Changes:
    """Several changes applied in order, between the same two ticks (a mode that selects a
    controller and arms); the reply is the last one's."""

    parts: tuple

    def apply(self, tick) -> dict:
        body: dict = {}
        for part in self.parts:
            body = part.apply(tick)
        return body


Change = (CircleChange | CircleRequest | CircleBuilt | ArmChange | MissionChange | MissionControl | SettingsRequest
          | SettingsChange | SettingsOnly | NoChange | Changes)


def needs_build(change) -> bool:
    """The change holds a :class:`SettingsRequest` or a :class:`CircleRequest` (a controller to
    build before it is applied)."""
    if isinstance(change, Changes):
        return any(needs_build(c) for c in change.parts)
    return isinstance(change, (SettingsRequest, CircleRequest))


def materialize(change, build: Callable):
    """``change`` with every :class:`SettingsRequest` built into a :class:`SettingsChange` (and
    every :class:`CircleRequest` into a :class:`CircleBuilt`)
    (``build(circle, settings)`` -> controller; the expensive part, ~10 ms, off the control loop)."""
    if isinstance(change, Changes):
        return Changes(tuple(materialize(c, build) for c in change.parts))
    if isinstance(change, SettingsRequest):
        try:
            ctrl = build(change.circle, change.settings)
        except Exception as exc:  # a design that fails (a Riccati equation with no solution, ...)
            raise CommandError(f"the controller cannot be built for these settings: {printable(exc)}") from None
        return SettingsChange(change.settings, ctrl, change.circle, change.text, change.reply)
    if isinstance(change, CircleRequest):
        try:
            ctrl = build(change.circle, change.settings)
        except Exception as exc:  # the compensator does not stabilize the new linearization, ...
            raise CommandError(f"the controller cannot be built for this circle: {printable(exc)}") from None
        return CircleBuilt(change.change, ctrl, change.settings)
    return change


# ---------------------------------------------------------------------------- parsing
def _check_field(name: str, field: str, value, what: str) -> float:
    try:
        return param(name).check(value)
    except ParamError as exc:
        raise CommandError(f"{what}: {field}: {exc}") from None


def _circle_change(c, what: str) -> CircleChange:
    for name in ("rho", "xi", "beta0"):
        v = getattr(c, name)
        if v is not None and not math.isfinite(v):
            raise CommandError(f"{what}: {name}={v} is not finite")
    if c.beta0 is not None:
        _check_field("CIRC_PHASE", "beta0", c.beta0, what)
    return CircleChange(float(c.rho), float(c.xi), None if c.beta0 is None else float(c.beta0))


def parse_circle(payload: bytes | None, current: ReferenceCircle, t_now: float,
                 margin: float = DEFAULT_TRIM_MARGIN) -> ReferenceCircle:
    """The circle a ``cmd/circle`` payload asks for, checked for feasibility (eq. 19 rules) and
    against the circle parameters' ranges."""
    change = _circle_change(_validate("Circle", _load(payload, "cmd/circle"), "cmd/circle"), "cmd/circle")
    circle = change.circle(current, t_now)
    _check_field("CIRC_RADIUS", "rho", change.rho, "cmd/circle")  # after the floor rule, which says more
    _check_field("CIRC_RATE", "xi", change.xi, "cmd/circle")
    if margin != DEFAULT_TRIM_MARGIN:
        try:
            check_reference(circle, margin)
        except InfeasibleReference as exc:
            raise CommandError(f"cmd/circle: {exc}") from None
    return circle


def parse_controller(payload: bytes | None) -> tuple[str, str | None]:
    c = _validate("Controller", _load(payload, "cmd/controller"), "cmd/controller")
    return c.controller, c.model


def parse_param(payload: bytes | None) -> tuple[str, float]:
    """``(name, value)`` of a ``cmd/param`` payload (the value is checked when it is set)."""
    c = _validate("Param", _load(payload, "cmd/param"), "cmd/param")
    return c.name, c.value


def parse_empty(payload: bytes | None, what: str) -> None:
    """Arm/disarm take no arguments: an empty payload or ``{}``."""
    if payload is None or len(payload) == 0:
        return
    data = _load(payload, what)
    if data:
        raise CommandError(f"{what}: takes no fields, got {printable(sorted(data), 80)}")


def circle_reply(c: ReferenceCircle, t_effective: float) -> dict:
    fs, fp = c.trim_forces
    return {"rho": c.rho, "xi": c.xi, "beta0": c.beta0, "theta0": c.theta0, "alpha0": c.alpha0,
            "trim_forces_n": [fs, fp], "effective_from_s": t_effective}


def _replace_path(obj, path: list[str], value):
    """``obj`` (frozen dataclasses and tuples) with the field at ``path`` set to ``value``."""
    head, rest = path[0], path[1:]
    if head.isdigit():
        items = list(obj)
        items[int(head)] = _replace_path(items[int(head)], rest, value) if rest else value
        return tuple(items)
    new = _replace_path(getattr(obj, head), rest, value) if rest else value
    return dataclasses.replace(obj, **{head: new})


class CommandHandler:
    """The ground-station commands applied to a flight: validated, applied from the next tick on,
    each answered once (the shells reply with what :meth:`handle` or :meth:`apply` returns).

    Parameters
    ----------
    tick : ControllerTick or None
        The flight the commands change (:mod:`rhcflight.autopilot.tick`): read by
        :meth:`handle` for its view and changed by :meth:`apply`. :meth:`prepare` reads only the
        view it is given, so it runs where there is no flight (the ground service's process).
    vehicle : str
        This vehicle's id, reported by ``status``.
    build : callable, optional
        ``build(circle, settings)`` -> controller (default: the factory's ``make_controller``).
    cfg : FlightConfig, optional
        The flight's configuration (default: the tick's); what a settings change is checked with.
    """

    def __init__(self, tick, vehicle: str, build: Callable | None = None, cfg=None):
        self.tick, self.vehicle = tick, vehicle
        self.cfg = cfg if cfg is not None else tick.cfg
        self._build = build if build is not None else functools.partial(make_controller,
                                                                        compensator=self.cfg.compensator)
        #: consulted before a controller is built (the ground service's rebuild rate): False refuses
        self.may_build: Callable[[], bool] = lambda: True
        # each counter is written by one thread only: rejections where commands are prepared (the
        # ground service), acceptances where they are applied (the control loop)
        self._accepted = 0
        self._rejected = 0
        self._apply_failed = 0

    @property
    def counts(self) -> dict:
        return {"accepted": self._accepted, "rejected": self._rejected + self._apply_failed}

    def reject(self, reason: str) -> tuple[bool, str]:
        """Count a command refused before it was prepared (a rate limit): ``(False, reason)``."""
        self._rejected += 1
        return False, reason

    # ------------------------------------------------------------------ step 1: validate, build
    def prepare(self, name: str, payload: bytes | None, view) -> "Change":
        """The change a command asks for, validated against ``view`` (a :class:`~.tick.FlightView`)
        and built; :class:`CommandError` with the reason (counted as rejected). Changes nothing."""
        try:
            return self._prepare(name, payload, view)
        except CommandError:
            self._rejected += 1
            raise
        except Exception as exc:  # a command must never take the autopilot down
            self._rejected += 1
            raise CommandError(f"cmd/{name}: internal error: {printable(exc)}") from None

    def _prepare(self, name: str, payload, view):
        if name == "circle":
            change = _circle_change(_validate("Circle", _load(payload, "cmd/circle"), "cmd/circle"), "cmd/circle")
            circle = change.circle(view.circle, view.t_next, view.settings)  # the floor, trim and fence rules now
            _check_field("CIRC_RADIUS", "rho", circle.rho, "cmd/circle")
            _check_field("CIRC_RATE", "xi", circle.xi, "cmd/circle")
            return self._circle_change(change, circle, view, "cmd/circle")
        if name == "controller":
            controller, model = parse_controller(payload)
            st = dataclasses.replace(view.settings, controller=controller, model=model or view.settings.model)
            text = f"controller: {st.controller}" + (f"/{st.model}" if st.controller == "rhc" else "")
            return self._settings_change(st, view, text, {"controller": st.controller, "model": st.model},
                                         "cmd/controller")
        if name in ("arm", "disarm"):
            parse_empty(payload, f"cmd/{name}")
            return ArmChange(name == "arm")
        if name == "param":
            return self._prepare_param(*parse_param(payload), view)
        if name == "fence":
            f = _validate("Fence", _load(payload, "cmd/fence"), "cmd/fence")
            return self.fence_change(tuple(tuple(k) for k in f.keepouts),
                                     None if f.inclusion is None else tuple(f.inclusion), view, "cmd/fence")
        if name == "mission":
            return self._prepare_mission(_validate("Mission", _load(payload, "cmd/mission"), "cmd/mission"), view)
        raise CommandError(f"cmd/{printable(name, 40)}: unknown command; the commands are {', '.join(COMMANDS)}"
                           f" and the reads {', '.join(READS)}")

    def _circle_change(self, change: CircleChange, circle: ReferenceCircle, view, what: str):
        """``change`` as is, or, when the flight's controller must be rebuilt for the new circle's
        path (a compensator's), a :class:`CircleRequest` for the builder."""
        if view.settings.compensator is None or circle.same_path(view.circle):
            return change
        if not self.may_build():
            raise CommandError(f"{what}: busy: controller changes are limited to a few a second; try again")
        return CircleRequest(change, circle, view.settings)

    def fence_change(self, keepouts: tuple, inclusion, view, what: str) -> "SettingsRequest | NoChange":
        """The flight's fences replaced (``cmd/fence``, a MAVLink fence upload or clear): the one
        rule of common/fences.py against the circle flown and where the vehicle is now; the
        controller rebuilt for them (its plan starts cold: the filter too)."""
        try:
            st = dataclasses.replace(view.settings, keepouts=keepouts, inclusion=inclusion)
        except ValueError as exc:  # the fences' own rules (a radius, how many)
            raise CommandError(f"{what}: {exc}") from None
        reply = {"keepouts": [list(k) for k in st.keepouts], "inclusion": None if inclusion is None else list(inclusion)}
        text = f"fences: {len(st.keepouts)} keep-outs" + (", an inclusion circle" if inclusion is not None else "")
        return self._settings_change(st, view, text, reply, what)

    # ------------------------------------------------------------------ missions
    def mission_change(self, items, view, start: bool = False) -> MissionChange:
        """A mission of MAVLink ``items`` (:class:`~rhcflight.common.mission.MissionItem`; a
        MAVLink upload) checked whole: each item's own rules, then each leg's circle by the rules
        of ``cmd/circle`` (the floor, the trim, the fences, the parameters' ranges).
        :class:`~rhcflight.common.mission.MissionItemError` (with the MAV_MISSION_RESULT to answer)
        names the item; nothing changes. No items: the mission cleared."""
        try:
            if not items:
                return MissionChange(None)
            if view.settings.compensator is not None:  # each leg would need its cost synthesized in flight
                raise MissionItemError("UNSUPPORTED", f"the vehicle flies the compensator {view.settings.compensator}: "
                                       "it flies no mission yet (docs/compensators.md, limits)")
            legs = legs_of(items, view.circle.xi)
            for leg in legs:
                self.check_leg(leg, view.circle, view.t_next, view.settings)
            return MissionChange(Mission(tuple(items), legs), start)
        except MissionItemError:
            self._rejected += 1
            raise

    def check_leg(self, leg: Leg, circle, t_next: float, settings) -> None:
        """A leg's circle by ``cmd/circle``'s rules; :class:`MissionItemError` naming its item."""
        try:
            new = CircleChange(leg.rho, leg.xi).circle(circle, t_next, settings)
            _check_field("CIRC_RADIUS", "rho", new.rho, "cmd/circle")
            _check_field("CIRC_RATE", "xi", new.xi, "cmd/circle")
        except CommandError as exc:
            raise MissionItemError("INVALID_PARAM3", str(exc).removeprefix("cmd/circle: "), leg.item) from None

    def _prepare_mission(self, m, view):
        if m.legs is None:
            if m.pause:
                return MissionControl("pause")
            if view.mission is None:
                raise CommandError("cmd/mission: no mission to start: give its legs")
            if m.item is not None and not any(g.item >= m.item for g in view.mission.legs):
                raise CommandError(f"cmd/mission: item={m.item}: no leg at or after it (the last leg is item "
                                   f"{view.mission.legs[-1].item})")
            return MissionControl("start", m.item)
        if m.pause or m.item is not None:
            raise CommandError("cmd/mission: legs replace the mission: give them without pause or item")
        try:
            legs = legs_from_data([g.model_dump() for g in m.legs], view.circle.xi) if m.legs else ()
        except ValueError as exc:
            raise CommandError(f"cmd/mission: {exc}") from None
        if not legs:
            return MissionChange(None)
        items = leg_items(legs)
        try:
            return self.mission_change(items, view, start=m.start)
        except MissionItemError as exc:
            self._rejected -= 1  # counted once, by prepare()
            # named by the leg the payload gave (the items are its MAVLink form, for downloads)
            loiters = [it.seq for it in items if it.command != DO_CHANGE_SPEED]
            k = loiters.index(exc.item) if exc.item in loiters else None
            raise CommandError(f"cmd/mission: {'' if k is None else f'legs.{k}: '}{exc.reason}") from None

    def _settings_change(self, st, view, text: str, reply: dict, what: str) -> "SettingsRequest | NoChange":
        if st == view.settings:
            return NoChange(reply)  # nothing to rebuild (a repeated mode or value)
        if dataclasses.replace(st, **{f: getattr(view.settings, f) for f in SERVICE_FIELDS}) == view.settings:
            return SettingsOnly(st, text, reply)  # what only the ground service reads: no controller to build
        refusal = compensator_refusal(view.settings, st)
        if refusal is not None:
            raise CommandError(f"{what}: {refusal}")
        if st.controller == "rhc" and st.n_pred > max(MAX_FLIGHT_STEPS, view.settings.n_pred):
            raise CommandError(f"{what}: the plan would have N={st.n_pred} steps (horizon {st.horizon_s:g} s / step "
                               f"{st.dt_pred_s:g} s): a change in flight keeps N <= {MAX_FLIGHT_STEPS} (more is chosen "
                               f"at the start: --horizon, --dt-pred)")
        if not self.may_build():
            raise CommandError(f"{what}: busy: controller changes are limited to a few a second; try again")
        # in flight: against the circle flown now and, for new fences, where the vehicle is now
        # (before the first state: the start's z0); other changes leave the fences as checked
        spec = self.cfg.spec
        spec = dataclasses.replace(spec, settings=st, scenario=dataclasses.replace(spec.scenario, circle=view.circle))
        new_fences = (st.keepouts, st.inclusion) != (view.settings.keepouts, view.settings.inclusion)
        where = (None if view.X is None else (view.X[0], view.X[1])) if new_fences else False
        try:
            check_flight(spec, realtime=self.cfg.realtime, speed=self.cfg.speed, position=where)
            if new_fences and view.mission is not None:  # the mission's legs are circles to fly too
                for leg in view.mission.legs:
                    try:
                        check_circle_against_fences(leg.rho, st.keepouts, st.inclusion)
                    except ValueError as exc:
                        raise ValueError(f"mission item {leg.item}: {exc}") from None
        except ValueError as exc:
            raise CommandError(f"{what}: {exc}") from None
        return SettingsRequest(st, view.circle, text, reply)

    def prepare_param(self, name: str, value: float, view) -> "Change":
        """The change a parameter write asks for (``PARAM_SET``, ``cmd/param``, ``--params``):
        the declaration's range first, then the same rules as the commands; :class:`CommandError`
        with the reason (counted as rejected)."""
        try:
            return self._prepare_param(name, value, view)
        except CommandError:
            self._rejected += 1
            raise
        except Exception as exc:
            self._rejected += 1
            raise CommandError(f"{printable(name, 40)}: internal error: {printable(exc)}") from None

    def _prepare_param(self, name: str, value: float, view) -> "Change":
        i = param_index(name)
        if i is None:
            raise CommandError(f"{printable(name, 40)}: no such parameter")
        p = PARAMS[i]
        try:
            v = p.check(value)
        except ParamError as exc:
            raise CommandError(str(exc)) from None
        kind, _, field = p.target.partition(".")
        if kind == "circle":
            c = view.circle
            if field == "beta0":
                change = CircleChange(c.rho, c.xi, v)
            else:
                change = CircleChange(v if field == "rho" else c.rho, v if field == "xi" else c.xi)
            try:
                return self._circle_change(change, change.circle(c, view.t_next, view.settings), view, name)
            except CommandError as exc:
                raise CommandError(f"{name}={v:g}: {str(exc).removeprefix('cmd/circle: ').removeprefix(name + ': ')}") from None
        value_set = p.setting(v)
        try:
            st = _replace_path(view.settings, field.split("."), value_set)
        except ValueError as exc:  # the settings' own rules (a horizon of steps, ...)
            raise CommandError(f"{name}={v:g}: {exc}") from None
        if field in ("controller", "model"):
            text = f"controller: {st.controller}" + (f"/{st.model}" if st.controller == "rhc" else "")
        else:
            text = (f"settings: {name}={v:g}: {st.controller} horizon {st.horizon_s:g} s, step {st.dt_pred_s:g} s, "
                    f"estimator {st.estimator}")
        try:
            return self._settings_change(st, view, text, {"name": name, "value": v}, name)
        except CommandError as exc:
            raise CommandError(f"{name}={v:g}: {str(exc).removeprefix(name + ': ')}") from None

    # ------------------------------------------------------------------ step 2: apply
    def apply(self, change: "Change") -> tuple[bool, dict | str]:
        """Apply a prepared (and materialized) change to the flight (the control loop, between
        ticks): ``(True, reply body)``, or ``(False, reason)`` if it failed after all (nothing
        changed)."""
        try:
            body = change.apply(self.tick)
        except Exception as exc:
            self._apply_failed += 1
            return False, f"internal error: {printable(exc)}"
        self._accepted += 1
        return True, body

    def apply_now(self, change: "Change") -> tuple[bool, dict | str]:
        """:func:`materialize` then :meth:`apply`, in this thread (in-process: tests, ``--params``)."""
        try:
            change = materialize(change, self._build)
        except CommandError as exc:
            self._apply_failed += 1
            return False, str(exc)
        return self.apply(change)

    # ------------------------------------------------------------------ both at once
    def handle(self, name: str, payload: bytes | None) -> tuple[bool, dict | str]:
        """``(True, reply body)`` for an accepted command, ``(False, reason)`` for a rejected one
        (which changed nothing). The reads are answered, not counted."""
        if name in READS:
            return True, self.read(name, self.tick.view)
        try:
            change = self.prepare(name, payload, self.tick.view)
        except CommandError as exc:
            return False, str(exc)
        return self.apply_now(change)

    def set_param(self, name: str, value: float) -> tuple[bool, str]:
        """``PARAM_SET`` at once: ``(True, "")``, or ``(False, reason)`` with nothing changed."""
        try:
            change = self.prepare_param(name, value, self.tick.view)
        except CommandError as exc:
            return False, str(exc)
        ok, body = self.apply_now(change)
        return ok, "" if ok else body

    def read(self, name: str, view) -> dict:
        """A read: ``status`` (the flight now) or ``params`` (values and declarations)."""
        if name == "status":
            return {"vehicle": self.vehicle, **view.status()}
        if name == "params":
            return {"vehicle": self.vehicle, "values": {n: v for n, v, _ in param_values(view)},
                    "metadata": param_metadata()}
        raise CommandError(f"{printable(name, 40)}: not a read; the reads are {', '.join(READS)}")
