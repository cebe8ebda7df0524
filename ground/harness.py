"""The in-process flight harness: the true plant and a controller in one process, no IPC.

The one place that puts a plant (``sitl.plant``) and a controller (``autopilot``) in one
process: ``rhc-sim``, the sweep, the oracle's open-loop flights, the benchmarks and the
controller tests fly through :func:`run_spec` / :func:`fly`.

The plant owns time: each tick the controller gets the state at ``t_k`` and its command is held
(zero-order hold) while the plant integrates to ``t_k + tick``. The controller is timed here,
state in to command out, with ``time.perf_counter``.
"""

from __future__ import annotations

import dataclasses
import gc
import time
from dataclasses import dataclass, field

import numpy as np

from rhcflight.autopilot.damage import fault_fields
from rhcflight.autopilot.factory import make_controller
from rhcflight.common.mission import MissionRun, mission_from_legs
from rhcflight.common.reference import ReferenceCircle
from rhcflight.common.scenario import ControllerSettings, PlantSettings, Scenario, ScenarioSpec, SensorSettings
from rhcflight.common.summary import (merge, plant_fields, realism_fields, summary_head, tracking_errors,
                                        tracking_fields)
from rhcflight.common.vehicle import VehicleParams, cartesian_to_polar

from rhcflight.sitl.simulator import SitlConfig, Simulator

__all__ = ["FlightLog", "fly", "summarize", "run_spec", "true_tracking", "capture_qps"]


@dataclass
class FlightLog:
    """Everything recorded during a one-process flight (arrays stacked at the end)."""

    t: np.ndarray  # (k,) tick times, s
    Z: np.ndarray  # (k, 6) polar state the controller flew at each tick (measured, or estimated)
    X: np.ndarray  # (k, 6) true Cartesian state at each tick
    forces_raw: np.ndarray  # (k, 2) controller command, N
    forces_applied: np.ndarray  # (k, 2) what the fans were told (clipped, lagged), N
    compute_s: np.ndarray  # (k,) controller time per tick, s (wall clock)
    X_steps: np.ndarray  # (n, 6) true Cartesian state at every integration step, initial included
    circles: list = field(repr=False, default_factory=list)  # the circle tracked at each tick (the target)
    commanded: list = field(repr=False, default_factory=list)  # the circle commanded at each tick
    qp_failures: int = 0
    wall_s: float = 0.0
    Z_true: np.ndarray | None = None  # (k, 6) true polar state at each tick
    bias: np.ndarray | None = None  # (k, 3) the estimator's disturbance (polar accelerations), if any
    Z_meas: np.ndarray | None = None  # (k, 6) the measured polar state (= Z without an estimator)
    compute_cpu_s: np.ndarray | None = None  # (k,) controller time per tick in its thread's CPU time (no preemption), s
    tick_s: float = 0.0
    legs: list | None = None  # a mission's legs (common/mission.py: MissionRun.legs_summary), if one was flown

    @classmethod
    def empty(cls, n_ticks: int, n_sub: int, estimating: bool, tick_s: float) -> "FlightLog":
        """A log of ``n_ticks`` ticks of ``n_sub`` integration steps each, to be filled in."""
        e = np.empty
        return cls(t=np.arange(n_ticks) * tick_s, Z=e((n_ticks, 6)), X=e((n_ticks, 6)), forces_raw=e((n_ticks, 2)),
                   forces_applied=e((n_ticks, 2)), compute_s=e(n_ticks), X_steps=e((n_ticks * n_sub + 1, 6)),
                   circles=[], Z_true=e((n_ticks, 6)), bias=np.zeros((n_ticks, 3)) if estimating else None,
                   Z_meas=e((n_ticks, 6)), compute_cpu_s=e(n_ticks), tick_s=tick_s)


