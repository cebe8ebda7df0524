"""The settings of a flight, each field declared once as a knob (:mod:`rhcflight.common.knobs`).

Frozen dataclasses, checked once when built: :class:`ControllerSettings` (how the vehicle is
controlled) with its filter (:class:`EstimatorSettings`) and the RHC's numerics
(:class:`RhcTuning`); :class:`PlantSettings` (the true plant the SITL integrates) and
:class:`SensorSettings` (what it measures). :data:`SECTIONS` lists them, with the reference circle
and the vehicle, as the sections of the settings: the command line's flags, a scenario file's
tables, the parameters and ``docs/settings.md`` are generated from it.

Why the defaults are what they are, measured: ``docs/results.md`` ("The defaults, measured").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .fences import check_fences
from .knobs import Section, check_knobs, knob
from .reference import ReferenceCircle
from .vehicle import VehicleParams

__all__ = ["ControllerSettings", "EstimatorSettings", "RhcTuning", "PlantSettings", "SensorSettings", "SECTIONS",
           "PAPER_Q", "PAPER_R", "PAPER_RHC", "kf_for_sensor"]

#: The paper's LQR weights (section "LQR Derivation").
PAPER_Q = (1.0, 1.0, 1.0, 10.0, 10.0, 1.0)
PAPER_R = (1.0, 1.0)
#: The paper's own receding-horizon scheme (``--paper``): continuous angle errors, a new plan every
#: ``delta = 1 s``, forces continuous at every update.
PAPER_RHC = {"angle_cost": "continuous", "update_s": 1.0, "force_continuity": True}

_RATE = "(m/s^2)/sqrt(s)"
_POLAR = ("r", "beta", "theta", "rdot", "betadot", "thetadot")


@dataclass(frozen=True)
class EstimatorSettings:
    """The Kalman filter's tuning (:mod:`rhcflight.autopilot.estimator`).

    The measurement noise it assumes (``pos_std_m``, ``angle_std_rad``, ``vel_std``) is a floor:
    the sensor's noise raises it (:func:`kf_for_sensor`), never below (a filter that trusts a
    measurement completely has no disturbance to estimate from its velocity innovations). The
    bias is a random walk in the polar accelerations (how far eq. 17 may be off: unmodelled,
    slow), the force one in the floor frame (a push constant on the floor, not in the vehicle's
    frame).
    """

    pos_std_m: float = knob(0.002, "the x, y measurement noise the filter assumes (at least)", unit="m",
                            positive=True)
    angle_std_rad: float = knob(0.004, "the heading measurement noise it assumes (at least)", unit="rad",
                                positive=True)
    vel_std: float = knob(0.01, "the rates' measurement noise it assumes (at least)", unit="m/s, rad/s",
                          positive=True)
    bias_rate: float = knob(0.02, "the bias random walk (larger: faster, noisier)", unit=_RATE, positive=True,
                            cli="--kf-bias-rate", param="KF_BIAS_RATE", flight=(1e-4, 1.0))
    force_rate: float = knob(0.01, "the floor-frame force random walk", unit=_RATE, positive=True,
                             cli="--kf-force-rate", param="KF_FORCE_RATE", flight=(1e-4, 1.0))
    accel_std: float = knob(0.02, "the process noise on the rates (eq. 17's error beyond a constant bias)",
                            unit=_RATE, positive=True, cli="--kf-accel-std", param="KF_ACCEL_STD", flight=(1e-4, 1.0))
    bias_std0: float = knob(1.0, "the prior std of each bias", unit="m/s^2", positive=True)
    force_std0: float = knob(0.02, "the prior std of the floor-frame force per unit mass", unit="m/s^2",
                             positive=True)
    target: str = knob("cost", "the circle the filter's controller settles on under the estimated disturbance: "
                       "the steady state of least stage cost (cost) or the commanded radius and phase (track)",
                       choices=("cost", "track"), cli="--kf-target", param="KF_TARGET")
    target_max_dr: float = knob(0.3, "the farthest the cost's target radius may be from the commanded one", unit="m",
                                range=(0.0, 1.0), cli="--kf-target-max-dr", param="KF_TARGET_DR", flight=(0.0, 1.0))
    fan_faults: str = knob("degrade", "a weakened fan read off the disturbance (autopilot/damage.py): degrade "
                           "declares it and flies a circle it can hold; detect only declares it; off neither",
                           choices=("degrade", "detect", "off"), cli="--fan-faults")
    fan_model: str = knob("joint", "how the filter reads the fans (issue 27): fit reads their gains off the additive "
                          "disturbance (autopilot/damage.py); joint makes them filter states (autopilot/fan_kf.py) "
                          "and the controller plans with them", choices=("fit", "joint"), cli="--kf-fan-model",
                          param="KF_FAN_MODEL")
    gain_rate: float = knob(0.05, "the fans' gain random walk of the joint filter (larger: faster, noisier)",
                            unit="1/sqrt(s)", positive=True, cli="--kf-gain-rate", param="KF_GAIN_RATE",
                            flight=(1e-4, 1.0))
    joint_bias_rate: float = knob(0.005, "the joint filter's bias random walk (what the fans' gains leave)",
                                  unit=_RATE, positive=True, cli="--kf-joint-bias-rate", param="KF_JBIAS_RATE",
                                  flight=(1e-4, 1.0))
    gain_std0: float = knob(0.3, "the prior std of each fan's gain (joint filter)", positive=True,
                            cli="--kf-gain-std0")
    gain_sigmas: float = knob(3.0, "the joint filter's band: a gain this many stds below 1 (and below the weak "
                              "gain) has left it", range=(0.0, 100.0), cli="--kf-gain-sigmas")
    latency_s: float = knob(0.0, "the measurements' known age (the sensor's latency_s)", unit="s", range=(0.0, 1.0),
                            scenario=False)

    def __post_init__(self) -> None:
        check_knobs(self)


@dataclass(frozen=True)
class RhcTuning:
    """The RHC's numerics: OSQP, the hard-tick policy (:mod:`rhcflight.autopilot.hard_ticks`), the
    ``update_s`` scheme's SQP (:mod:`rhcflight.autopilot.sqp`) and the kernels."""

    slack_weight: float = knob(1e2, "L1 penalty per metre of predicted floor violation per node (exact once over "
                               "the constraint's multiplier, ~6)", positive=True, cli="--slack-weight",
                               param="RHC_SLACK_W", flight=(10.0, 1e3))
    slack_quadratic: float = knob(1.0, "quadratic term on the slack (keeps the QP strictly convex)", positive=True,
                                  cli="--slack-quadratic")
    radius_margin: float = knob(0.005, "tightening of the floor constraint (the plan is checked at its nodes only)",
                                unit="m", range=(0.0, 0.5), cli="--radius-margin", param="RHC_R_MARGIN",
                                flight=(0.0, 0.1))
    terminal_scale: float = knob(1.0, "the terminal cost P_T (the DARE solution, the CLF) scaled by this",
                                 range=(0.1, 100.0), cli="--terminal-scale", param="RHC_TERM_SCALE",
                                 flight=(1.0, 100.0))
    eps_abs: float = knob(1e-4, "OSQP's absolute tolerance", positive=True, cli="--osqp-eps-abs")
    eps_rel: float = knob(1e-4, "OSQP's relative tolerance", positive=True, cli="--osqp-eps-rel")
    max_iter: int = knob(60, "OSQP's iteration cap (a tick it does not finish goes to the hard solver)",
                         range=(1, 1_000_000), cli="--osqp-max-iter", param="RHC_MAX_ITER", flight=(15, 500))
    hard_solver: str = knob("daqp", "what solves a QP OSQP did not finish: DAQP on the condensed QP, or none "
                            "(the previous plan)", choices=("daqp", "none"), cli="--hard-solver")
    hard_hold: int = knob(10, "after a hard tick, the next QPs that go to the hard solver at once (not with a "
                          "time budget)", unit="ticks", range=(0, 100_000), cli="--hard-hold")
    retry_iter: int = knob(30, "OSQP's cap on the retry after a hold", range=(1, 1_000_000), cli="--retry-iter")
    hard_hold_max: int = knob(80, "the longest hold (a failed retry doubles it)", unit="ticks", range=(0, 100_000),
                              cli="--hard-hold-max")
    check_termination: int = knob(5, "OSQP checks its termination every this many iterations", range=(1, 1000),
                                  cli="--osqp-check-termination")
    scaling: int = knob(1, "OSQP's Ruiz equilibration passes (0: off)", range=(0, 100), cli="--osqp-scaling")
    cold_iterations: int = knob(5, "SQP iterations on the first tick (no previous plan)", range=(1, 1000),
                                cli="--sqp-cold-iterations")
    update_iterations: int = knob(30, "SQP iterations per new plan of the update_s scheme (a cap: see sqp_tol)",
                                  range=(1, 1000), cli="--sqp-update-iterations")
    sqp_tol: float = knob(1e-3, "SQP convergence: largest change of a planned force between iterations", unit="N",
                          positive=True, cli="--sqp-tol")
    scout: str = knob("on", "compare candidate plans that wind each way where a plan commits (the first, a new "
                      "circle's, after a fallback; autopilot/scout.py) and keep the best", choices=("on", "off"),
                      cli="--scout")
    scout_ratio: float | None = knob(None, "a warm plan whose objective exceeds this times e0' P_T e0 (the LQR's "
                                     "cost-to-go) sends the next tick scouting (off by default: a warm scouting "
                                     "tick takes 10-100 ms of CPU)", range=(1.0, 1e6), cli="--scout-ratio")
    scout_period_s: float = knob(1.0, "the warm check's period (and the least time between scoutings)", unit="s",
                                 positive=True, cli="--scout-period")
    kernels: str = knob("compiled", "the per-tick linearization compiled or the numpy reference (equal to "
                        "rounding)", choices=("compiled", "numpy"), cli="--kernels")
    qp_solver: str = knob("auto", "what solves the tick's QP: the structured Riccati solver (an active set over "
                          "the forces and the binding floor and fence rows, an interior point where a slack must be "
                          "positive; autopilot/riccati_qp.py), OSQP (the reference), or auto: riccati, OSQP with a "
                          "force-rate limit (its rows couple the intervals)", choices=("auto", "riccati", "osqp"),
                          cli="--qp-solver")
    ipm_tol: float = knob(1e-8, "the structured solver's interior point: its tolerance on every KKT residual and "
                          "the mean complementarity", range=(1e-12, 1e-2), cli="--ipm-tol")
    ipm_max_iter: int = knob(40, "the interior point's iteration cap (a QP it does not finish goes to the hard "
                             "solver)", range=(5, 1000), cli="--ipm-max-iter")

    def __post_init__(self):
        check_knobs(self)
        if self.hard_hold > self.hard_hold_max:
            raise ValueError(f"hard_hold={self.hard_hold} must be in [0, hard_hold_max={self.hard_hold_max}]")


