"""The autopilot's controller tick: admitted state in, fan forces out; arming, failsafe, record.

Pure (no sockets, no clock: the caller hands in a ``clock`` to time the controller with). The
process shell (``autopilot.app``) parses the MAVLink states, hands them here in batches, and sends
the :class:`Answer` it gets back; the unit tests feed states directly.

One class owns the flight's state, so the rules live once:

- which received state is flown (:class:`~rhcflight.autopilot.admission.StateAdmission`; every
  dropped state counted once, in :attr:`ControllerTick.drops`);
- the SITL's tick checked against ours from the ``time_usec`` spacing of its states;
- arming (:meth:`ControllerTick.set_armed`, the one switch for the GCS and Zenoh commands);
- the reference and controller changes commands ask for, from the next tick on;
- the real-time stale-link failsafe (:meth:`ControllerTick.open_loop`);
- a controller that raises (a solver's exception): the saturated LQR law flies for
  :data:`FAULT_HOLD_S`, counted (``controller_faults``) and said, then a new controller;
- :class:`FlightView`, the snapshot of plain values the ground service reads (another process);
- fleet alignment of the reference phase (eq. 16) from the neighbours' phases;
- the tracking part of the summary, in constant memory.

Events (armed, fallback, failsafe, ...) are queued as ``(severity, text)`` for the shell to print
and send as STATUSTEXT; severities are MAVLink's ``MAV_SEVERITY`` values (the syslog levels).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Callable, Mapping, NamedTuple, Sequence

import numpy as np

from .admission import StateAdmission, usec
from .config import FlightConfig
from .consensus import phase_alignment_rate
from .damage import fault_fields, fault_text
from .control import ControlOutput, LqrController, Mode, carry_over
from .factory import make_controller
from rhcflight.common.mission import MissionView, mission_from_legs
from rhcflight.common.reference import ReferenceCircle
from .mission_keeper import MissionKeeper
from rhcflight.common.summary import TrackingStats, merge, summary_head
from .telemetry import telemetry_sample
from rhcflight.common.vehicle import cartesian_to_polar, fan_forces

__all__ = ["ControllerTick", "Answer", "Drops", "FlightView", "TickMismatch", "INFO", "WARNING", "CRITICAL",
           "TICK_SPACINGS", "MAX_JUMP_S", "FAULT_HOLD_S", "FaultGuard"]

#: MAV_SEVERITY values (RFC 5424 levels) of the events.
CRITICAL, WARNING, INFO = 2, 4, 6
#: A state more than this far (simulated s) ahead of where the last one and the wall clock since
#: put the SITL is refused as invalid (never adopted): lockstep advances a tick per answer, real
#: time ``speed`` s a wall second.
MAX_JUMP_S = 1.0
#: Real time: the SITL's tick is known from the smallest spacing of this many states (a lost state
#: doubles one spacing: even at 50% loss, all 20 are that wide with probability ~1e-6); in lockstep
#: the first spacing is the tick.
TICK_SPACINGS = 20
#: After an exception in the controller (a solver's, a filter's), the saturated LQR law flies this
#: long (simulated s) before a new controller is built for the same settings: the fault is not
#: retried every tick, and the rebuild (a few ms) happens once.
FAULT_HOLD_S = 1.0


class TickMismatch(ValueError):
    """The SITL integrates at another tick than this autopilot controls at."""


@dataclass
class Drops:
    """Received states not flown, by reason (each counted once)."""

    invalid: int = 0
    stale: int = 0
    duplicate: int = 0


@dataclass(frozen=True)
class Answer:
    """The controls for one tick.

    Attributes
    ----------
    time_usec : int
        The state's ``time_usec`` (echoed to the SITL).
    forces : ndarray, shape (2,)
        Fan forces to command, N: clipped to ``[0, f_max]``, zero when disarmed.
    armed : bool
    t, X, Z :
        The state's time (s), Cartesian and polar state (``X``/``Z`` are the last known ones for
        an open-loop answer).
    out : ControlOutput or None
        The controller's output (None for an open-loop answer).
    compute_s : float
        Controller time, s (0 open loop).
    Z_est : ndarray or None
        The estimator's polar state, the one the controller flew (None without an estimator).
    bias : ndarray or None
        The estimator's disturbance, polar accelerations (None without an estimator).
    reference : ReferenceCircle or None
        The target this answer tracked (the controller's reference moves once the next tick is
        prepared); None: the controller's current one.
    commanded : ReferenceCircle or None
        The circle commanded at this answer's tick (None: the flight's current one).
    """

    time_usec: int
    forces: np.ndarray
    armed: bool
    t: float
    X: np.ndarray
    Z: np.ndarray
    out: ControlOutput | None = None
    compute_s: float = 0.0
    Z_est: np.ndarray | None = None
    bias: np.ndarray | None = None
    reference: ReferenceCircle | None = None
    commanded: ReferenceCircle | None = None

    @classmethod
    def of(cls, *values) -> "Answer":
        """An answer of every field, in their order (each tick: the frozen ``__init__`` sets each
        field through ``object.__setattr__``, 3.7 us; this 1.5, timeit)."""
        ans = object.__new__(cls)
        ans.__dict__.update(zip(_ANSWER_FIELDS, values, strict=True))
        return ans


_ANSWER_FIELDS = tuple(f.name for f in dataclasses.fields(Answer))


@dataclass(frozen=True)
class Reply:
    """What to do after a batch: send ``answer`` (a new one) to the sender of state ``index`` of
    the batch, or the cached answer again (``resend``)."""

    answer: Answer | None = None
    index: int | None = None
    resend: bool = False
    superseded: int = 0  # states of the batch that came in time but were overtaken unanswered

    @classmethod
    def flying(cls, answer: Answer, index: int, superseded: int) -> "Reply":
        """The reply of a state flown (each tick: without the frozen ``__init__``, as :meth:`Answer.of`)."""
        r = object.__new__(cls)
        r.__dict__.update(answer=answer, index=index, resend=False, superseded=superseded)
        return r


class FlightView(NamedTuple):
    """The flight as the ground service sees it: a snapshot of plain values, never changed once
    made, so that another process may hold it while the control loop flies on
    (:attr:`ControllerTick.view`). ``circle`` and ``settings`` are what a command is validated
    against and the parameters are read from."""

    armed: bool
    stale: bool
    circle: ReferenceCircle
    settings: object
    t: float | None
    t_next: float
    ticks: int
    realtime: bool
    faulted: bool
    time_usec: int | None = None  # the last state flown: its time (us) and Cartesian state
    X: tuple | None = None
    mode: str | None = None  # the controller's mode at the last tick (rhc, fallback_lqr, ...)
    qp_failed: bool = False
    mission: MissionView | None = None  # the mission held (common/mission.py), None: none
    degraded: bool = False  # flying a circle slowed for a weakened fan (autopilot/damage.py)

    def status(self) -> dict:
        """The ``status`` read (docs/zenoh.md)."""
        c, st = self.circle, self.settings
        return {"armed": self.armed, "controller": st.controller, "model": st.model,
                "estimator": st.estimator, "compensator": st.compensator, "horizon_s": st.horizon_s,
                "dt_pred_s": st.dt_pred_s,
                "q_diag": list(st.q_diag), "r_diag": list(st.r_diag),
                "circle": {"rho": c.rho, "xi": c.xi, "beta0": c.beta0}, "t_s": self.t,
                "mode": self.mode, "ticks": self.ticks, "realtime": self.realtime,
                "mission": None if self.mission is None else {
                    "state": self.mission.state, "item": self.mission.current, "items": len(self.mission.items),
                    "reached": list(self.mission.reached)},
                "degraded": self.degraded}


class FaultGuard:
    """A controller's exceptions (a solver's, a filter's) as faults of the flight, never its end:
    the tick's forces then come from the saturated LQR law of the commanded circle for
    :data:`FAULT_HOLD_S`, after which a new controller is built for the same settings. Each fault
    is counted (the summary's ``controller_faults``) and said (``say``)."""

    def __init__(self, say: Callable):
        self.say = say
        self.count = 0
        self.until: float | None = None  # flying the LQR fallback until then (simulated s)
        self._safety: LqrController | None = None

    @property
    def active(self) -> bool:
        return self.until is not None

    def _fault(self, t: float, exc: Exception, where: str) -> None:
        self.count += 1
        self.until = t + FAULT_HOLD_S
        self.say(f"controller fault ({where}: {type(exc).__name__}: {str(exc)[:60]}): LQR fallback for "
                 f"{FAULT_HOLD_S:g} s", CRITICAL)

    def step(self, tick: "ControllerTick", t: float, Z: np.ndarray) -> ControlOutput:
        """``tick.ctrl.step(t, Z)``, or the fallback's forces while a fault holds (the controller
        rebuilt, ``tick.ctrl`` replaced, once it is over)."""
        if self.until is not None:
            if t < self.until:
                return self._safety_step(tick, t, Z)
            try:
                tick.ctrl = tick.build(tick.circle, tick.settings)
            except Exception as exc:
                self._fault(t, exc, "rebuild")
                return self._safety_step(tick, t, Z)
            self.until = None
            self.say("controller rebuilt after its fault: closed loop again")
        try:
            return tick.ctrl.step(t, Z)
        except Exception as exc:
            self._fault(t, exc, "step")
            return self._safety_step(tick, t, Z)

    def _safety_step(self, tick: "ControllerTick", t: float, Z: np.ndarray) -> ControlOutput:
        if self._safety is None or not self._safety.circle.same_path(tick.circle):
            # the Q, R diagonals (not an inverse-optimality gain: no SDP inside a tick)
            self._safety = LqrController(tick.circle, dataclasses.replace(tick.settings, controller="lqr", gain=None))
        else:
            self._safety.set_reference(tick.circle)
        out = self._safety.step(t, Z)
        return ControlOutput(forces=out.forces, mode=Mode.FALLBACK_LQR, qp_status="controller fault", qp_failed=True)

    def applied(self, ctrl, t: float, forces) -> None:
        if self.until is None:
            try:
                ctrl.applied(t, forces)
            except Exception as exc:
                self._fault(t, exc, "applied")

    def prepare(self, ctrl, t: float) -> None:
        if self.until is None:
            try:
                ctrl.prepare(t)
            except Exception as exc:
                self._fault(t, exc, "prepare")


class ControllerTick:
    """The flight, one admitted state at a time (see the module docstring).

    Parameters
    ----------
    cfg : FlightConfig
    clock : callable
        A monotonic clock in s, read only around the controller's step to time it.
    """

    def __init__(self, cfg: FlightConfig, clock: Callable[[], float]):
        self.cfg = cfg
        self._clock = clock
        self.settings = cfg.settings
        self.circle: ReferenceCircle = cfg.spec.scenario.circle
        self.f_max = self.circle.params.f_max
        self.armed = cfg.start_armed
        self.drops = Drops()
        self.events: list[tuple[int, str]] = []
        self._neighbours_seen: set[str] = set()
        self.faults = FaultGuard(self.say)  # the controller's exceptions: flown by the LQR fallback
        self.missions = MissionKeeper(self)  # the mission held and its legs' record
        self._fan_fault = None  # the fan fault said (the controller's, autopilot/damage.py)
        self.build = functools.partial(make_controller, compensator=cfg.compensator)  # (circle, settings)
        self._new_flight()
        _warn_unfenced(self)
        if cfg.spec.scenario.mission:  # --mission: flown from the start
            self.missions.set(mission_from_legs(cfg.spec.scenario.mission, self.circle.xi), start=True)

    # ------------------------------------------------------------------ state of one flight
    def _new_flight(self) -> None:
        self.ctrl = self.build(self.circle, self.settings)
        self.faults.until = None  # a new controller: a fault of the flight before is not this one's
        # the summary's tracking fields, accumulated tick by tick (constant memory in flight length)
        self._rec = TrackingStats(self.ctrl.Q, self.ctrl.R, self.settings.tick_s, self.f_max)
        self._pending: tuple | None = None  # the last tick flown, not yet in the record
        self.admission = StateAdmission()
        self.last: Answer | None = None  # the last closed-loop answer
        self.last_usec: int | None = None
        self.beta: float | None = None  # beta unwrapped along the flight
        self.stale = False
        self._zeroed = False
        self._n_spacings = 0  # state spacings seen, and the smallest (usec)
        self._min_spacing: int | None = None
        self._last_wall: float | None = None
        self.missions.restart()  # a restarted SITL: the mission held, from its start

    @property
    def degraded(self) -> bool:  # flying a circle slowed for a weakened fan
        return getattr(self.ctrl, "degraded", None) is not None

    def say(self, text: str, severity: int = INFO) -> None:
        self.events.append((severity, text))

    def pop_events(self) -> list[tuple[int, str]]:
        ev, self.events = self.events, []
        return ev

    @property
    def t(self) -> float | None:
        """Simulated time of the last state flown, s (None before the first)."""
        return self.last.t if self.last is not None else None

    @property
    def t_next(self) -> float:
        """When a change made now takes effect: the next tick's time, s."""
        return self.t + self.settings.tick_s if self.t is not None else 0.0

    @property
    def done(self) -> bool:
        """``--duration`` given and its last tick answered."""
        if not self.cfg.duration_given or self.t is None:
            return False
        return self.t >= self.cfg.last_tick_t - 0.5 * self.settings.tick_s

    @property
    def view(self) -> FlightView:
        """The flight now, as a snapshot of plain values (the ground service's, in its process)."""
        last = self.last
        mission = self.missions.snapshot()
        if last is None:
            return FlightView(self.armed, self.stale, self.circle, self.settings, None, self.t_next,
                              self._rec.ticks + (self._pending is not None), self.cfg.realtime,
                              self.faults.active, mission=mission)
        return FlightView(self.armed, self.stale, self.circle, self.settings, last.t, self.t_next,
                          self._rec.ticks + (self._pending is not None), self.cfg.realtime,
                          self.faults.active, last.time_usec, tuple(last.X.tolist()), last.out.mode,
                          last.out.qp_failed, mission, self.degraded)

    # ------------------------------------------------------------------ commands
    def set_armed(self, arm: bool) -> None:
        """Arm or disarm (from the next answer on); says so when it changes."""
        if arm != self.armed:
            self.armed = arm
            self.say("armed" if arm else "disarmed")

    def set_circle(self, circle: ReferenceCircle) -> None:
        """A new reference from the next tick on (after a fan fault: the circle the controller
        degrades it to, autopilot/damage.py)."""
        self.ctrl.set_reference(circle)
        deg = getattr(self.ctrl, "degraded", None)
        self.circle = deg if deg is not None else circle

    def swap_controller(self, st, ctrl, built_for: ReferenceCircle, text: str) -> None:
        """A controller built elsewhere (the autopilot's builder thread) for the settings ``st``
        about ``built_for``, flown from the next tick on; told the circle if it moved meanwhile."""
        if built_for is not self.circle:
            ctrl.set_reference(self.circle)
        self.ctrl, self.settings = carry_over(ctrl, self.ctrl), st  # a compensator's integrators go on
        self.faults.until = None
        self.rec.set_weights(ctrl.Q, ctrl.R)
        self.say(text)
        _warn_unfenced(self)

    # ------------------------------------------------------------------ the tick
    def receive(self, states: Sequence[tuple[int, np.ndarray | None]], neighbour_phases: Mapping[str, float]
                | None = None, now: float | None = None, read_at: float | None = None) -> Reply:
        """A batch of received states ``(time_usec, X)`` (``X`` None: it failed validation).

        Returns the answer to the newest fresh state, or ``resend`` for a repeat that came alone.
        ``neighbour_phases`` (fleet alignment): the neighbours' latest reference phases. ``now``
        (wall s): a state more than :data:`MAX_JUMP_S` ahead of the last one flown (plus, in real
        time, the wall time since it was read, ``read_at``, default ``now``, times the speed) is
        invalid (a stall between the reading and ``now`` must not shrink the next batch's allowance).
        Raises :class:`TickMismatch` when the states are not spaced by this tick."""
        states = [(tu, None if X is not None and self._jumps(tu, now) else X) for tu, X in states]
        valid = [i for i, (_, X) in enumerate(states) if X is not None]
        self.drops.invalid += len(states) - len(valid)
        if not valid:
            return Reply()
        v = self.admission.judge([states[i][0] for i in valid])
        self.drops.stale += v.stale
        self.drops.duplicate += v.duplicate
        if v.fly is None:
            return Reply(resend=v.resend and self.last is not None)
        if v.restart:
            self.say("sitl restarted: new flight")
            self._new_flight()
        i = valid[v.fly]
        tu, X = states[i]
        self._last_wall = now if read_at is None else read_at
        return Reply.flying(self._fly(tu, np.asarray(X, dtype=float), neighbour_phases), i, v.superseded)

    def _jumps(self, tu: int, now: float | None) -> bool:
        if self.last_usec is None or tu <= self.last_usec:
            return False
        ahead = MAX_JUMP_S
        if self.cfg.realtime and now is not None and self._last_wall is not None:
            ahead += max(0.0, now - self._last_wall) * self.cfg.speed
        return tu - self.last_usec > usec(ahead)

    def _fly(self, tu: int, X: np.ndarray, phases: Mapping[str, float] | None) -> Answer:
        if self.last_usec is not None and tu > self.last_usec:
            self._check_tick(tu - self.last_usec)
        t = tu * 1e-6
        if phases is not None:
            self._align(t, phases)
        Z = cartesian_to_polar(X, beta_near=self.beta)
        self.beta = Z[1]
        # the tick before in the record, if the shell has not put it there (in-process loops): a
        # mission's next leg it decides is flown from this tick, as in the processes
        self.record()
        c0 = self._clock()
        out = self.faults.step(self, t, Z)
        compute = self._clock() - c0
        if getattr(self.ctrl, "fan_fault", None) is not self._fan_fault:
            _adopt_fan_fault(self)
        if self.armed:
            forces = fan_forces(out.forces, self.f_max)
        else:
            forces = np.zeros(2)
            self.faults.applied(self.ctrl, t, forces)  # the estimator predicts with what is really flown
        if out.qp_failed and (self.last is None or self.last.out is None or not self.last.out.qp_failed):
            lqr = _fenced(self.settings) and out.mode == Mode.FALLBACK_LQR
            unfenced = " (the LQR law does not keep the fences)" if lqr else ""
            self.say(f"fallback: {out.mode} ({out.qp_status}){unfenced}", WARNING)
        if self.stale:
            self.stale = self._zeroed = False
            self.say("state back: closed loop")
        faulted = self.faults.active
        est = None if faulted else getattr(self.ctrl, "estimate", None)
        ans = Answer.of(tu, forces, self.armed, t, X, Z, out, compute, est,
                        self.ctrl.bias if est is not None else None, self.circle if faulted else self.ctrl.reference,
                        self.circle)
        self.last, self.last_usec = ans, tu
        self.admission.flown(tu)
        # the error of the state flown against the circle tracked (with an estimator: its
        # estimate against the biased target), as in rhc-sim; recorded once the answer is out
        self._pending = (t, Z if est is None else est, out.forces if self.armed else (0.0, 0.0),
                         ans.reference, compute, out.qp_failed)
        return ans

    @property
    def rec(self) -> TrackingStats:
        """The flight's tracking record, the last tick included."""
        self.record()
        return self._rec

    def prepare(self) -> None:
        """Build the next tick's QP now (the controller's preparation phase: the RHC's model,
        linearized and factorized, so the next state only needs the solve). The shell calls it
        once the answer is out; the time it takes counts in the tick's compute time."""
        if self.last is None or self.last.out is None:
            return
        if self.faults.active:
            return
        c0 = self._clock()
        # the next state's time as _fly will take it from its time_usec (a state at another
        # time, a lost one's successor in real time, is prepared for when it comes)
        self.faults.prepare(self.ctrl, usec(self.t + self.settings.tick_s) * 1e-6)
        if self._pending is not None:  # the record's compute time: the step's and this
            t, Z, u, ref, compute, failed = self._pending
            self._pending = (t, Z, u, ref, compute + self._clock() - c0, failed)

    def record(self) -> None:
        """Put the last tick flown into the record. The shell calls it after sending the answer
        (the record's bookkeeping is then off the state-to-controls path); anything that reads
        the record calls it first."""
        if self._pending is not None:
            p, self._pending = self._pending, None
            self._rec.add_tick(*p)
            self.missions.on_tick(*p[:5])

    def _check_tick(self, spacing_usec: int) -> None:
        """Refuse a SITL whose states are not spaced by this autopilot's tick.

        A tick mismatch would fly at the wrong rate and mis-scale every integral of the summary
        (``--tick 0.04`` against a 0.02 s SITL reported twice the true cost).
        """
        tick_usec = usec(self.settings.tick_s)
        n = round(spacing_usec / tick_usec)
        exact = n >= 1 and abs(spacing_usec - n * tick_usec) <= 2  # usec rounding of k * tick
        self._n_spacings += 1
        self._min_spacing = spacing_usec if self._min_spacing is None else min(self._min_spacing, spacing_usec)
        decided = not self.cfg.realtime or self._n_spacings >= TICK_SPACINGS
        if not exact or (decided and self._min_spacing > tick_usec + 2):
            sitl = self._min_spacing * 1e-6 if exact else spacing_usec * 1e-6
            raise TickMismatch(f"the SITL ticks every {sitl:g} s (the spacing of its states' time_usec) but this "
                               f"autopilot's --tick is {self.settings.tick_s:g} s: give both the same --tick")

    def _align(self, t: float, phases: Mapping[str, float]) -> None:
        """One step of the bounded alignment law on this vehicle's reference phase (eq. 16)."""
        if set(phases) != self._neighbours_seen:
            for j in sorted(self._neighbours_seen - set(phases)):
                self.say(f"neighbour {j} gone: dropped from the alignment")
            for j in sorted(set(phases) - self._neighbours_seen):
                self.say(f"neighbour {j} joined the alignment")
            self._neighbours_seen = set(phases)
        if self.t is not None and phases:
            dt = t - self.t
            if 0.0 < dt <= 1.0:
                rate = self.cfg.align_gain * phase_alignment_rate(self.circle.beta0, phases.values())
                c = self.circle
                self.set_circle(ReferenceCircle(c.rho, c.xi, c.beta0 + rate * dt, c.params))

    def open_loop(self, n_missed: int) -> Answer | None:
        """Real time, no new state for ``n_missed`` ticks: the rest of the last plan, then zero.

        None before the first state (nothing to continue)."""
        if self.last is None:
            return None
        if not self.stale:
            self.stale = True
            self.say(f"failsafe: no state for {n_missed} ticks: open loop", CRITICAL)
        tick = self.settings.tick_s
        t = self.last.t + n_missed * tick
        forces = np.zeros(2)
        out = self.last.out
        k = int((n_missed * tick) / self.settings.dt_pred_s)
        if self.armed and out is not None and out.plan_forces is not None and k < len(out.plan_forces):
            forces = fan_forces(out.plan_forces[k], self.f_max)
        elif not self._zeroed:
            self._zeroed = True
            self.say("link lost: plan used up, commanding zero", CRITICAL)
        self.faults.applied(self.ctrl, t, forces)
        return Answer(usec(t), forces, self.armed, t, self.last.X, self.last.Z)

    # ------------------------------------------------------------------ outputs
    def sample(self, ans: Answer, link: dict | None = None, seq: int = 0) -> dict:
        """The telemetry sample of an answer (:mod:`rhcflight.autopilot.telemetry`)."""
        st = self.settings
        ref = ans.reference if ans.reference is not None else self.ctrl.reference
        return telemetry_sample(ans.t, ans.X, ans.Z, ref, ans.forces, ans.out, ans.compute_s,
                                ans.armed, st.controller, st.model, link, Z_est=ans.Z_est, bias=ans.bias, seq=seq,
                                commanded=ans.commanded if ans.commanded is not None else self.circle,
                                fences=(st.keepouts, st.inclusion), compiled=st.tuning.kernels == "compiled")

    def status(self) -> dict:
        return self.view.status()

    def summary(self, deadline_misses: int = 0) -> dict:
        """The tracking and controller part of the flight summary (its head first)."""
        head = summary_head(self.cfg.spec.scenario, self.settings, self.rec.ticks)
        if not self.rec.ticks:
            return head
        legs = self.missions.legs_summary()
        part = getattr(self.ctrl, "summary_part", None)  # a compensator: what specified the flight
        return merge(head, self.rec.fields(deadline_misses), {"controller_faults": self.faults.count},
                     {"legs": legs} if legs else {}, fault_fields(self.ctrl), {"compensator": part()} if part else {})


def _fenced(settings) -> bool:
    return bool(settings.keepouts) or settings.inclusion is not None


def _warn_unfenced(tick: ControllerTick) -> None:
    """The LQR law flies as if there were no fences (docs/fences.md): said when it is chosen."""
    if _fenced(tick.settings) and tick.settings.controller == "lqr":
        tick.say("lqr: the fences are not kept (the LQR law does not know them; the RHC plans around them)", WARNING)


def _adopt_fan_fault(tick: ControllerTick) -> None:
    """A weakened fan declared by the controller (autopilot/damage.py): said, and the circle it
    flies instead, if any, is the flight's commanded circle from now on (the DEGRADED mode)."""
    tick._fan_fault, deg = getattr(tick.ctrl, "fan_fault", None), getattr(tick.ctrl, "degraded", None)
    if tick._fan_fault is None:
        return  # a new controller (a rebuild, a restarted SITL): it watches the fans afresh
    tick.say(fault_text(tick._fan_fault, deg), CRITICAL)
    if deg is not None:
        tick.circle = deg
