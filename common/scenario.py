"""Flight scenarios and controller settings: frozen dataclasses, checked once when built.

A :class:`Scenario` says what is flown (vehicle, circle, initial state, duration); a
:class:`ControllerSettings` says how (LQR or RHC, prediction model, timing, weights). Both are
shared by ``rhc-sim``, ``rhc-sitl`` and ``rhc-autopilot`` so that every process reads the same
scenario the same way.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .reference import ReferenceCircle, check_reference, reference_circle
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

#: The paper's LQR weights (section "LQR Derivation").
PAPER_Q = (1.0, 1.0, 1.0, 10.0, 10.0, 1.0)
PAPER_R = (1.0, 1.0)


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
    """

    name: str
    circle: ReferenceCircle
    z0: tuple[float, float, float, float, float, float]
    duration_s: float = 30.0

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


def _in_range(name: str, value, lo: float, hi: float, unit: str = "") -> float:
    v = _finite(name, value)
    if not (lo <= v <= hi):
        raise ValueError(f"{name}={v:g}{unit} must lie in [{lo:g}, {hi:g}]{unit}")
    return v


@dataclass(frozen=True)
class EstimatorSettings:
    """The Kalman filter's tuning (:mod:`rhcflight.autopilot.estimator`).

    Attributes
    ----------
    pos_std_m, angle_std_rad, vel_std : float
        The measurement noise the filter assumes: position (m), heading (rad), velocities (m/s
        for x and y, rad/s for the yaw rate). ``--pos-noise`` etc. set them to the sensor's
        (never below these defaults' floor: a filter that trusts a measurement completely has no
        disturbance to estimate from its velocity innovations).
    accel_std : float
        Process noise on the velocity rates, (m/s^2) / sqrt(s): how far eq. 17 may be off beyond
        a constant bias (unmodelled, fast).
    bias_rate : float
        Random walk of the bias, (m/s^2) / sqrt(s) per s: how fast the filter lets the estimated
        disturbance move (larger: faster, noisier).
    bias_std0 : float
        Prior std of each bias, m/s^2 (rad/s^2 for the angles).
    force_rate, force_std0 : float
        Random walk ((m/s^2) / sqrt(s) per s) and prior std (m/s^2) of the floor-frame force
        per unit mass (a push constant on the floor, not in the vehicle's frame).
    latency_s : float
        The measurements' known age when they arrive, s: the filter fuses each at its own time
        and predicts to the tick with the forces applied since.
    """

    pos_std_m: float = 0.002
    angle_std_rad: float = 0.004
    vel_std: float = 0.01
    accel_std: float = 0.02
    bias_rate: float = 0.02
    bias_std0: float = 1.0
    force_rate: float = 0.01
    force_std0: float = 0.2
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("pos_std_m", "angle_std_rad", "vel_std", "accel_std", "bias_rate", "bias_std0", "force_rate",
                     "force_std0"):
            _finite(name, getattr(self, name), positive=True)
        _in_range("latency_s", self.latency_s, 0.0, 1.0, " s")