@dataclass(frozen=True)
class ControllerSettings:
    """How the vehicle is controlled.

    Notes
    -----
    ``angle_cost``: ``wrapped`` scores every plan node's ``beta`` and ``theta`` error on the 2 pi
    branch nearest the nominal plan (the summary's wrapped metric at every node); ``continuous``
    the unwrapped error of the flight, as the paper's NTG formulation (the vehicle may have to
    chase the reference round the circle). ``update_s`` is the paper's ``delta``: a new plan
    every ``update_s`` seconds, the plan's piecewise-constant forces flown in between.
    ``estimator = "kf"``: a Kalman filter estimates the state and a constant disturbance and the
    controller tracks offset-free (:mod:`rhcflight.autopilot.estimator`); ``none``: the
    controller flies the measured state as it comes. ``gain``: a gain K (2 x 6, ``U_e = K Z_e``)
    turned into the cost by inverse optimality (eq. 4) instead of ``q_diag`` and ``r_diag``.
    """

    controller: str = knob("rhc", "the controller", choices=("rhc", "lqr"), cli="--controller", param="CTRL_TYPE")
    model: str = knob("ltv", "the RHC's prediction model", choices=("ltv", "lti"), cli="--model", param="RHC_MODEL")
    tick_s: float = knob(0.02, "the control period", unit="s", range=(1e-3, 1.0), cli="--tick", cli_for="both")
    horizon_s: float = knob(3.0, "the RHC's horizon T (a whole number of prediction steps)", unit="s", positive=True,
                            cli="--horizon", param="RHC_HORIZON", flight=(1.0, 10.0))
    dt_pred_s: float = knob(0.1, "the RHC's prediction step (at least a tick)", unit="s", positive=True,
                            cli="--dt-pred", param="RHC_DT_PRED", flight=(0.02, 1.0))
    q_diag: tuple[float, ...] = knob(PAPER_Q, "the cost's stage weight Q on the polar error", size=6,
                                     range=(0.0, None), elements=_POLAR, cli="--q-diag",
                                     param=("Q_R", "Q_BETA", "Q_THETA", "Q_RDOT", "Q_BETADOT", "Q_THDOT"),
                                     flight=(1e-3, 1e3))
    r_diag: tuple[float, ...] = knob(PAPER_R, "the cost's stage weight R on the force error", unit="1/N^2", size=2,
                                     positive=True, elements=("Fs", "Fp"), cli="--r-diag", param=("R_FS", "R_FP"),
                                     flight=(1e-3, 1e3))
    gain: tuple[tuple[float, ...], ...] | None = knob(None, "a gain K (U_e = K Z_e) turned into the cost by inverse "
                                                      "optimality, in place of Q and R", size=(2, 6))
    compensator: str | None = knob(None, "a dynamic compensator as the specification: an .npz file (A, B, C, D and "
                                   "an optional output matrix; docs/compensators.md), flown by its own RHC and "
                                   "observer (estimator none); in a scenario file, relative to the file",
                                   kind=str, cli="--compensator", cli_for="flown")
    force_rate_limit: float | None = knob(None, "the largest change of each fan force per tick (RHC)", unit="N",
                                          positive=True, cli="--force-rate-limit")
    time_budget_s: float | None = knob(None, "the wall-clock budget of one QP solve on OSQP (its timer); over it "
                                       "the RHC falls back (rhc-autopilot: --time-budget). The structured solver's "
                                       "time is bounded by its caps instead, and under a budget it skips the hard "
                                       "solver", unit="s", positive=True, range=(None, 1.0))
    angle_cost: str = knob("wrapped", "how the RHC scores its plan's angle errors", choices=("wrapped", "continuous"),
                           cli="--angle-cost")
    update_s: float | None = knob(None, "the paper's delta: re-plan every update_s, flying the plan's forces in "
                                  "between (default: every tick)", unit="s", positive=True, cli="--update")
    force_continuity: bool = knob(False, "each new plan starts with the force applied at the update (RHC)",
                                  cli="--force-continuity")
    estimator: str = knob("kf", "kf: a Kalman filter and offset-free tracking; none: the measured state",
                          choices=("none", "kf"), cli="--estimator", param="EST_TYPE")
    # the GCS-lost failsafe (issue 29): read by the ground service, which hears the ground stations
    gcs_lost: str = knob("continue", "armed, when no ground station has been heard on the MAVLink GCS or API port "
                         "for gcs_lost_s (after one was): continue (off), hold (the circle flown, a mission paused, "
                         "the RHC), disarm", choices=("continue", "hold", "disarm"), cli="--gcs-lost",
                         cli_for="autopilot", param="FS_GCS_ACTION")
    gcs_lost_s: float = knob(10.0, "the GCS-lost failsafe's timeout (wall time)", unit="s", range=(1.0, 3600.0),
                             cli="--gcs-lost-s", cli_for="autopilot", param="FS_GCS_TIMEOUT",
                             flight=(1.0, 3600.0))
    keepouts: tuple[tuple[float, float, float], ...] = knob(
        (), "keep-out discs on the floor the RHC plans around (floor frame)", kind=float, unit="m", size=(None, 3),
        elements=("x", "y", "radius"), cli="--keepout", cli_for="both")
    inclusion: tuple[float, float, float] | None = knob(
        None, "an inclusion circle the RHC stays inside (floor frame)", unit="m", size=3,
        elements=("x", "y", "radius"), cli="--inclusion", cli_for="both")
    kf: EstimatorSettings = EstimatorSettings()
    tuning: RhcTuning = RhcTuning()

    def __post_init__(self) -> None:
        check_knobs(self)
        check_fences(self.keepouts, self.inclusion)
        tick, horizon, dtp = self.tick_s, self.horizon_s, self.dt_pred_s
        if dtp > horizon:
            raise ValueError(f"dt_pred_s={dtp} s must not exceed horizon_s={horizon} s")
        n = horizon / dtp
        if abs(n - round(n)) > 1e-6:
            raise ValueError(f"horizon_s={horizon} s must be a whole number of dt_pred_s={dtp} s steps")
        if not (1 <= round(n) <= 500):
            raise ValueError(f"the horizon has N={round(n)} steps; it must have 1 to 500")
        if self.update_s is not None and not (tick - 1e-9 <= self.update_s <= horizon + 1e-9):
            raise ValueError(f"update_s={self.update_s} s must lie in [tick_s={tick}, horizon_s={horizon}] s: a plan "
                             f"is made at a tick and must last until the next one")
        if not isinstance(self.kf, EstimatorSettings):
            raise ValueError(f"kf={self.kf!r} must be EstimatorSettings")
        if not isinstance(self.tuning, RhcTuning):
            raise ValueError(f"tuning={self.tuning!r} must be RhcTuning")
        if self.force_rate_limit is not None and self.tuning.qp_solver == "riccati":
            raise ValueError(f"force_rate_limit={self.force_rate_limit} N needs qp_solver 'osqp' or 'auto', not "
                             f"'riccati': the rate rows couple consecutive intervals, the structured solver's "
                             f"rows are stage-wise")
        if self.force_continuity and (self.update_s is None or self.update_s < dtp - 1e-9):
            # the first force of each plan is fixed for one prediction step: re-planned sooner,
            # the force could never change
            raise ValueError(f"force_continuity needs update_s >= dt_pred_s={dtp} s (got update_s={self.update_s})")

    @property
    def n_pred(self) -> int:
        """Number of prediction steps N in the horizon."""
        return int(round(self.horizon_s / self.dt_pred_s))

    @property
    def Q(self) -> np.ndarray:
        return np.diag(self.q_diag)

    @property
    def R(self) -> np.ndarray:
        return np.diag(self.r_diag)


