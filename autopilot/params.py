"""The autopilot's parameters: the knobs with a parameter name (:mod:`rhcflight.common.knobs`,
declared on their settings' fields) and the read-only constants, with type, unit and range in
flight (ArduPilot's ``AP_Param`` ``var_info`` with its ``@Range`` is the model).

Pure (no sockets). :data:`PARAMS` is the one table that everything about parameters comes from:

- MAVLink ``PARAM_*`` (``autopilot.gcs``): the index of a parameter is its place in the table;
  values travel as float32 with the MAVLink type REAL32 or INT32 (ints cast to float: the
  ``PARAM_ENCODE_C_CAST`` convention ArduPilot and MAVProxy use);
- Zenoh's ``cmd/param`` and the read-only ``params`` key, and the ranges of ``cmd/circle``'s
  fields (``autopilot.commands``);
- ``--params FILE`` (:func:`read_param_file`, range-checked with the file's line);
- the table in ``docs/mavlink.md`` (:func:`markdown_table`; ``python -m rhcflight.autopilot.params``
  prints it, and a test keeps the document equal to it);
- a ground station's parameter metadata (:func:`param_metadata`, QGroundControl's JSON schema).

Every write goes through :meth:`Param.check` first (a value outside the range is refused with the
name, the value and the limit, and nothing changes), then through the command layer's own rules
(the circle's feasibility, the flight's check). The ranges are chosen so that no accepted value
can make a later command fail: every corner of them is flown in ``tests/faults/test_isolation.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from rhcflight.common.reference import MAX_PHASE_RAD
from rhcflight.common.settings import SECTIONS

__all__ = ["Param", "ParamError", "PARAMS", "REAL32", "INT32", "param", "param_index", "param_values",
           "read_param_file", "markdown_table", "param_metadata", "STALE_TICKS", "MAX_PHASE_RAD"]

#: MAV_PARAM_TYPE values.
INT32, REAL32 = 6, 9
#: Real time: this many ticks without a new state is a stale link (the open-loop failsafe).
STALE_TICKS = 5


class ParamError(ValueError):
    """A parameter value refused: the message names the parameter, the value and the limit."""


@dataclass(frozen=True)
class Param:
    """One parameter.

    Attributes
    ----------
    name : str
        At most 16 characters (MAVLink's ``param_id``).
    kind : int
        :data:`REAL32` or :data:`INT32`.
    unit : str
    lo, hi : float
        The closed range a written value must lie in.
    meaning : str
        One line for the docs and the ground station.
    target : str
        What it reads and writes: ``circle.<field>``, ``settings.<field>`` (``settings.q_diag.3``
        an element, ``settings.kf.bias_rate`` a nested field) or ``const`` (read only).
    choices : tuple of str
        An INT32 enumeration: the value ``k`` means ``choices[k]``.
    writable : bool
    nonzero : bool
        Zero is refused (a circle's rate).
    value : float or None
        The value of a ``const`` parameter.
    """

    name: str
    kind: int
    unit: str
    lo: float
    hi: float
    meaning: str
    target: str
    choices: tuple[str, ...] = ()
    writable: bool = True
    nonzero: bool = False
    value: float | None = None

    def check(self, value) -> float:
        """``value`` as a float if it may be written, else :class:`ParamError` with the reason."""
        if not self.writable:
            raise ParamError(f"{self.name}: read only")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(f"{self.name}={value!r}: not a number")
        v = float(value)
        if not math.isfinite(v):
            raise ParamError(f"{self.name}={v}: not finite")
        unit = f" {self.unit}" if self.unit else ""
        if self.choices:
            if v not in range(len(self.choices)):
                options = ", ".join(f"{k} ({c})" for k, c in enumerate(self.choices))
                raise ParamError(f"{self.name}={v:g}: must be one of {options}")
            return v
        if not (self.lo <= v <= self.hi):
            raise ParamError(f"{self.name}={v:g}{unit}: must lie in [{self.lo:g}, {self.hi:g}]{unit}")
        if self.nonzero and v == 0.0:
            raise ParamError(f"{self.name}=0: must not be zero")
        if self.kind == INT32 and v != int(v):
            raise ParamError(f"{self.name}={v:g}: must be a whole number")
        return v

    def setting(self, value: float):
        """The checked wire value as the setting holds it: a choice's name, an int, or a float."""
        if self.choices:
            return self.choices[int(value)]
        return int(value) if self.kind == INT32 else value

    def read(self, view) -> float:
        """The value now, from anything with ``circle`` and ``settings`` (a flight or its view)."""
        if self.target == "const":
            return float(self.value)
        obj = view
        for part in self.target.split("."):
            obj = obj[int(part)] if part.isdigit() else getattr(obj, part)
        return float(self.choices.index(obj)) if self.choices else float(obj)

    @property
    def range_text(self) -> str:
        if self.choices:
            return ", ".join(f"{k} {c.upper()}" for k, c in enumerate(self.choices))
        if not self.writable:
            return "read only"
        return f"[{self.lo:g}, {self.hi:g}]" + (", not 0" if self.nonzero else "")


def _declared() -> tuple[Param, ...]:
    """A parameter for every knob with a ``param`` name (one per element of a vector), in the
    order of :data:`~rhcflight.common.settings.SECTIONS` and their fields."""
    out = []
    for sec in SECTIONS:
        if sec.view is None:
            continue
        for field, spec, _ in sec.knobs():
            lo, hi = (spec.flight_range if spec.params else (0.0, 0.0))
            kind = INT32 if spec.choices or spec.kind is int else REAL32
            for k, name in enumerate(spec.params):
                target, meaning = f"{sec.view}.{field}", spec.meaning
                if len(spec.params) > 1:
                    target, meaning = f"{target}.{k}", f"{meaning}: {spec.elements[k]}"
                out.append(Param(name, kind, spec.unit, lo, hi, meaning, target, choices=spec.choices,
                                 nonzero=spec.nonzero))
    return tuple(out)


#: Every parameter, in index order: the knobs' (:mod:`rhcflight.common.settings`) and the
#: constants'. Their ranges in flight keep the weights within six decades of each other (OSQP
#: failed to set up with Q_BETA = 3.4e38; Q = 0 left the LQR undetectable and every later circle
#: unflyable) and the filter's rates its covariance finite at 50 Hz.
PARAMS: tuple[Param, ...] = _declared() + (
    Param("FS_STALE_TICKS", INT32, "ticks", STALE_TICKS, STALE_TICKS,
          "real time: ticks without a state before the open-loop failsafe", "const", writable=False, value=STALE_TICKS),
)
_BY_NAME = {p.name: i for i, p in enumerate(PARAMS)}
if any(len(p.name) > 16 for p in PARAMS):  # a table invariant (MAVLink's param_id), checked at import
    raise RuntimeError("a parameter name is longer than MAVLink's 16 characters")


def param_index(name: str) -> int | None:
    """The index of ``name`` in :data:`PARAMS`, or None."""
    return _BY_NAME.get(name)


def param(name: str) -> Param:
    """The declaration of ``name`` (KeyError for an unknown one)."""
    return PARAMS[_BY_NAME[name]]


def param_values(view) -> list[tuple[str, float, int]]:
    """``(name, value, type)`` of every parameter, in index order, read from a flight or its view."""
    return [(p.name, p.read(view), p.kind) for p in PARAMS]


def read_param_file(path, skipped: list | None = None) -> list[tuple[int, str, float]]:
    """``(line number, name, value)`` of a parameter file in MAVProxy's ``param save`` format:
    one ``NAME VALUE`` a line (whitespace or a comma between), ``#`` comments, blank lines.

    A read-only parameter is skipped (MAVProxy saves every parameter it fetched), and a note on it
    (the line, and whether the file's value differs from the autopilot's) appended to ``skipped``.

    Raises ValueError naming the file, the line and what is wrong with it: an unknown name, a value
    that is not a number or lies outside the parameter's range (the command layer then applies the
    rules that depend on the flight: the circle's feasibility, the horizon's steps).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"--params {str(path)!r}: {getattr(exc, 'strerror', None) or exc}") from None
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        where = f"--params {str(path)!r} line {n}"
        parts = line.split()
        if len(parts) != 2:
            raise ValueError(f"{where}: expected 'NAME VALUE', got {line[:80]!r}")
        name, raw = parts
        i = param_index(name)
        if i is None:
            raise ValueError(f"{where}: unknown parameter {name[:32]!r}")
        try:
            value = float(raw)
        except ValueError:
            raise ValueError(f"{where}: {name} value {raw[:32]!r} is not a number") from None
        p = PARAMS[i]
        if not p.writable:  # MAVProxy's `param save` writes the read-only ones too
            if skipped is not None:
                differs = "" if value == p.value else f", not the file's {value:g}"
                skipped.append(f"{where}: {name} is read only (its value is {p.value:g}{differs}): skipped")
            continue
        try:
            p.check(value)
        except ParamError as exc:
            raise ValueError(f"{where}: {exc}") from None
        out.append((n, name, value))
    return out


def markdown_table() -> str:
    """The parameter table of ``docs/mavlink.md``, generated from :data:`PARAMS`."""
    rows = ["| index | name | type | unit | range | meaning |", "|---|---|---|---|---|---|"]
    for i, p in enumerate(PARAMS):
        kind = "INT32" if p.kind == INT32 else "REAL32"
        rows.append(f"| {i} | `{p.name}` | {kind} | {p.unit} | {p.range_text} | {p.meaning} |")
    return "\n".join(rows)


def param_metadata(defaults=None) -> dict:
    """The parameters as QGroundControl's parameter metadata JSON (``version`` 1, one entry per
    parameter: name, type, units, min, max, enum values, read-only, description; ``default`` read
    from ``defaults``, anything with ``circle`` and ``settings``, when given)."""
    params = []
    for p in PARAMS:
        entry = {"name": p.name, "type": "Int32" if p.kind == INT32 else "Float", "shortDesc": p.meaning,
                 "units": p.unit, "readOnly": not p.writable}
        if p.choices:
            entry["values"] = [{"value": k, "description": c.upper()} for k, c in enumerate(p.choices)]
        else:
            entry["min"], entry["max"] = p.lo, p.hi
        if defaults is not None:
            entry["default"] = p.read(defaults)
        params.append(entry)
    return {"version": 1, "parameters": params}


if __name__ == "__main__":  # python -m rhcflight.autopilot.params: the docs table
    print(markdown_table())