@dataclass(frozen=True)
class ControllerSettings:
    """How the vehicle is controlled.

    Attributes
    ----------
    controller : {"rhc", "lqr"}
    model : {"ltv", "lti"}
        The RHC's prediction model (ignored by LQR).
    tick_s : float
        Control period, s (50 Hz by default).
    horizon_s : float
        RHC horizon T, s (the paper's 3 s).
    dt_pred_s : float
        RHC prediction step, s; ``N = horizon_s / dt_pred_s`` steps.
    q_diag, r_diag : tuple of floats
        Stage weights on the polar error and on the force error (the paper's by default).
    gain : tuple of tuples, optional
        A gain K (2 x 6, ``U_e = K Z_e``) to turn into a cost by inverse optimality instead of
        using ``q_diag`` and ``r_diag``.
    force_rate_limit : float, optional
        Largest change of each fan force per tick, N (RHC only).
    time_budget_s : float, optional
        Wall-clock budget of one QP solve, s; over it the RHC falls back (RHC only).
    angle_cost : {"wrapped", "continuous"}
        How the RHC scores the angle errors of its plan (RHC only). ``wrapped`` (default): every
        node's ``beta`` and ``theta`` error on the 2 pi branch nearest the nominal plan, i.e. the
        summary's wrapped metric at every node. ``continuous``: the unwrapped error of the
        flight, as the paper's NTG formulation (the vehicle may have to chase the reference
        round the circle).
    update_s : float, optional
        The paper's ``delta``: make a new plan every ``update_s`` seconds and fly the plan's
        piecewise-constant forces in between (RHC only; default: a new plan every tick).
    force_continuity : bool
        The first force of each new plan is the force applied when the plan is made, as the
        paper's continuous trajectories are (RHC only).
    estimator : {"kf", "none"}
        ``kf`` (default): a Kalman filter estimates the state and a constant disturbance, and
        the controller tracks offset-free (:mod:`rhcflight.autopilot.estimator`); ``none``: the
        controller flies the measured state as it comes.
    kf : EstimatorSettings
    """

    controller: Literal["rhc", "lqr"] = "rhc"
    model: Literal["ltv", "lti"] = "ltv"
    tick_s: float = 0.02
    horizon_s: float = 3.0
    dt_pred_s: float = 0.1
    q_diag: tuple[float, ...] = PAPER_Q
    r_diag: tuple[float, ...] = PAPER_R
    gain: tuple[tuple[float, ...], ...] | None = None
    force_rate_limit: float | None = None
    time_budget_s: float | None = None
    angle_cost: Literal["wrapped", "continuous"] = "wrapped"
    update_s: float | None = None
    force_continuity: bool = False
    estimator: Literal["kf", "none"] = "kf"
    kf: EstimatorSettings = EstimatorSettings()

    def __post_init__(self) -> None:
        if self.controller not in ("rhc", "lqr"):
            raise ValueError(f"controller={self.controller!r} must be 'rhc' or 'lqr'")
        if self.model not in ("ltv", "lti"):
            raise ValueError(f"model={self.model!r} must be 'ltv' or 'lti'")
        tick = _finite("tick_s", self.tick_s, positive=True)
        horizon = _finite("horizon_s", self.horizon_s, positive=True)
        dtp = _finite("dt_pred_s", self.dt_pred_s, positive=True)
        if not (1e-3 <= tick <= 1.0):
            raise ValueError(f"tick_s={tick} s must lie in [0.001, 1] s")
        if dtp > horizon:
            raise ValueError(f"dt_pred_s={dtp} s must not exceed horizon_s={horizon} s")
        n = horizon / dtp
        if abs(n - round(n)) > 1e-6:
            raise ValueError(f"horizon_s={horizon} s must be a whole number of dt_pred_s={dtp} s steps")
        if not (1 <= round(n) <= 500):
            raise ValueError(f"the horizon has N={round(n)} steps; it must have 1 to 500")
        if len(self.q_diag) != 6 or any(_finite("q_diag", q) < 0 for q in self.q_diag):
            raise ValueError(f"q_diag={self.q_diag!r} must be 6 numbers >= 0")
        if len(self.r_diag) != 2 or any(_finite("r_diag", r, positive=True) <= 0 for r in self.r_diag):
            raise ValueError(f"r_diag={self.r_diag!r} must be 2 numbers > 0")
        object.__setattr__(self, "q_diag", tuple(float(q) for q in self.q_diag))
        object.__setattr__(self, "r_diag", tuple(float(r) for r in self.r_diag))
        if self.gain is not None:
            K = np.asarray(self.gain, dtype=float)
            if K.shape != (2, 6) or not np.all(np.isfinite(K)):
                raise ValueError(f"gain K must be a finite 2 x 6 matrix, got shape {K.shape}")
            object.__setattr__(self, "gain", tuple(tuple(float(v) for v in row) for row in K))
        if self.force_rate_limit is not None:
            _finite("force_rate_limit", self.force_rate_limit, positive=True)
        if self.time_budget_s is not None:
            _finite("time_budget_s", self.time_budget_s, positive=True)
        if self.angle_cost not in ("wrapped", "continuous"):
            raise ValueError(f"angle_cost={self.angle_cost!r} must be 'wrapped' or 'continuous'")
        if self.update_s is not None:
            upd = _finite("update_s", self.update_s, positive=True)
            if not (tick - 1e-9 <= upd <= horizon + 1e-9):
                raise ValueError(f"update_s={upd} s must lie in [tick_s={tick}, horizon_s={horizon}] s: a plan "
                                 f"is made at a tick and must last until the next one")
        if self.estimator not in ("kf", "none"):
            raise ValueError(f"estimator={self.estimator!r} must be 'kf' or 'none'")
        if not isinstance(self.kf, EstimatorSettings):
            raise ValueError(f"kf={self.kf!r} must be EstimatorSettings")
        if not isinstance(self.force_continuity, bool):
            raise ValueError(f"force_continuity={self.force_continuity!r} must be true or false")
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


