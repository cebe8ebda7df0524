"""The SITL's pure core: its typed configuration, one tick of the simulated vehicle, and which of
the received actuator controls it flies. No sockets, no clock: ``sitl.app`` wires them to the
MAVLink link and the wall clock, and the unit tests drive them directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from rhcflight.common.scenario import ScenarioSpec
from rhcflight.common.summary import PlantStats
from rhcflight.common.vehicle import VehicleParams

from .plant import FanActuators, Plant
from .sensor import Sensor

__all__ = ["LinkFaults", "SitlConfig", "Simulator", "Controls", "Selection", "select_controls", "ActuatorFailsafe",
           "ACTUATOR_TIMEOUT_S"]

#: Real-time failsafe: fans off after this much simulated time without actuator controls.
ACTUATOR_TIMEOUT_S = 0.2


def _in(name: str, v: float, lo: float, hi: float, unit: str = "", *, open_hi: bool = False) -> float:
    ok = math.isfinite(v) and lo <= v and (v < hi if open_hi else v <= hi)
    if not ok:
        raise ValueError(f"--{name} {v:g}{unit} must lie in [{lo:g}, {hi:g}{')' if open_hi else ']'}{unit}")
    return float(v)


@dataclass(frozen=True)
class LinkFaults:
    """Seeded faults on the sim link, both ways: fractions of datagrams and wall-clock delays (s)."""

    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            _in(name, getattr(self, name), 0.0, 1.0, open_hi=True)
        for name in ("delay", "jitter"):
            _in(name, getattr(self, name), 0.0, 1.0, " s")

    @property
    def any(self) -> bool:
        return any((self.loss, self.delay, self.jitter, self.duplicate, self.reorder))


@dataclass(frozen=True)
class SitlConfig:
    """Everything ``rhc-sitl`` runs with, checked once (each bad value names the option and its limit).

    Attributes
    ----------
    spec : ScenarioSpec
        The scenario (initial state, duration), the tick, and the true plant.
    fan_lag_s, disturbance_n : float
        Fan time constant (s) and the std of the seeded random force on the body (N, new each tick).
    seed : int
    resend_s, link_timeout_s : float
        Lockstep resend period and the give-up time without controls (wall s).
    realtime : bool
    speed : float
        Real-time factor.
    faults : LinkFaults
    """

    spec: ScenarioSpec
    fan_lag_s: float = 0.0
    disturbance_n: float = 0.0
    seed: int = 0
    resend_s: float = 0.02
    link_timeout_s: float = 60.0
    realtime: bool = False
    speed: float = 1.0
    faults: LinkFaults = field(default_factory=LinkFaults)

    def __post_init__(self) -> None:
        _in("resend", self.resend_s, 0.001, 5.0, " s")
        _in("disturbance", self.disturbance_n, 0.0, 10.0, " N")
        _in("fan-lag", self.fan_lag_s, 0.0, 5.0, " s")
        if not (math.isfinite(self.link_timeout_s) and self.link_timeout_s > 0.0):
            raise ValueError(f"--link-timeout {self.link_timeout_s:g} s must be > 0")
        tick, dt = self.spec.settings.tick_s, self.spec.plant.dt_int_s
        n = tick / dt
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(f"--tick {tick:g} s must be a whole number (>= 1) of integration steps of {dt:g} s")

    @property
    def tick_s(self) -> float:
        return self.spec.settings.tick_s

    @property
    def n_ticks(self) -> int:
        return int(round(self.spec.scenario.duration_s / self.tick_s))

    @property
    def true_params(self) -> VehicleParams:
        return self.spec.plant.true_params(self.spec.scenario.params)


class Simulator:
    """The true vehicle behind its fans and its sensor, one tick at a time; the plant part of the
    summary as it goes.

    ``step(command, fans_on)`` holds the command (zero when ``fans_on`` is False) for one tick with
    the constant and the seeded disturbances, and accumulates the plant fields at every
    integration step (from the forces the fans were told, before their true gains: the limit is
    on the command). :meth:`measurement` is what the autopilot gets at the current tick.
    """

    def __init__(self, cfg: SitlConfig):
        p = cfg.true_params
        sc = cfg.spec.scenario
        ps = cfg.spec.plant
        self.cfg = cfg
        self.plant = Plant(p, sc.z0, ps.dt_int_s)
        self.fans = FanActuators(p, cfg.fan_lag_s, ps.fan_gain)
        self.rng = np.random.default_rng(cfg.seed)
        self.sensor = Sensor(cfg.spec.sensor, cfg.tick_s, ps.dt_int_s, np.random.default_rng([cfg.seed, 2]))
        self.sensor.observe(0.0, self.plant.X, ())
        self._force = np.asarray(ps.disturbance_force_n, dtype=float)
        self._torque = ps.disturbance_torque_nm
        st = cfg.spec.settings
        self.stats = PlantStats(p, st.keepouts, st.inclusion)  # the fences are obstacles: contact recorded
        self.stats.add_states(self.plant.X)
        self._unrecorded = None  # (forces, states) of a tick stepped with record=False
        self.last_steps: np.ndarray | None = None  # the true states at the last tick's integration steps
        self.k = 0  # ticks flown
        self._gain_from: float | None = None  # when a fan fault stepped the gains

    @property
    def t(self) -> float:
        """Simulated time of the current state, s."""
        return self.k * self.cfg.tick_s

    @property
    def done(self) -> bool:
        return self.k >= self.cfg.n_ticks

    def measurement(self) -> np.ndarray:
        """The Cartesian state the autopilot gets now (the true one with the ideal sensor)."""
        return self.sensor.measurement(self.t, self.plant.X)

    def step(self, command, fans_on: bool, record: bool = True) -> np.ndarray:
        """One tick; returns the forces the fans were told, after their lag (N).

        ``record=False`` leaves the tick out of :attr:`stats` until :meth:`record` (the SITL
        process sends the new state first: the statistics are not on the lockstep path)."""
        tick, t0, X0 = self.cfg.tick_s, self.t, self.plant.X
        self._damage(t0)
        true = self.fans.update(command if fans_on else np.zeros(2), tick)
        d = self.cfg.disturbance_n
        dist = self._force + self.rng.normal(0.0, d, 2) if d > 0.0 else self._force
        told = self.fans.forces.copy()
        self.record()
        self.last_steps = self.plant.advance(true, tick, dist, self._torque)
        self._unrecorded = (told, self.last_steps)
        if record:
            self.record()
        self.sensor.observe(t0, X0, self.last_steps)
        self.k += 1
        return told

    def _damage(self, t: float) -> None:
        """The fan faults of the plant settings (``fan_fault``, ``fan_stuck``) from the first tick at
        or after their time on."""
        ps = self.cfg.spec.plant
        if ps.fan_fault is not None and t + 1e-9 >= ps.fan_fault[0] and self._gain_from is None:
            self._gain_from = t
            self.fans.set_gain(ps.fan_fault[1:])
        if ps.fan_stuck is not None and t + 1e-9 >= ps.fan_stuck[0] and self.fans.stuck is None:
            self.fans.stuck = (int(ps.fan_stuck[1]), float(ps.fan_stuck[2]))

    def record(self) -> None:
        """The last tick's forces and states into :attr:`stats` (if not there yet)."""
        if self._unrecorded is not None:
            told, steps = self._unrecorded
            self._unrecorded = None
            self.stats.add_forces(told)
            self.stats.add_states(steps)