def fly(
    scenario: Scenario,
    settings: ControllerSettings,
    *,
    plant: PlantSettings = PlantSettings(),
    sensor: SensorSettings = SensorSettings(),
    seed: int = 0,
    controller=None,
    reference_changes: list[tuple[float, ReferenceCircle]] = (),
) -> FlightLog:
    """Fly ``scenario`` with the controller ``settings`` describe; return the log.

    The plant is the SITL's own pure core (:class:`rhcflight.sitl.simulator.Simulator`: the true
    vehicle, its fans, its disturbances and its sensor, seeded by ``seed``), so one process and
    two fly the same plant.

    Parameters
    ----------
    plant : PlantSettings
        The true vehicle, when it differs from the nominal one the controller designs for.
    sensor : SensorSettings
        What the controller measures (default: the true state every tick).
    controller : optional
        A ready controller (its reference is the scenario's circle); built from settings if None.
    reference_changes : list of (t, circle)
        New circles, each given to the controller at the first tick at or after its time.
    """
    tick = settings.tick_s
    n_ticks = int(round(scenario.duration_s / tick))
    if abs(n_ticks * tick - scenario.duration_s) > 1e-9 * max(1.0, scenario.duration_s):
        raise ValueError(f"duration {scenario.duration_s} s must be a whole number of ticks of {tick} s")
    sim = Simulator(SitlConfig(ScenarioSpec(scenario, settings, plant, sensor), seed=seed))
    ctrl = controller or make_controller(scenario.circle, settings)
    log = FlightLog.empty(n_ticks, int(round(tick / plant.dt_int_s)), hasattr(ctrl, "bias"), tick)
    log.X_steps[0] = sim.plant.X
    changes = sorted(reference_changes, key=lambda tc: tc[0])
    run = None
    if scenario.mission:  # its first leg from t = 0, the next ones as the legs end (MissionRun.update)
        run = MissionRun(mission_from_legs(scenario.mission, scenario.circle.xi), ctrl.Q, ctrl.R, tick,
                         scenario.params.f_max)
        leg = run.start(0.0)
        changes.insert(0, (0.0, scenario.circle.retarget(leg.rho, leg.xi, 0.0)))
    # What exists now (modules, solvers, earlier flights' survivors) frozen out of the garbage
    # collector's reach, so that its full collections do not land inside a tick: a sweep worker's
    # took 45-50 ms of one tick's CPU time in a later flight.
    gc.collect()
    gc.freeze()
    try:
        _fly_ticks(sim, ctrl, log, changes, scenario.z0[1], scenario.circle, run)
    finally:
        gc.unfreeze()  # within the collector's reach again after the flight: cycles frozen for good would leak
    log.legs = run.legs_summary() if run is not None else None
    return log


