"""``make_controller``: the controller the settings ask for (above both controllers, so that
neither imports the other's module)."""

from __future__ import annotations

from .control import LqrController
from .reference import ReferenceCircle
from .rhc import RecedingHorizonController
from .scenario import ControllerSettings

__all__ = ["make_controller"]


def make_controller(circle: ReferenceCircle, settings: ControllerSettings):
    """An :class:`~rhcflight.autopilot.control.LqrController` or a
    :class:`~rhcflight.autopilot.rhc.RecedingHorizonController`, from ``settings.controller``."""
    if settings.controller == "lqr":
        return LqrController(circle, settings)
    return RecedingHorizonController(circle, settings)