@dataclass(frozen=True)
class PlantSettings:
    """The true plant, as the SITL (or ``rhc-sim``) integrates it: the mismatch the controller
    does not know of. Forces are ordered ``(Fs, Fp)`` (starboard, port) everywhere; the
    disturbance force is in the floor frame."""

    mass_scale: float = knob(1.0, "the true mass over the nominal", range=(0.1, 10.0), cli="--mass-scale")
    inertia_scale: float = knob(1.0, "the true inertia over the nominal", range=(0.1, 10.0), cli="--inertia-scale")
    friction_scale: float = knob(1.0, "the true frictions over the nominal", range=(0.1, 10.0),
                                 cli="--friction-scale")
    dt_int_s: float = knob(1e-3, "the integration step (the plant runs at >= 100 Hz)", unit="s", positive=True,
                           range=(None, 0.01), cli="--dt-int")
    fan_gain: tuple[float, float] = knob((1.0, 1.0), "the true force over the commanded", size=2, range=(0.5, 1.5),
                                         elements=("starboard", "port"), cli="--fan-gain")
    disturbance_force_n: tuple[float, float] = knob((0.0, 0.0), "a constant external force on the body, floor frame",
                                                    unit="N", size=2, range=(-5.0, 5.0), elements=("F_x", "F_y"),
                                                    cli="--disturbance-force")
    disturbance_torque_nm: float = knob(0.0, "a constant external torque about the vertical axis", unit="N m",
                                        range=(-1.0, 1.0), cli="--disturbance-torque")
    # damage in flight (issue 27): the controller is not told; the summary's plant part says
    fan_fault: tuple[float, float, float] | None = knob(
        None, "from time t each fan's gain steps to these (a weakened fan: damage in flight)", size=3,
        elements=("t_s", "starboard", "port"), cli="--fan-fault")
    fan_stuck: tuple[float, float, float] | None = knob(
        None, "from time t one fan (side 0 starboard, 1 port) gives this force whatever it is told (N)",
        size=3, elements=("t_s", "side", "force_n"), cli="--fan-stuck")

    def __post_init__(self) -> None:
        check_knobs(self)
        if self.fan_fault is not None:
            t, gs, gp = self.fan_fault
            if not t >= 0.0 or not (0.0 <= gs <= 1.5 and 0.0 <= gp <= 1.5):
                raise ValueError(f"--fan-fault {t:g},{gs:g},{gp:g}: the time must be >= 0 s and each gain in [0, 1.5]")
        if self.fan_stuck is not None:
            t, side, f = self.fan_stuck
            if not t >= 0.0 or side not in (0.0, 1.0) or not 0.0 <= f <= 10.0:
                raise ValueError(f"--fan-stuck {t:g},{side:g},{f:g}: the time must be >= 0 s, the side 0 (starboard) "
                                 f"or 1 (port), the force in [0, 10] N")

    @property
    def mismatched(self) -> bool:
        """Anything the controller's model does not know of."""
        return (self.mass_scale, self.inertia_scale, self.friction_scale, self.fan_gain, self.disturbance_force_n,
                self.disturbance_torque_nm, self.fan_fault, self.fan_stuck) != (1.0, 1.0, 1.0, (1.0, 1.0), (0.0, 0.0),
                                                                                0.0, None, None)

    def true_params(self, nominal: VehicleParams) -> VehicleParams:
        return nominal.scaled(mass=self.mass_scale, inertia=self.inertia_scale, friction=self.friction_scale)