def _fly_ticks(sim, ctrl, log: FlightLog, changes: list, beta0: float, commanded: ReferenceCircle,
               run: MissionRun | None = None) -> None:
    """The flight's ticks into ``log`` (the plant owning time: zero-order hold per tick)."""
    n_ticks, t, n_sub = len(log.t), log.t, (len(log.X_steps) - 1) // len(log.t)
    prepare = ctrl.prepare  # the Controller contract (control.py): a no-op where nothing is built ahead
    estimating = log.bias is not None
    beta = beta_true = beta0
    wall0 = time.perf_counter()
    for k in range(n_ticks):
        while changes and changes[0][0] <= t[k] + 1e-9:
            commanded = changes.pop(0)[1]
            ctrl.set_reference(commanded)
        log.commanded.append(commanded)
        log.X[k] = sim.plant.X
        log.Z_true[k] = cartesian_to_polar(log.X[k], beta_near=beta_true)
        beta_true = log.Z_true[k, 1]
        Zm = log.Z_meas[k] = cartesian_to_polar(sim.measurement(), beta_near=beta)
        beta = Zm[1]
        c0, cpu0 = time.perf_counter(), time.thread_time()
        out = ctrl.step(t[k], Zm)
        c1, cpu1 = time.perf_counter(), time.thread_time()
        deg = getattr(ctrl, "degraded", None)  # a weakened fan: the circle flown instead (autopilot/damage.py)
        if deg is not None and deg is not commanded:
            commanded = deg
        # what this tick flew, taken before the next one is prepared (preparing moves the target)
        log.Z[k] = ctrl.estimate if estimating else Zm
        log.circles.append(ctrl.reference)
        if estimating:
            log.bias[k] = ctrl.bias
        c2, cpu2 = time.perf_counter(), time.thread_time()
        # the next tick's preparation (the processes run it once the answer is out) counts in this one
        prepare(t[k + 1] if k + 1 < n_ticks else n_ticks * log.tick_s)
        log.compute_s[k] = (c1 - c0) + (time.perf_counter() - c2)
        # CPU time too: on a loaded machine the wall time of a tick includes the OS's preemptions
        # (a 2-worker sweep on 2 cores saw 44 ms ticks that take 2.4 ms alone)
        log.compute_cpu_s[k] = (cpu1 - cpu0) + (time.thread_time() - cpu2)
        log.forces_raw[k] = out.forces
        log.qp_failures += int(out.qp_failed)
        if run is not None:  # the mission's leg: ended, the next one's circle
            nxt = run.tick(t[k], log.Z[k], out.forces, log.circles[-1], log.compute_s[k])
            if nxt is not None and k + 1 < n_ticks:
                changes.insert(0, (t[k + 1], commanded.retarget(nxt.rho, nxt.xi, t[k + 1])))
        log.forces_applied[k] = sim.step(out.forces, fans_on=True)
        log.X_steps[1 + k * n_sub: 1 + (k + 1) * n_sub] = sim.last_steps
        # This tick's records (its circle: the estimator's biased target, a new object each
        # tick) frozen too, outside the timed part: kept by the log, they would pile up in the
        # collector's young generations and be traversed inside a later tick (the 10th gen-0
        # collection's gen-1 pass, ~tick 1660: 0.6-2.9 ms of a sweep flight's slowest tick),
        # a cost of this harness's log that the autopilot, keeping no such records, does not pay.
        gc.freeze()
    log.wall_s = time.perf_counter() - wall0


def true_tracking(log: FlightLog, window_s: float = 10.0) -> dict:
    """The tracking error of the TRUE state against the targets (only one process knows both):
    its final value and its RMS over the last ``window_s`` s."""
    E, _ = tracking_errors(log.Z_true, log.circles, log.t)
    err = np.linalg.norm(E, axis=1)
    last = log.t >= log.t[-1] - window_s + 1e-9
    return {"final_error": float(err[-1]), "rms_error_last_10s": float(np.sqrt(np.mean(err[last] ** 2)))}


#: The figures scored on the true state against the commanded circle, and the names the same
#: figures of what the controller flew (its estimate against its target) take beside them.
SCORED = {"cost": "target_cost", "converged_s": "target_converged_s", "final_error": "target_final_error"}


def summarize(log: FlightLog, scenario: Scenario, settings: ControllerSettings, Q, R,
              true_params: VehicleParams | None = None) -> dict:
    """The flight summary (design notes, section 3) of a one-process flight.

    ``cost``, ``converged_s`` and ``final_error`` score the TRUE state against the COMMANDED
    circle (what a user asked for, and what the oracle's clairvoyant optimum scores); where the
    controller flew something else (an estimate, a measurement with noise or latency, a target the
    estimator moved), the same figures of what it flew follow as ``target_cost``,
    ``target_converged_s`` and ``target_final_error``."""
    p = true_params or scenario.params
    head = summary_head(scenario, settings, len(log.t))
    track = tracking_fields(
        log.t, log.Z, log.forces_raw, log.circles, Q, R, settings.tick_s, log.compute_s,
        qp_failures=log.qp_failures,
        # No real-time deadline in one process: count the ticks that would have missed one.
        deadline_misses=int(np.count_nonzero(log.compute_s > settings.tick_s)),
    )
    scored = track
    if log.Z_true is not None and log.commanded:
        true = tracking_fields(log.t, log.Z_true, log.forces_raw, log.commanded, Q, R, settings.tick_s, log.compute_s)
        flew_truth = np.array_equal(log.Z, log.Z_true) and all(a is b for a, b in zip(log.circles, log.commanded))
        scored = {**track, **{k: true[k] for k in SCORED}}
        if not flew_truth:
            scored.update({SCORED[k]: track[k] for k in SCORED})
    return merge(head, plant_fields(log.X_steps, log.forces_applied, p, settings.keepouts, settings.inclusion), scored,
                 {"wall_s": log.wall_s}, {"legs": log.legs} if log.legs is not None else {})


