"""The ground-station command payloads' schemas (pydantic): strict types, no extra fields.

Imported by :mod:`rhcflight.autopilot.commands` when it parses its first payload, so that the
autopilot does not pay for pydantic before it flies.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

__all__ = ["Circle", "Controller", "Param"]


class _Command(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class Circle(_Command):
    rho: float
    xi: float
    beta0: float | None = None


class Controller(_Command):
    controller: Literal["rhc", "lqr"]
    model: Literal["ltv", "lti"] | None = None


class Param(_Command):
    name: str
    value: float


