"""Every setting declared once, on its own field: a knob (ArduPilot's ``AP_Param`` ``var_info``
with its ``@Range`` and ``@Units`` is the model).

Pure (no I/O). A settings class is a frozen dataclass whose fields are declared with
:func:`knob`: the default, the meaning, the unit, the range, and where it can be set (a flag on the
command line, a key of its scenario file section, a parameter that MAVLink's ``PARAM_SET`` and
Zenoh's ``cmd/param`` write in flight). Everything else is generated from those declarations:

- the flight options of ``rhc-sim``, ``rhc-sitl``, ``rhc-autopilot`` (:mod:`rhcflight.common.options`);
- the scenario file's schema (:mod:`rhcflight.common.scenario_schema`);
- the parameter table (:mod:`rhcflight.autopilot.params`), with its range in flight;
- the settings' own checks (:meth:`Knob.check`, called by each class's ``__post_init__``: the
  messages name the value and the limit);
- the reference table ``docs/settings.md`` (:func:`markdown_table`; a test keeps it current).

A new tunable is one :func:`knob` field plus the code that uses it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Iterator

__all__ = ["Knob", "Section", "knob", "check_knobs", "knobs_of", "markdown_table", "KNOB"]

#: The key of a knob in its field's metadata.
KNOB = "rhcflight.knob"
#: Which processes' command lines take a knob: the controller's, the plant's, or both.
WHERE = ("control", "plant", "both", "sim", "autopilot", "flown")


@dataclass(frozen=True)
class Knob:
    """One setting's declaration (see :func:`knob` for the arguments)."""

    meaning: str
    kind: type = float
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    positive: bool = False
    nonzero: bool = False
    choices: tuple[str, ...] = ()
    size: int | tuple[int, int] | None = None
    optional: bool = False
    cli: str | None = None
    cli_for: str | None = None
    param: str | tuple[str, ...] | None = None
    flight: tuple[float, float] | None = None
    elements: tuple[str, ...] = ()
    scenario: bool = True

    # ------------------------------------------------------------------ checks
    def check(self, name: str, value) -> Any:
        """``value`` normalized (floats as float, vectors as tuples), or ValueError naming the
        field, the value and the limit."""
        if value is None:
            if self.optional:
                return None
            raise ValueError(f"{name} must be set")
        if isinstance(self.size, tuple):
            return self._matrix(name, value)
        if self.size is not None:
            if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != self.size:
                what = f" ({', '.join(self.elements)})" if self.elements else ""
                raise ValueError(f"{name}={value!r} must be {self.size} numbers{what}")
            return tuple(self._scalar(name, v) for v in value)
        return self._scalar(name, value)

    def _scalar(self, name: str, value):
        if self.choices:
            if value not in self.choices:
                raise ValueError(f"{name}={value!r} must be {_one_of(self.choices)}")
            return value
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ValueError(f"{name}={value!r} must be true or false")
            return value
        if self.kind is str:  # a file name (the choices' strings are above)
            if not isinstance(value, str) or not value.strip() or "\0" in value:
                raise ValueError(f"{name}={value!r} must be a file name")
            return value
        if self.kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name}={value!r} must be a whole number")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name}={value!r} must be a number")
        v = value if self.kind is int else float(value)
        if not math.isfinite(v):
            raise ValueError(f"{name}={v!r} must be finite")
        unit = f" {self.unit}" if self.unit else ""
        if self.positive and v <= 0:
            raise ValueError(f"{name}={v:g}{unit} must be > 0")
        if self.nonzero and v == 0:
            raise ValueError(f"{name}=0 must not be zero")
        if self.lo is not None and self.hi is not None and not (self.lo <= v <= self.hi):
            raise ValueError(f"{name}={v:g}{unit} must lie in [{self.lo:g}, {self.hi:g}]{unit}")
        if self.lo is not None and self.hi is None and v < self.lo:
            raise ValueError(f"{name}={v:g}{unit} must be >= {self.lo:g}{unit}")
        if self.hi is not None and self.lo is None and v > self.hi:
            raise ValueError(f"{name}={v:g}{unit} must be <= {self.hi:g}{unit}")
        return v

    def _matrix(self, name: str, value):
        rows, cols = self.size  # rows None: a list of any length of rows of cols numbers
        try:
            rows_ok = (len(value) == rows) if rows is not None else not isinstance(value, (str, bytes))
            shape_ok = rows_ok and all(not isinstance(row, (str, bytes)) and len(row) == cols for row in value)
            cells = [float(v) for row in value for v in row] if shape_ok else []
        except (TypeError, ValueError):
            shape_ok, cells = False, []
        if not shape_ok or not all(math.isfinite(v) for v in cells):
            what = f"a finite {rows} x {cols} matrix" if rows is not None else (
                f"a list of finite ({', '.join(self.elements) or cols})")
            raise ValueError(f"{name} must be {what}, got {value!r:.80}")
        return tuple(tuple(cells[r * cols:(r + 1) * cols]) for r in range(len(cells) // cols if cols else 0))

    # ------------------------------------------------------------------ descriptions
    @property
    def params(self) -> tuple[str, ...]:
        """The parameter names: one, one per element of a vector, or none."""
        if self.param is None:
            return ()
        return (self.param,) if isinstance(self.param, str) else tuple(self.param)

    @property
    def flight_range(self) -> tuple[float, float]:
        """The closed range a parameter write in flight must lie in."""
        if self.choices:
            return 0.0, float(len(self.choices) - 1)
        if self.flight is not None:
            return self.flight
        if self.lo is None or self.hi is None:
            raise ValueError(f"{self.params}: a parameter needs a closed range (flight=...)")
        return float(self.lo), float(self.hi)

    @property
    def range_text(self) -> str:
        if self.choices:
            return " \\| ".join(self.choices)
        if self.kind is bool:
            return "true \\| false"
        if self.kind is str:
            return "a file"
        parts = []
        if self.lo is not None and self.hi is not None:
            parts.append(f"[{self.lo:g}, {self.hi:g}]")
        elif self.positive and self.hi is not None:
            parts.append(f"(0, {self.hi:g}]")
        elif self.positive:
            parts.append("> 0")
        elif self.lo is not None:
            parts.append(f">= {self.lo:g}")
        elif self.hi is not None:
            parts.append(f"<= {self.hi:g}")
        if self.nonzero:
            parts.append("not 0")
        if isinstance(self.size, tuple):
            rows, cols = self.size
            parts.insert(0, f"{rows} x {cols}" if rows is not None else
                         f"a list of ({', '.join(self.elements)})" if self.elements else f"rows of {cols}")
        elif self.size is not None:
            parts.insert(0, f"{self.size} values" + (f" ({', '.join(self.elements)})" if self.elements else ""))
        return ", ".join(parts) or "any"


def _one_of(choices) -> str:
    quoted = [repr(c) for c in choices]
    return quoted[0] if len(quoted) == 1 else f"{', '.join(quoted[:-1])} or {quoted[-1]}"


def knob(default, meaning: str, *, kind: type | None = None, unit: str = "", range: tuple | None = None,
         positive: bool = False, nonzero: bool = False, choices: tuple[str, ...] = (), size=None,
         optional: bool | None = None, cli: str | None = None, cli_for: str | None = None,
         param: str | tuple[str, ...] | None = None, flight: tuple[float, float] | None = None,
         elements: tuple[str, ...] = (), scenario: bool = True):
    """A dataclass field declared as a setting.

    Parameters
    ----------
    default
        The value when nothing sets it (``None``: not set, for an ``optional`` knob).
    meaning : str
        One line for the help, the docs and the ground station.
    kind : type, optional
        ``float``, ``int``, ``bool`` or ``str`` (with ``choices``); inferred from a non-None default.
    unit : str
    range : (lo, hi), optional
        Closed bounds (either may be None) on the value, or on each element of a vector.
    positive, nonzero : bool
        ``> 0``; ``!= 0``.
    choices : tuple of str
        An enumeration; as a parameter (INT32) the value ``k`` means ``choices[k]``.
    size : int or (rows, cols), optional
        A vector of this many numbers, or a matrix (``rows`` None: a list of any length of rows,
        a repeatable flag on the command line).
    optional : bool, optional
        ``None`` allowed (default: when the default is None).
    cli : str, optional
        The command-line flag (``--horizon``); none: not on the command line.
    cli_for : {"control", "plant", "both", "sim", "autopilot", "flown"}, optional
        Which processes take the flag (default: the section's; ``sim``: rhc-sim alone,
        ``autopilot``: rhc-autopilot alone, ``flown``: the two that fly it).
    param : str or tuple of str, optional
        The parameter name (one per element of a vector), at most 16 characters (MAVLink's
        ``param_id``): written in flight by ``PARAM_SET`` and Zenoh's ``cmd/param``.
    flight : (lo, hi), optional
        The closed range of a write in flight, when narrower than ``range`` (or ``range`` is open):
        a change in mid-flight must leave every later command flyable.
    elements : tuple of str
        A vector's element names.
    scenario : bool
        A key of its section in a scenario file (default True).
    """
    if kind is None:
        sample = default[0] if isinstance(default, tuple) and default and size is not None else default
        kind = str if choices else type(sample) if sample is not None else float
    lo, hi = range if range is not None else (None, None)
    if cli_for is not None and cli_for not in WHERE:
        raise ValueError(f"cli_for={cli_for!r} must be one of {WHERE}")
    spec = Knob(meaning=meaning, kind=kind, unit=unit, lo=lo, hi=hi, positive=positive, nonzero=nonzero,
                choices=tuple(choices), size=size, optional=default is None if optional is None else optional,
                cli=cli, cli_for=cli_for, param=param, flight=flight, elements=tuple(elements), scenario=scenario)
    if spec.size is not None and isinstance(spec.size, int) and spec.params and len(spec.params) != spec.size:
        raise ValueError(f"{spec.params}: a vector of {spec.size} needs one parameter name per element")
    return dataclasses.field(default=default, metadata={KNOB: spec})


def knobs_of(cls) -> Iterator[tuple[str, Knob, Any]]:
    """``(field name, knob, default)`` of every knob field of a settings class, in field order."""
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(KNOB)
        if spec is not None:
            yield f.name, spec, f.default


def check_knobs(obj) -> None:
    """Check and normalize every knob field of the frozen dataclass ``obj`` in place (its
    ``__post_init__`` calls this first, then checks what depends on several fields)."""
    for name, spec, _ in knobs_of(type(obj)):
        object.__setattr__(obj, name, spec.check(name, getattr(obj, name)))


@dataclass(frozen=True)
class Section:
    """A settings class as a section of the settings.

    Attributes
    ----------
    name : str
        Its table in a scenario file (``[controller]``).
    cls : type
        The frozen dataclass.
    spec : str
        Where a :class:`~rhcflight.common.scenario.ScenarioSpec` holds it (``settings.kf``).
    view : str or None
        Where a flight (or its view) holds it, for the parameters (``settings.kf``); None: not
        settable in flight.
    where : {"control", "plant", "both"}
        Which processes' command lines take its flags (a knob's ``cli_for`` overrides it).
    title : str
        The heading of its flags in ``--help`` and of its table in the docs.
    """

    name: str
    cls: type
    spec: str
    view: str | None
    where: str
    title: str

    def knobs(self) -> Iterator[tuple[str, Knob, Any]]:
        return knobs_of(self.cls)

    def where_of(self, spec: Knob) -> str:
        return spec.cli_for or self.where


def _default_text(default) -> str:
    if default is None:
        return "unset"
    if isinstance(default, bool):
        return str(default).lower()
    if isinstance(default, float):
        return f"{default:g}"
    if isinstance(default, tuple):
        return ", ".join(_default_text(v) for v in default)
    return str(default)


def markdown_table(sections) -> str:
    """The settings reference (``docs/settings.md``): one table per section, generated from the
    declarations."""
    out = []
    for sec in sections:
        out += [f"### `[{sec.name}]`: {sec.title}", "",
                "| key | unit | range | default | command line | parameter | meaning |", "|---|---|---|---|---|---|---|"]
        for name, spec, default in sec.knobs():
            if not spec.scenario and spec.cli is None and not spec.params:
                continue
            key = f"`{name}`" if spec.scenario else f"{name} (not in a file)"
            cli = f"`{spec.cli}`" if spec.cli else ""
            params = ", ".join(f"`{p}`" for p in spec.params)
            if params and spec.flight is not None:
                params += f" in [{spec.flight[0]:g}, {spec.flight[1]:g}]"
            out.append(f"| {key} | {spec.unit} | {spec.range_text} | {_default_text(default)} | {cli} | {params} | "
                       f"{spec.meaning} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"
