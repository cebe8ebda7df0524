"""Flight scenarios: what is flown, and the one feasibility check of a whole experiment.

A :class:`Scenario` says what is flown (vehicle, circle, initial state, duration); a
:class:`ScenarioSpec` adds how it is controlled and the true plant and sensor (the settings of
:mod:`rhcflight.common.settings`, re-exported here). Both are shared by ``rhc-sim``, ``rhc-sitl``
and ``rhc-autopilot`` so that every process reads the same scenario the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from .fences import check_circle_against_fences, check_start_outside
from .mission import mission_from_legs
from .reference import ReferenceCircle, check_reference, reference_circle
from .settings import (PAPER_Q, PAPER_R, PAPER_RHC, ControllerSettings, EstimatorSettings, PlantSettings,
                       SensorSettings, kf_for_sensor)
from .vehicle import MVWT, VehicleParams

__all__ = [
    "Scenario",
    "ControllerSettings",
    "PlantSettings",
    "SensorSettings",
    "EstimatorSettings",
    "kf_for_sensor",
    "check_flight",
    "realtime_compute_estimate_ms",
    "MAX_DURATION_S",
    "MIN_HORIZON_S",
    "ScenarioSpec",
    "PAPER_Q",
    "PAPER_R",
    "PAPER_RHC",
    "BUILTIN_SCENARIOS",
    "builtin_scenario",
    "example1",
    "example2",
]


def _finite(name: str, value, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name}={value!r} must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}={value!r} must be finite")
    if positive and value <= 0.0:
        raise ValueError(f"{name}={value!r} must be > 0")
    return value


@dataclass(frozen=True)
class Scenario:
    """What is flown.

    Attributes
    ----------
    name : str
    circle : ReferenceCircle
        The reference (carries the vehicle parameters the controller designs for).
    z0 : tuple of 6 floats
        Initial polar state ``(r, beta, theta, rdot, betadot, thetadot)`` of the true plant.
    duration_s : float
        Flight length, s.
    mission : tuple of Leg
        A mission of circles flown from the start (common/mission.py; ``--mission``, a scenario
        file's ``mission``): its first leg replaces ``circle`` at t = 0. Empty: ``circle`` alone.
    """

    name: str
    circle: ReferenceCircle
    z0: tuple[float, float, float, float, float, float]
    duration_s: float = 30.0
    mission: tuple = ()

    def __post_init__(self) -> None:
        z0 = tuple(_finite(f"z0[{i}]", v) for i, v in enumerate(self.z0))
        if len(z0) != 6:
            raise ValueError(f"z0 has {len(z0)} entries; it must have 6 (r, beta, theta, rdot, betadot, thetadot)")
        if z0[0] <= 0.0:
            raise ValueError(f"z0 radius r={z0[0]} m must be > 0")
        object.__setattr__(self, "z0", z0)
        _finite("duration_s", self.duration_s, positive=True)

    @property
    def params(self) -> VehicleParams:
        return self.circle.params


def _checked_circle(rho, xi, beta0, params) -> ReferenceCircle:
    # the circle is checked first: the examples' start follows it, and a circle off the floor
    # (--rho 0.5) must be refused as such, not as a start at r = -0.5 m
    return check_reference(reference_circle(rho, xi, beta0, params))


def example1(params: VehicleParams = MVWT, rho: float = 2.0, xi: float = 0.7, beta0: float = 0.0) -> Scenario:
    """Example 1 (linear regime): ``Z(0) = (rho + 1, beta_r0, theta_r0, 0, 0, 0)``."""
    c = _checked_circle(rho, xi, beta0, params)
    return Scenario("example1", c, (rho + 1.0, beta0, c.theta0, 0.0, 0.0, 0.0))


def example2(params: VehicleParams = MVWT, rho: float = 2.0, xi: float = 0.7, beta0: float = 0.0) -> Scenario:
    """Example 2 (nonlinear regime): ``Z(0) = (rho - 1, beta_r0 - 3 pi/4, theta_r0, 0, 0, 0)``."""
    c = _checked_circle(rho, xi, beta0, params)
    return Scenario("example2", c, (rho - 1.0, beta0 - 3.0 * math.pi / 4.0, c.theta0, 0.0, 0.0, 0.0))


BUILTIN_SCENARIOS = {"example1": example1, "example2": example2}


def builtin_scenario(name: str, **kw) -> Scenario:
    try:
        return BUILTIN_SCENARIOS[name](**kw)
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; built-in ones are {sorted(BUILTIN_SCENARIOS)}") from None


@dataclass(frozen=True)
class ScenarioSpec:
    """A whole experiment: what is flown, how it is controlled, the true plant and its sensor."""

    scenario: Scenario
    settings: ControllerSettings = ControllerSettings()
    plant: PlantSettings = PlantSettings()
    sensor: SensorSettings = SensorSettings()


#: The longest flight, s (a week): time_usec and every accumulator stay exact far beyond it.
MAX_DURATION_S = 7 * 86400.0
#: The shortest RHC horizon, s.
MIN_HORIZON_S = 1.0


def realtime_compute_estimate_ms(settings: ControllerSettings) -> float:
    """A per-tick compute estimate, ms: the RHC's N = 30 tick is ~0.9 ms on a 2-core machine with
    the estimator (docs/results.md), growing about linearly in N; LQR ~0.3 ms."""
    if settings.controller == "lqr":
        return 0.3
    return 0.3 + 0.02 * settings.n_pred


def _check_mission(sc: Scenario, st: ControllerSettings) -> None:
    """Each leg of the scenario's mission by the circle's rules (the floor, the trim, the fences)."""
    if not sc.mission:
        return
    mission = mission_from_legs(sc.mission, sc.circle.xi)
    for k, leg in enumerate(mission.legs):
        try:
            check_reference(ReferenceCircle(leg.rho, leg.xi, 0.0, sc.params))
            check_circle_against_fences(leg.rho, st.keepouts, st.inclusion)
        except ValueError as exc:
            raise ValueError(f"--mission legs.{k}: {exc}") from None


def check_flight(spec: "ScenarioSpec", *, realtime: bool = False, speed: float = 1.0,
                 position: tuple[float, float] | None | bool = None) -> "ScenarioSpec":
    """The one feasibility check of every entry point (command line, scenario file; the Zenoh
    commands check their circle by the same :func:`check_reference`). Raises ValueError naming the
    option, the value and the limit; returns ``spec`` unchanged.

    Rules:

    - the circle on the floor with its trim forces within the margin (:func:`check_reference`);
    - the start ``z0`` on the floor, ``r`` in ``[r_min, r_max]``;
    - a mission's legs (:attr:`Scenario.mission`) each by the circle's rules; the circle clear of
      the fences and the vehicle (at ``z0``, or at ``position`` in flight; ``False``: not checked,
      the fences unchanged) outside them (:mod:`rhcflight.common.fences`);
    - the duration a whole number (>= 1) of ticks, at most :data:`MAX_DURATION_S`;
    - the tick a whole number of the plant's integration steps;
    - RHC: the horizon at least :data:`MIN_HORIZON_S` = 1 s, about the MVWT's velocity time
      constant ``m / eta`` = 1.1 s (a plan much shorter cannot see the floor before it is too late
      to brake: 0.1 s flew 0.65 m into the obstacle), and the tick no longer than the prediction step (a plan's
      first step must last a tick: 1 s ticks failed 25 of 30 QPs);
    - real time: the compute estimate (:func:`realtime_compute_estimate_ms`) within half a
      wall-clock tick (a 50 s horizon took 553 ms per 20 ms tick).
    """
    sc, st, pl = spec.scenario, spec.settings, spec.plant
    p = sc.params
    check_reference(sc.circle)
    r0 = sc.z0[0]
    if not (p.r_min <= r0 <= p.r_max):
        raise ValueError(f"--z0 radius r={r0:g} m is off the floor: it must lie in [r_min={p.r_min:g}, "
                         f"r_max={p.r_max:g}] m")
    # the fences: the circle clear of them, the vehicle (at the start, or in flight) outside them
    check_circle_against_fences(sc.circle.rho, st.keepouts, st.inclusion)
    _check_mission(sc, st)
    if position is not False:  # False: a change in flight that leaves the fences as they are
        x, y = position if position is not None else (r0 * math.cos(sc.z0[1]), r0 * math.sin(sc.z0[1]))
        check_start_outside(x, y, st.keepouts, st.inclusion)
    tick = st.tick_s
    n = sc.duration_s / tick
    if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 1:
        raise ValueError(f"--duration {sc.duration_s:g} s must be a whole number (>= 1) of ticks of {tick:g} s")
    if sc.duration_s > MAX_DURATION_S:
        raise ValueError(f"--duration {sc.duration_s:g} s exceeds the limit of {MAX_DURATION_S:g} s (a week)")
    m = tick / pl.dt_int_s
    if abs(m - round(m)) > 1e-6 or round(m) < 1:
        raise ValueError(f"--tick {tick:g} s must be a whole number (>= 1) of the plant's integration steps of "
                         f"{pl.dt_int_s:g} s")
    if st.controller == "rhc":
        if st.horizon_s < MIN_HORIZON_S - 1e-9:
            raise ValueError(f"--horizon {st.horizon_s:g} s is too short to see the floor: it must be at least "
                             f"{MIN_HORIZON_S:g} s (about the vehicle's velocity time constant m/eta = "
                             f"{p.m / p.eta:.2f} s)")
        if tick > st.dt_pred_s + 1e-9:
            raise ValueError(f"--tick {tick:g} s must not exceed --dt-pred {st.dt_pred_s:g} s: a plan's first step "
                             f"must last at least a tick")
    if realtime:
        est, budget = realtime_compute_estimate_ms(st), 0.5e3 * tick / speed
        if est > budget:
            raise ValueError(f"--horizon {st.horizon_s:g} s (N = {st.n_pred} steps) needs ~{est:.1f} ms a tick, over "
                             f"half a wall-clock tick ({budget:.1f} ms at --tick {tick:g} s, --speed {speed:g}) in "
                             f"real time")
    return spec
