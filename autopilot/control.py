"""The controller contract shared by LQR and the RHC (:class:`Controller`, its modes :class:`Mode`),
the LQR tracking law, and the cost design.

Every controller (this LQR law, :class:`rhcflight.autopilot.rhc.RecedingHorizonController`, either
wrapped in :class:`rhcflight.autopilot.estimator.OffsetFreeController`; built by
:func:`rhcflight.autopilot.factory.make_controller`; the oracle's open-loop forces) has the shape
:class:`Controller` states (as do-mpc's ``make_step``). Controllers are pure: they never read the
clock; the caller times them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np

from rhcflight.common.reference import ReferenceCircle, linearize_polar, tracking_error
from rhcflight.common.scenario import ControllerSettings
from .synthesis import lqr, synthesize_cost

__all__ = ["Controller", "ControlOutput", "Mode", "LqrController", "design_cost", "carry_over"]


class Mode(str, Enum):
    """What flew a tick: ``ControlOutput.mode`` and the telemetry's ``mode`` (a ``str``, so the
    JSON and every comparison with the text stay as they were)."""

    RHC = "rhc"  # a plan solved (or held between updates)
    LQR = "lqr"  # the LQR law
    FALLBACK_PLAN = "fallback_plan"  # no plan this tick: the previous one shifted
    FALLBACK_LQR = "fallback_lqr"  # no plan left: the saturated discrete LQR (or a controller fault's)
    OPEN_LOOP = "open_loop"  # no state (a stale link) or the oracle's forces: a plan flown without feedback

    def __str__(self) -> str:
        return self.value


@runtime_checkable
class Controller(Protocol):
    """The contract of a controller (the autopilot's tick, rhc-sim's harness and the estimator
    drive every controller through it).

    ``step(t, Z)`` plans from the polar state ``Z`` measured at time ``t`` and returns the tick's
    :class:`ControlOutput`; ``prepare(t)`` builds what it can of the tick at ``t`` once the answer
    is out (a controller with nothing to build ahead does nothing: ``PREPARES`` says which);
    ``set_reference(circle)`` changes the circle from the next step on; ``reference`` is the
    circle tracked (the summary's error is taken against it); ``applied(t, forces)`` tells it
    the forces really flown from ``t`` when they differ from its command (disarmed); ``Q``, ``R``
    are its cost weights (the summary's cost).
    """

    PREPARES: bool
    Q: np.ndarray
    R: np.ndarray

    @property
    def reference(self): ...

    def step(self, t: float, Z) -> "ControlOutput": ...

    def prepare(self, t: float) -> None: ...

    def set_reference(self, circle) -> None: ...

    def applied(self, t: float, forces) -> None: ...


@dataclass(frozen=True)
class ControlOutput:
    """What a controller returns each tick.

    Attributes
    ----------
    forces : ndarray, shape (2,)
        Commanded fan forces ``(Fs, Fp)``, N, before the fans clip them (may lie outside
        ``[0, f_max]`` for LQR; the RHC keeps them inside).
    mode : Mode
        What flew it (a ``str``: ``"lqr"``, ``"rhc"``, ``"fallback_plan"``, ``"fallback_lqr"``,
        ``"open_loop"``).
    qp_status : str or None
        The solver's status (RHC), ``None`` for LQR.
    slack : float
        Largest radius-constraint slack of the plan, m (0 when every predicted state is inside).
    plan : ndarray or None
        Predicted polar states of the plan, shape ``(N + 1, 6)`` (RHC).
    plan_forces : ndarray or None
        Planned fan forces, shape ``(N, 2)`` (RHC).
    qp_failed : bool
        True when the QP did not solve this tick and a fallback was flown.
    solver : str or None
        What solved this tick's QP (RHC): ``"riccati"`` (the structured solver's active set),
        ``"ipm"`` (its interior point), ``"osqp"``, ``"daqp"`` (the hard solver), or None (no
        QP solved: LQR, a held plan, a fallback).
    iterations : int
        The solver's iterations this tick: OSQP's, the interior point's, or the active set's
        passes (0: it did not run).
    hard_tick : bool
        The hard solver took this tick's QP.
    hold : str or None
        The hard-tick policy after this tick (RHC): ``"osqp"``, ``"hold"``, ``"retry"``
        (:class:`rhcflight.autopilot.hard_ticks.HardState`).
    """

    forces: np.ndarray
    mode: Mode
    qp_status: str | None = None
    slack: float = 0.0
    plan: np.ndarray | None = None
    plan_forces: np.ndarray | None = None
    qp_failed: bool = False
    solver: str | None = None
    iterations: int = 0
    hard_tick: bool = False
    hold: str | None = None

    @classmethod
    def solved(cls, forces, slack: float, plan, plan_forces, solver, iterations: int, hard_tick: bool,
               hold) -> "ControlOutput":
        """An RHC tick's output from its solved plan, every field given (the frozen ``__init__``
        sets each field through ``object.__setattr__``: ~5 us, every tick; this ~1.5)."""
        out = object.__new__(cls)
        out.__dict__.update(forces=forces, mode=Mode.RHC, qp_status="solved", slack=slack, plan=plan,
                            plan_forces=plan_forces, qp_failed=False, solver=solver, iterations=iterations,
                            hard_tick=hard_tick, hold=hold)
        return out

    def with_forces(self, gains) -> "ControlOutput":
        """This output commanding ``forces / gains`` (the plan's too): a plan in the forces the fans
        give, commanded to fans of those gains. (Built on this one's fields: ``dataclasses.replace``
        re-runs the frozen ``__init__``, ~8 us, every tick of the joint filter.)"""
        out = object.__new__(ControlOutput)
        out.__dict__.update(self.__dict__, forces=np.asarray(self.forces) / gains,
                            plan_forces=None if self.plan_forces is None else self.plan_forces / gains)
        return out


def carry_over(new, old):
    """``new``, the controller that replaces ``old`` in flight (a new circle's, new settings'),
    with what it carries over from it: its ``carry_from``, when it has one (a compensator's RHC:
    its integrators, autopilot/compensated_rhc.py); nothing otherwise. Returns ``new``."""
    carry = getattr(new, "carry_from", None)
    if carry is not None:
        carry(old)
    return new


def design_cost(settings: ControllerSettings, circle: ReferenceCircle) -> tuple[np.ndarray, np.ndarray]:
    """The stage weights ``(Q, R)``: the given diagonals, or by inverse optimality from a gain K."""
    if settings.gain is None:
        return settings.Q, settings.R
    A, B = linearize_polar(circle)
    syn = synthesize_cost(A, B, np.asarray(settings.gain))
    return syn.Q, syn.R


class LqrController:
    """Linear tracking law ``U = U_r + K (Z - Z_r)`` about the reference circle (eq. 20).

    ``K`` is the continuous LQR gain for ``(Q, R)``, or the user's gain when the settings carry
    one. The command is not clipped here: the fans clip it, as on the real vehicle.
    """

    #: Nothing to build ahead of a tick (the RHC's preparation phase): an estimator retargets it at once.
    PREPARES = False

    def __init__(self, circle: ReferenceCircle, settings: ControllerSettings):
        self.settings = settings
        self.Q, self.R = design_cost(settings, circle)
        self.set_reference(circle)

    def set_reference(self, circle: ReferenceCircle) -> None:
        same = getattr(self, "circle", None)
        if same is not None and circle.same_path(same):
            # only the phase or the bias moved: same linearization, same gain, the bias's trim
            self.circle = circle
            self._trim = np.array(circle.trim_forces)
            return
        if self.settings.gain is not None:
            self.K = np.asarray(self.settings.gain, dtype=float)
        else:
            A, B = linearize_polar(circle)
            self.K, _ = lqr(A, B, self.Q, self.R)
        self.circle = circle
        self._trim = np.array(circle.trim_forces)

    @property
    def reference(self) -> ReferenceCircle:
        """The circle tracked (the error of the summary is taken against it)."""
        return self.circle

    def applied(self, t: float, forces) -> None:
        """The forces really applied from ``t`` on: this law does not need them."""

    def prepare(self, t: float) -> None:
        """Nothing to build ahead of the tick at ``t`` (the RHC's preparation phase)."""

    def step(self, t: float, Z) -> ControlOutput:
        e = tracking_error(Z, self.circle, t)
        return ControlOutput(forces=self._trim + self.K @ e, mode=Mode.LQR)