def run_spec(spec: ScenarioSpec, *, controller=None, seed: int = 0):
    """Fly a spec in one process; return ``(summary, log, controller)``.

    With a mismatched plant or a real sensor, the summary also carries ``plant`` (what was
    mismatched), ``sensor`` and ``true_tracking`` (:func:`true_tracking`)."""
    ctrl = controller or make_controller(spec.scenario.circle, spec.settings)
    true_params = spec.plant.true_params(spec.scenario.params)
    log = fly(spec.scenario, spec.settings, plant=spec.plant, sensor=spec.sensor, seed=seed, controller=ctrl)
    summary = merge(summarize(log, spec.scenario, spec.settings, ctrl.Q, ctrl.R, true_params), fault_fields(ctrl))
    extra = realism_fields(spec)
    if extra:
        extra["true_tracking"] = true_tracking(log)
    return merge(summary, extra), log, ctrl


def capture_qps(settings: ControllerSettings, duration_s: float | None = None, *, every: int = 1,
                limit: int = 10_000) -> tuple[list[dict], object]:
    """The QPs an Example 2 flight of ``settings`` solves, as staged (the solvers' bench and their
    tests take the same QPs from here): every ``every``-th of the first ``limit``, each a dict of
    the initial error ``e0``, the model ``Ad``, ``Bd``, ``c`` (every node's; ``c`` zeros for none),
    ``u_fixed``, the warm start ``x0``, OSQP's layout's bounds ``l``, ``u`` (``d_0 = e0`` set),
    ``fence_grad``, the trim ``Ur``, the fans' limits ``f_hi`` and the terminal cost ``P_T``;
    and the controller that flew them. Flown for ``duration_s`` (default: Example 2's). The
    capture taps the controller's QP (``qp.finish``) for this flight only."""
    from rhcflight.autopilot.rhc import RecedingHorizonController
    from rhcflight.common.scenario import example2

    scenario = example2()
    if duration_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=duration_s)
    ctl = RecedingHorizonController(scenario.circle, settings)
    qp, caps = ctl.qp, []
    finish = qp.finish

    def recording_finish(Z, e0, Zr, lin, u_fixed, may_hold):
        if len(caps) < limit:
            Ad, Bd, c = lin
            lay = qp.layout
            l, u = lay.l.copy(), lay.u.copy()
            l[:6] = u[:6] = e0  # d_0 = e0 (finish sets it)
            caps.append({"e0": e0.copy(), "Ad": np.array(Ad), "Bd": np.array(Bd),
                         "c": np.array(c) if c is not None else np.zeros((qp.N, 6)), "u_fixed": u_fixed,
                         "x0": qp.x0.copy(), "l": l, "u": u, "fence_grad": lay.fence_grad.copy(),
                         "Ur": qp.Ur.copy(), "f_hi": qp.f_hi.copy(), "P_T": qp.P_T.copy()})
        return finish(Z, e0, Zr, lin, u_fixed, may_hold)

    qp.finish = recording_finish
    run_spec(ScenarioSpec(scenario, settings), controller=ctl)
    return caps[::every], ctl
