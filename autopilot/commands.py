"""Ground-station commands: their schemas and validation (pure; the Zenoh shell calls these).

Every command payload is JSON. A command is either accepted (the returned object says what was
accepted) or rejected with a :class:`CommandError` whose message names the field, the value and
the rule; a rejected command changes nothing.

- ``cmd/circle``: ``{"rho": m, "xi": rad/s, "beta0": rad (optional)}``. Without ``beta0`` the new
  circle keeps the current reference's phase at the time it takes effect (no jump of the
  reference point); with it, ``beta0`` is the phase at ``t = 0`` as in eq. 19.
- ``cmd/controller``: ``{"controller": "rhc" | "lqr", "model": "ltv" | "lti" (optional)}``.
- ``cmd/arm``, ``cmd/disarm``: empty payload or ``{}``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, ValidationError

from .params import PARAMS, param_index
from .reference import DEFAULT_TRIM_MARGIN, InfeasibleReference, ReferenceCircle, check_reference

__all__ = ["CommandError", "CommandHandler", "parse_circle", "parse_controller", "parse_empty", "circle_reply",
           "COMMANDS", "MAX_PAYLOAD"]

#: The commands, ``rhc/<id>/cmd/<name>`` (and the query ``rhc/<id>/status``).
COMMANDS = ("circle", "arm", "disarm", "controller")

#: Largest command payload accepted, bytes.
MAX_PAYLOAD = 4096


class CommandError(ValueError):
    """A rejected command; the message is the reason sent back to the ground station."""


class _Command(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class _Circle(_Command):
    rho: float
    xi: float
    beta0: float | None = None


class _Controller(_Command):
    controller: Literal["rhc", "lqr"]
    model: Literal["ltv", "lti"] | None = None


def _load(payload: bytes | None, what: str) -> dict:
    if payload is None or len(payload) == 0:
        raise CommandError(f"{what}: empty payload; expected a JSON object")
    if len(payload) > MAX_PAYLOAD:
        raise CommandError(f"{what}: payload of {len(payload)} bytes exceeds the limit of {MAX_PAYLOAD}")
    try:
        # NaN and Infinity are not JSON; Python's parser would accept them, so refuse them here
        data = json.loads(payload, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"{c} is not JSON")))
    except (ValueError, UnicodeDecodeError) as exc:
        raise CommandError(f"{what}: malformed JSON: {exc}") from None
    if not isinstance(data, dict):
        raise CommandError(f"{what}: expected a JSON object, got {type(data).__name__}")
    return data


def _validate(model, data: dict, what: str):
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        field = ".".join(str(p) for p in e["loc"]) or "(payload)"
        raise CommandError(f"{what}: {field}: {e['msg']} (got {e.get('input')!r})") from None


def parse_circle(payload: bytes | None, current: ReferenceCircle, t_now: float,
                 margin: float = DEFAULT_TRIM_MARGIN) -> ReferenceCircle:
    """The circle a ``cmd/circle`` payload asks for, checked for feasibility (eq. 19 rules)."""
    c = _validate(_Circle, _load(payload, "cmd/circle"), "cmd/circle")
    for name in ("rho", "xi", "beta0"):
        v = getattr(c, name)
        if v is not None and not math.isfinite(v):
            raise CommandError(f"cmd/circle: {name}={v} is not finite")
    try:
        if c.beta0 is None:
            # keep the reference point where it is: same phase at t_now
            beta_now = current.beta0 + current.xi * t_now
            new = ReferenceCircle(c.rho, c.xi, 0.0, current.params).with_phase_at(t_now, beta_now)
        else:
            new = ReferenceCircle(c.rho, c.xi, c.beta0, current.params)
        return check_reference(new, margin)
    except InfeasibleReference as exc:
        raise CommandError(f"cmd/circle: {exc}") from None


def parse_controller(payload: bytes | None) -> tuple[str, str | None]:
    c = _validate(_Controller, _load(payload, "cmd/controller"), "cmd/controller")
    return c.controller, c.model


def parse_empty(payload: bytes | None, what: str) -> None:
    """Arm/disarm take no arguments: an empty payload or ``{}``."""
    if payload is None or len(payload) == 0:
        return
    data = _load(payload, what)
    if data:
        raise CommandError(f"{what}: takes no fields, got {sorted(data)}")


def circle_reply(c: ReferenceCircle, t_effective: float) -> dict:
    fs, fp = c.trim_forces
    return {"rho": c.rho, "xi": c.xi, "beta0": c.beta0, "theta0": c.theta0, "alpha0": c.alpha0,
            "trim_forces_n": [fs, fp], "effective_from_s": t_effective}


class CommandHandler:
    """The ground-station commands applied to a flight: validated, applied from the next tick on,
    each answered once (the Zenoh shell replies with what :meth:`handle` returns).

    Parameters
    ----------
    tick : ControllerTick
        The flight the commands change (:mod:`rhcflight.autopilot.tick`).
    vehicle : str
        This vehicle's id, reported by ``status``.
    """

    def __init__(self, tick, vehicle: str):
        self.tick, self.vehicle = tick, vehicle
        self.counts = {"accepted": 0, "rejected": 0}

    def handle(self, name: str, payload: bytes | None) -> tuple[bool, dict | str]:
        """``(True, reply body)`` for an accepted command, ``(False, reason)`` for a rejected one
        (which changed nothing). ``status`` is a query: answered, not counted."""
        tick = self.tick
        try:
            if name == "circle":
                t_next = tick.t_next
                new = parse_circle(payload, tick.circle, t_next)
                tick.set_circle(new)
                tick.say(f"reference changed: rho={new.rho:g} xi={new.xi:g}")
                body = circle_reply(new, t_next)
            elif name == "controller":
                controller, model = parse_controller(payload)
                tick.set_controller(controller, model)
                body = {"controller": tick.settings.controller, "model": tick.settings.model}
            elif name in ("arm", "disarm"):
                parse_empty(payload, f"cmd/{name}")
                tick.set_armed(name == "arm")
                body = {"armed": tick.armed}
            elif name == "status":
                return True, {"vehicle": self.vehicle, **tick.status()}
            else:
                raise CommandError(f"cmd/{name}: unknown command; the commands are {', '.join(COMMANDS)} and status")
        except CommandError as exc:
            self.counts["rejected"] += 1
            return False, str(exc)
        except Exception as exc:  # a command must never take the autopilot down
            self.counts["rejected"] += 1
            return False, f"cmd/{name}: internal error: {exc}"
        self.counts["accepted"] += 1
        return True, body

    def set_param(self, name: str, value: float) -> tuple[bool, str]:
        """``PARAM_SET``: the same rules as the commands (a circle through ``cmd/circle``'s check,
        a controller through ``cmd/controller``'s, settings through the frozen settings' own and
        the flight's feasibility check). ``(True, "")``, or ``(False, reason)`` with nothing changed."""
        try:
            command = self._param_change(name, value)
        except ValueError as exc:
            self.counts["rejected"] += 1
            return False, str(exc)
        if command is None:  # a controller setting, applied
            self.counts["accepted"] += 1
            return True, ""
        ok, body = self.handle(*command)  # counted there
        return ok, "" if ok else body

    def _param_change(self, name: str, value: float):
        """The command a PARAM_SET amounts to, ``(name, payload)``, or None once a controller setting
        has been applied; ValueError with the reason (nothing changed)."""
        i = param_index(name)
        if i is None:
            raise ValueError(f"{name}: no such parameter")
        if not PARAMS[i].settable:
            raise ValueError(f"{name}: read only")
        if not math.isfinite(value):
            raise ValueError(f"{name}={value}: not finite")
        tick = self.tick
        c = tick.circle
        if name.startswith("CIRC_"):
            circle = {"rho": c.rho, "xi": c.xi}
            if name == "CIRC_PHASE":
                circle["beta0"] = value
            else:
                circle["rho" if name == "CIRC_RADIUS" else "xi"] = value
            return "circle", json.dumps(circle).encode()
        if name in ("CTRL_TYPE", "RHC_MODEL"):
            choices = ("rhc", "lqr") if name == "CTRL_TYPE" else ("ltv", "lti")
            if value not in (0.0, 1.0):
                raise ValueError(f"{name}={value:g}: must be 0 ({choices[0]}) or 1 ({choices[1]})")
            key = "controller" if name == "CTRL_TYPE" else "model"
            return "controller", json.dumps({"controller": tick.settings.controller, key: choices[int(value)]}).encode()
        st = tick.settings
        try:
            if name == "RHC_HORIZON":
                st = dataclasses.replace(st, horizon_s=value)
            elif name == "RHC_DT_PRED":
                st = dataclasses.replace(st, dt_pred_s=value)
            elif name.startswith("Q_"):
                q = list(st.q_diag)
                q[i - param_index("Q_R")] = value
                st = dataclasses.replace(st, q_diag=tuple(q))
            elif name.startswith("R_F"):
                r = list(st.r_diag)
                r[0 if name == "R_FS" else 1] = value
                st = dataclasses.replace(st, r_diag=tuple(r))
            elif name == "EST_TYPE":
                if value not in (0.0, 1.0):
                    raise ValueError(f"must be 0 (none) or 1 (kf), got {value:g}")
                st = dataclasses.replace(st, estimator="kf" if value == 1.0 else "none")
            else:  # KF_*
                field = {"KF_BIAS_RATE": "bias_rate", "KF_FORCE_RATE": "force_rate", "KF_ACCEL_STD": "accel_std"}[name]
                st = dataclasses.replace(st, kf=dataclasses.replace(st.kf, **{field: value}))
            tick.set_settings(st)
        except ValueError as exc:
            raise ValueError(f"{name}={value:g}: {exc}") from None
        return None
