"""``make_controller``: the controller the settings ask for (above both controllers, so that
neither imports the other's module)."""

from __future__ import annotations

from .control import LqrController
from .estimator import OffsetFreeController
from .fan_kf import FanGainKF
from rhcflight.common.reference import ReferenceCircle
from .rhc import RecedingHorizonController
from rhcflight.common.scenario import ControllerSettings

__all__ = ["make_controller"]

#: Settings the compensator's RHC does not fly (its QP has no fences, no update_s scheme, no rate
#: limit; its cost is the compensator's, not a gain's).
_NOT_WITH_A_COMPENSATOR = ("keepouts", "inclusion", "update_s", "force_continuity", "force_rate_limit", "gain")


def make_controller(circle: ReferenceCircle, settings: ControllerSettings, compensator=None):
    """An :class:`~rhcflight.autopilot.control.LqrController` or a
    :class:`~rhcflight.autopilot.rhc.RecedingHorizonController` (with ``settings.tuning``), from
    ``settings.controller``, wrapped in an :class:`~rhcflight.autopilot.estimator.OffsetFreeController`
    when ``settings.estimator == "kf"``; with a ``compensator``
    (:class:`~rhcflight.autopilot.compensator.Compensator`), the RHC built from it
    (:class:`~rhcflight.autopilot.compensated_rhc.CompensatorRHC`: its own observer, no filter)."""
    if compensator is not None:
        if settings.controller != "rhc" or settings.estimator != "none":
            raise ValueError(f"a compensator is flown by its own RHC and observer: controller={settings.controller!r} "
                             f"and estimator={settings.estimator!r} must be 'rhc' and 'none'")
        default = ControllerSettings()
        given = [f for f in _NOT_WITH_A_COMPENSATOR if getattr(settings, f) != getattr(default, f)]
        if given:  # refused by name, never ignored
            raise ValueError(f"a compensator's RHC does not take {', '.join(given)} yet (docs/compensators.md, limits)")
        from .compensated_rhc import CompensatorRHC  # only for a compensator: the autopilot starts without it

        return CompensatorRHC(circle, settings, compensator)
    inner = (LqrController(circle, settings) if settings.controller == "lqr"
             else RecedingHorizonController(circle, settings))
    if settings.estimator != "kf":
        return inner
    kf = (FanGainKF(circle.params, settings.kf, max_step_s=settings.tick_s) if settings.kf.fan_model == "joint"
          else None)  # None: the additive filter
    return OffsetFreeController(inner, circle, settings, kf=kf)