#: The paper's own receding-horizon scheme (``--paper``): continuous angle errors, a new plan every
#: ``delta = 1 s``, forces continuous at every update.
PAPER_RHC = {"angle_cost": "continuous", "update_s": 1.0, "force_continuity": True}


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
class PlantSettings:
    """The true plant, as the SITL (or ``rhc-sim``) integrates it.

    Attributes
    ----------
    mass_scale, inertia_scale, friction_scale : float
        True parameter over nominal (model mismatch the controller does not know of).
    fan_gain : tuple of 2 floats
        True force over commanded, starboard and port fan (the order of the forces ``(Fs, Fp)``
        everywhere here).
    disturbance_force_n : tuple of 2 floats
        A constant external force on the body, N, floor frame ``(F_x, F_y)``.
    disturbance_torque_nm : float
        A constant external torque about the vertical axis, N m.
    dt_int_s : float
        Integration step, s.
    """

    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    friction_scale: float = 1.0
    dt_int_s: float = 1e-3
    fan_gain: tuple[float, float] = (1.0, 1.0)
    disturbance_force_n: tuple[float, float] = (0.0, 0.0)
    disturbance_torque_nm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mass_scale", "inertia_scale", "friction_scale"):
            v = _finite(name, getattr(self, name), positive=True)
            if not (0.1 <= v <= 10.0):
                raise ValueError(f"{name}={v} must lie in [0.1, 10]")
        dt = _finite("dt_int_s", self.dt_int_s, positive=True)
        if dt > 0.01:
            raise ValueError(f"dt_int_s={dt} s must be <= 0.01 s (the plant runs at >= 100 Hz)")
        if len(self.fan_gain) != 2:
            raise ValueError(f"fan_gain={self.fan_gain!r} must be 2 numbers (starboard, port)")
        object.__setattr__(self, "fan_gain", tuple(_in_range("fan_gain", g, 0.5, 1.5) for g in self.fan_gain))
        if len(self.disturbance_force_n) != 2:
            raise ValueError(f"disturbance_force_n={self.disturbance_force_n!r} must be 2 numbers (F_x, F_y) N")
        object.__setattr__(self, "disturbance_force_n", tuple(
            _in_range("disturbance_force_n", f, -5.0, 5.0, " N") for f in self.disturbance_force_n))
        _in_range("disturbance_torque_nm", self.disturbance_torque_nm, -1.0, 1.0, " N m")

    @property
    def mismatched(self) -> bool:
        """Anything the controller's model does not know of."""
        return (self.mass_scale, self.inertia_scale, self.friction_scale, self.fan_gain, self.disturbance_force_n,
                self.disturbance_torque_nm) != (1.0, 1.0, 1.0, (1.0, 1.0), (0.0, 0.0), 0.0)

    def true_params(self, nominal: VehicleParams) -> VehicleParams:
        return nominal.scaled(mass=self.mass_scale, inertia=self.inertia_scale, friction=self.friction_scale)


@dataclass(frozen=True)
class SensorSettings:
    """What the autopilot measures, as the SITL (or ``rhc-sim``) simulates it: an overhead camera.

    Attributes
    ----------
    pos_noise_m, angle_noise_rad, vel_noise : float
        Std of the Gaussian noise on x and y (m), theta (rad), and the rates (m/s for xdot and
        ydot, rad/s for thetadot), drawn per measurement from the seed.
    meas_rate_hz : float, optional
        Measurements per second (default: one per tick). Each tick the autopilot gets the newest
        measurement that has arrived (a tick with none brings the previous one again).
    latency_s : float
        Age of each measurement when it arrives, s.
    """

    pos_noise_m: float = 0.0
    angle_noise_rad: float = 0.0
    vel_noise: float = 0.0
    meas_rate_hz: float | None = None
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        _in_range("pos_noise_m", self.pos_noise_m, 0.0, 0.5, " m")
        _in_range("angle_noise_rad", self.angle_noise_rad, 0.0, 0.5, " rad")
        _in_range("vel_noise", self.vel_noise, 0.0, 1.0)
        if self.meas_rate_hz is not None:
            _in_range("meas_rate_hz", self.meas_rate_hz, 1.0, 1000.0, " Hz")
        _in_range("latency_s", self.latency_s, 0.0, 1.0, " s")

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


def check_flight(spec: "ScenarioSpec", *, realtime: bool = False, speed: float = 1.0) -> "ScenarioSpec":
    """The one feasibility check of every entry point (command line, scenario file; the Zenoh
    commands check their circle by the same :func:`check_reference`). Raises ValueError naming the
    option, the value and the limit; returns ``spec`` unchanged.

    Rules:

    - the circle on the floor with its trim forces within the margin (:func:`check_reference`);
    - the start ``z0`` on the floor, ``r`` in ``[r_min, r_max]``;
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
