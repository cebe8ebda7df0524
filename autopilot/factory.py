"""``make_controller``: the controller the settings ask for (above both controllers, so that
neither imports the other's module)."""

from __future__ import annotations

import dataclasses

from .control import LqrController
from .estimator import OffsetFreeController
from .fan_kf import FanGainKF
from rhcflight.common.reference import ReferenceCircle
from .rhc import RecedingHorizonController
from rhcflight.common.scenario import ControllerSettings

__all__ = ["make_controller", "compensator_refusal", "COMPENSATOR_MAY_CHANGE"]

#: Settings the compensator's RHC does not fly (its QP has no fences, no update_s scheme, no rate
#: limit; its cost is the compensator's, not a gain's).
_NOT_WITH_A_COMPENSATOR = ("keepouts", "inclusion", "update_s", "force_continuity", "force_rate_limit", "gain")


#: What a compensator's flight may change in flight: its plan's horizon and step, the QP's
#: tuning, the budget and the GCS-lost failsafe. The rest is the compensator's (its cost and
#: observer: controller, estimator, q_diag/r_diag, gain) or not flown by its RHC (fences, ...).
COMPENSATOR_MAY_CHANGE = ("horizon_s", "dt_pred_s", "tuning", "time_budget_s", "gcs_lost", "gcs_lost_s")


def compensator_refusal(old: ControllerSettings, new: ControllerSettings) -> str | None:
    """Why ``new`` cannot replace ``old`` in a flight that flies a compensator (None: it can, or
    no compensator is flown)."""
    if old.compensator is None:
        return None
    changed = [f.name for f in dataclasses.fields(old)
               if f.name not in COMPENSATOR_MAY_CHANGE and getattr(old, f.name) != getattr(new, f.name)]
    if not changed:
        return None
    return (f"the vehicle flies the compensator {old.compensator}: {', '.join(changed)} cannot change in flight "
            f"(the cost and the observer are the compensator's; what may change: {', '.join(COMPENSATOR_MAY_CHANGE)})")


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
