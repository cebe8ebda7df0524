"""The in-process flight harness: the true plant and a controller in one process, no IPC.

The one place that puts a plant (``sitl.plant``) and a controller (``autopilot``) in one
process: ``rhc-sim``, the sweep, the oracle's open-loop flights, the benchmarks and the
controller tests fly through :func:`run_spec` / :func:`fly`.

The plant owns time: each tick the controller gets the state at ``t_k`` and its command is held
(zero-order hold) while the plant integrates to ``t_k + tick``. The controller is timed here,
state in to command out, with ``time.perf_counter``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rhcflight.autopilot.factory import make_controller
from rhcflight.autopilot.reference import ReferenceCircle
from rhcflight.autopilot.scenario import ControllerSettings, Scenario, ScenarioSpec
from rhcflight.autopilot.summary import merge, plant_fields, summary_head, tracking_fields
from rhcflight.autopilot.vehicle import VehicleParams, cartesian_to_polar

from rhcflight.sitl.plant import Plant, apply_actuators

__all__ = ["FlightLog", "fly", "summarize", "run_spec"]


@dataclass
class FlightLog:
    """Everything recorded during a one-process flight (arrays stacked at the end)."""

    t: np.ndarray  # (k,) tick times, s
    Z: np.ndarray  # (k, 6) polar state at each tick
    X: np.ndarray  # (k, 6) Cartesian state at each tick
    forces_raw: np.ndarray  # (k, 2) controller command, N
    forces_applied: np.ndarray  # (k, 2) what the fans produced, N
    compute_s: np.ndarray  # (k,) controller time per tick, s
    X_steps: np.ndarray  # (n, 6) Cartesian state at every integration step, initial included
    circles: list = field(repr=False, default_factory=list)
    qp_failures: int = 0
    wall_s: float = 0.0


def fly(
    scenario: Scenario,
    settings: ControllerSettings,
    *,
    plant_params: VehicleParams | None = None,
    dt_int: float = 1e-3,
    controller=None,
    reference_changes: list[tuple[float, ReferenceCircle]] = (),
) -> FlightLog:
    """Fly ``scenario`` with the controller ``settings`` describe; return the log.

    Parameters
    ----------
    plant_params : VehicleParams, optional
        The true vehicle, when it differs from the nominal one the controller designs for.
    dt_int : float
        Plant integration step, s.
    controller : optional
        A ready controller (its reference is the scenario's circle); built from settings if None.
    reference_changes : list of (t, circle)
        New circles, each given to the controller at the first tick at or after its time.
    """
    tick = settings.tick_s
    n_ticks = int(round(scenario.duration_s / tick))
    if abs(n_ticks * tick - scenario.duration_s) > 1e-9 * max(1.0, scenario.duration_s):
        raise ValueError(f"duration {scenario.duration_s} s must be a whole number of ticks of {tick} s")
    true_params = plant_params or scenario.params
    plant = Plant(true_params, scenario.z0, dt_int)
    n_sub = plant.substeps(tick)
    ctrl = controller or make_controller(scenario.circle, settings)

    t = np.arange(n_ticks) * tick
    Z = np.empty((n_ticks, 6))
    X = np.empty((n_ticks, 6))
    raw = np.empty((n_ticks, 2))
    applied = np.empty((n_ticks, 2))
    compute = np.empty(n_ticks)
    X_steps = np.empty((n_ticks * n_sub + 1, 6))
    X_steps[0] = plant.X
    qp_failures = 0
    beta = scenario.z0[1]
    changes = sorted(reference_changes, key=lambda tc: tc[0])
    circle = scenario.circle
    circles = []
    wall0 = time.perf_counter()
    for k in range(n_ticks):
        while changes and changes[0][0] <= t[k] + 1e-9:
            circle = changes.pop(0)[1]
            ctrl.set_reference(circle)
        circles.append(circle)
        X[k] = plant.X
        Z[k] = cartesian_to_polar(plant.X, beta_near=beta)
        beta = Z[k, 1]
        c0 = time.perf_counter()
        out = ctrl.step(t[k], Z[k])
        compute[k] = time.perf_counter() - c0
        raw[k] = out.forces
        applied[k] = apply_actuators(out.forces, true_params)
        qp_failures += int(out.qp_failed)
        X_steps[1 + k * n_sub : 1 + (k + 1) * n_sub] = plant.advance(applied[k], tick)
    wall = time.perf_counter() - wall0
    return FlightLog(
        t=t, Z=Z, X=X, forces_raw=raw, forces_applied=applied, compute_s=compute, X_steps=X_steps, circles=circles,
        qp_failures=qp_failures, wall_s=wall,
    )


def summarize(log: FlightLog, scenario: Scenario, settings: ControllerSettings, Q, R,
              true_params: VehicleParams | None = None) -> dict:
    """The flight summary (design notes, section 3) of a one-process flight."""
    p = true_params or scenario.params
    head = summary_head(scenario, settings, len(log.t))
    track = tracking_fields(
        log.t, log.Z, log.forces_raw, log.circles, Q, R, settings.tick_s, log.compute_s,
        qp_failures=log.qp_failures,
        # No real-time deadline in one process: count the ticks that would have missed one.
        deadline_misses=int(np.count_nonzero(log.compute_s > settings.tick_s)),
    )
    return merge(head, plant_fields(log.X_steps, log.forces_applied, p), track, {"wall_s": log.wall_s})


def run_spec(spec: ScenarioSpec, *, controller=None):
    """Fly a spec in one process; return ``(summary, log, controller)``."""
    ctrl = controller or make_controller(spec.scenario.circle, spec.settings)
    true_params = spec.plant.true_params(spec.scenario.params)
    log = fly(spec.scenario, spec.settings, plant_params=true_params, dt_int=spec.plant.dt_int_s, controller=ctrl)
    return summarize(log, spec.scenario, spec.settings, ctrl.Q, ctrl.R, true_params), log, ctrl