@dataclass(frozen=True)
class SensorSettings:
    """What the autopilot measures, as the SITL (or ``rhc-sim``) simulates it: an overhead camera.
    The noise is Gaussian, drawn per measurement from the seed; each tick the autopilot gets the
    newest measurement that has arrived (a tick with none brings the previous one again)."""

    pos_noise_m: float = knob(0.0, "the std of the x, y noise", unit="m", range=(0.0, 0.5), cli="--pos-noise")
    angle_noise_rad: float = knob(0.0, "the std of the heading noise", unit="rad", range=(0.0, 0.5),
                                  cli="--angle-noise")
    vel_noise: float = knob(0.0, "the std of the noise on xdot, ydot (m/s) and thetadot (rad/s)", range=(0.0, 1.0),
                            cli="--vel-noise")
    meas_rate_hz: float | None = knob(None, "measurements per s (default: one per tick)", unit="Hz",
                                      range=(1.0, 1000.0), cli="--meas-rate", cli_for="plant")
    latency_s: float = knob(0.0, "the age of each measurement when it arrives", unit="s", range=(0.0, 1.0),
                            cli="--latency")
    dropout_s: tuple[float, float] | None = knob(
        None, "a camera dropout: no measurement is taken from t0 to t1 (each tick brings the last one again)",
        unit="s", size=2, elements=("t0", "t1"), cli="--sensor-dropout", cli_for="plant")

    def __post_init__(self) -> None:
        check_knobs(self)
        if self.dropout_s is not None and not 0.0 <= self.dropout_s[0] < self.dropout_s[1]:
            raise ValueError(f"--sensor-dropout {self.dropout_s[0]:g},{self.dropout_s[1]:g}: it must be 0 <= t0 < t1 s")

    @property
    def ideal(self) -> bool:
        """The true state at every tick."""
        return self == SensorSettings()