@dataclass(frozen=True)
class Controls:
    """One received HIL_ACTUATOR_CONTROLS: its ``time_usec`` and, if it was valid, its forces and arm flag."""

    time_usec: int
    forces: np.ndarray | None = None
    armed: bool = False


@dataclass(frozen=True)
class Selection:
    """Which controls of a batch to fly (index or None) and what to count of the others."""

    fly: int | None
    invalid: int = 0
    duplicate: int = 0
    stale: int = 0


def select_controls(batch: Sequence[Controls], t_usec: int, lockstep: bool) -> Selection:
    """The controls the SITL flies for its state ``t_usec``, and how to count every other one.

    - controls for a time not simulated yet are invalid (a confused peer);
    - in lockstep only the answer to the current state counts; an older one is the answer to a
      resend, or a duplicate datagram;
    - an invalid one (its forces unparsable) is counted before it can displace anything;
    - of the rest, the newest is flown (the first of equals) and every other one is stale.
    """
    invalid = duplicate = stale = 0
    fly = None
    for i, c in enumerate(batch):
        if c.time_usec > t_usec:
            invalid += 1
        elif lockstep and c.time_usec < t_usec:
            duplicate += 1
        elif c.forces is None:
            invalid += 1
        elif fly is not None and c.time_usec <= batch[fly].time_usec:
            stale += 1
        else:
            if fly is not None:
                stale += 1
            fly = i
    return Selection(fly=fly, invalid=invalid, duplicate=duplicate, stale=stale)


class ActuatorFailsafe:
    """Real time: the fans go off after ``timeout_s`` of simulated time without actuator
    controls, and back on with the next ones. Each episode is kept for the summary
    (``{"t_s", "after_s", "until_s"}``).
    """

    def __init__(self, timeout_s: float = ACTUATOR_TIMEOUT_S):
        self.timeout_s = timeout_s
        self.active = False
        self.episodes: list[dict] = []
        self._last_rx_t = 0.0

    def controls(self, t: float) -> bool:
        """Controls arrived at simulated time ``t``; True if that ends a failsafe."""
        self._last_rx_t = t
        if not self.active:
            return False
        self.active = False
        self.episodes[-1]["until_s"] = round(t, 6)
        return True

    def check(self, t: float) -> bool:
        """True if the failsafe trips at ``t`` (once per episode)."""
        if self.active or (t - self._last_rx_t) < self.timeout_s - 1e-9:
            return False
        self.active = True
        self.episodes.append({"t_s": round(t, 6), "after_s": round(t - self._last_rx_t, 6)})
        return True
