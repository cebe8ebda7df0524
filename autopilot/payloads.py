"""The ground-station command payloads' schemas (pydantic): strict types, no extra fields.

Imported by :mod:`rhcflight.autopilot.commands` when it parses its first payload, so that the
autopilot does not pay for pydantic before it flies.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["Circle", "Controller", "Param", "Fence", "MissionLeg", "Mission"]


class _Command(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class Circle(_Command):
    rho: float
    xi: float
    beta0: float | None = None


class Controller(_Command):
    controller: Literal["rhc", "lqr"]
    model: Literal["ltv", "lti"] | None = None


class Fence(_Command):
    """The flight's whole fence set, replacing the last (docs/fences.md): keep-out discs and an
    optional inclusion circle, each ``[x, y, radius]`` in the floor frame, m."""

    keepouts: list[Annotated[list[float], Field(min_length=3, max_length=3)]] = []
    inclusion: Annotated[list[float], Field(min_length=3, max_length=3)] | None = None


class Param(_Command):
    name: str
    value: float



class MissionLeg(_Command):
    """One circle of a ``cmd/mission``: radius ``rho`` (m), rate ``xi`` (rad/s, signed; default
    the leg before's, the first's the circle flown), flown ``turns`` or ``time_s`` once reached
    (neither: for good, the last leg only)."""

    rho: float
    xi: float | None = None
    turns: float | None = None
    time_s: float | None = None


class Mission(_Command):
    """``cmd/mission`` (docs/zenoh.md): ``legs`` replace the mission (``[]`` clears it) and, with
    ``start`` (default), fly it from its first leg; without ``legs``, ``start`` flies the mission
    held from ``item`` (default: the leg it was on) and ``pause`` leaves it for the circle flown."""

    legs: Annotated[list[MissionLeg], Field(max_length=32)] | None = None
    start: bool = True
    item: Annotated[int, Field(ge=0)] | None = None
    pause: bool = False