def kf_for_sensor(kf: EstimatorSettings, sensor: SensorSettings) -> EstimatorSettings:
    """The filter told about the sensor: its noise (never below the filter's own floor) and its
    latency."""
    return dataclasses.replace(kf, pos_std_m=max(kf.pos_std_m, sensor.pos_noise_m),
                               angle_std_rad=max(kf.angle_std_rad, sensor.angle_noise_rad),
                               vel_std=max(kf.vel_std, sensor.vel_noise), latency_s=sensor.latency_s)


#: The sections of the settings, in the order of their parameters and of ``docs/settings.md``.
SECTIONS = (
    Section("circle", ReferenceCircle, "scenario.circle", "circle", "both", "the reference circle (eq. 19)"),
    Section("controller", ControllerSettings, "settings", "settings", "control", "the controller"),
    Section("filter", EstimatorSettings, "settings.kf", "settings.kf", "control", "the Kalman filter"),
    Section("tuning", RhcTuning, "settings.tuning", "settings.tuning", "control", "the RHC's numerics"),
    Section("vehicle", VehicleParams, "scenario.circle.params", None, "both", "the vehicle the controller designs for"),
    Section("plant", PlantSettings, "plant", None, "plant", "the true plant (the SITL integrates it)"),
    Section("sensor", SensorSettings, "sensor", None, "both",
            "the sensor (the SITL simulates it, the filter assumes it)"),
)
