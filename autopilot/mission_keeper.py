"""The mission a flight holds: its legs flown one after another by the flight's tick (pure).

:class:`~rhcflight.autopilot.tick.ControllerTick` owns one :class:`MissionKeeper`; the commands'
changes (``MissionChange``, ``MissionControl``, a circle commanded) call it between two ticks, and
the tick's record hands it each tick flown (:meth:`MissionKeeper.on_tick`), from which the
:class:`~rhcflight.common.mission.MissionRun` decides when a leg's circle is reached and when the
next one is commanded (as ``cmd/circle`` commands one: the reference point keeps its phase).
"""

from __future__ import annotations

from .commands import CircleChange
from rhcflight.common.mission import ACTIVE, COMPLETE, Mission, MissionRun, MissionView

__all__ = ["MissionKeeper"]


class MissionKeeper:
    """The mission held by ``tick`` (a :class:`~rhcflight.autopilot.tick.ControllerTick`) and the
    record of every leg flown, missions replaced included (the summary's ``legs``)."""

    def __init__(self, tick):
        self.tick = tick
        self.run: MissionRun | None = None
        self._legs_before: list[dict] = []

    def _weights(self) -> tuple:
        tk = self.tick
        return (tk.ctrl.Q, tk.ctrl.R, tk.settings.tick_s, tk.f_max)

    def snapshot(self) -> MissionView | None:
        return self.run.snapshot() if self.run is not None else None

    def legs_summary(self) -> list[dict]:
        return self._legs_before + (self.run.legs_summary() if self.run is not None else [])

    def restart(self) -> None:
        """A new flight (a restarted SITL): the mission held, not started."""
        if self.run is not None:
            self.run = MissionRun(self.run.mission, *self._weights())

    def set(self, mission: Mission | None, start: bool = False) -> None:
        """Hold ``mission`` (None: none), replacing the last (its legs kept for the summary); fly it
        from its first leg with ``start``."""
        tk = self.tick
        if self.run is not None:
            self.run.pause(tk.t_next)
            self._legs_before += self.run.legs_summary()
        self.run = MissionRun(mission, *self._weights()) if mission is not None else None
        tk.say(f"mission: {len(mission.legs)} legs held" if mission is not None else "mission cleared")
        if start and mission is not None:
            self.start(None)

    def start(self, item: int | None) -> None:
        """Fly the mission held from the leg at or after ``item`` (None: the leg it is on)."""
        index = None if item is None else self.run.mission.leg_at(item)
        self._fly(self.run.start(self.tick.t_next, index))

    def pause(self, why: str) -> None:
        """Leave the mission flying for the circle flown (its leg's record ends)."""
        if self.run is not None and self.run.state == ACTIVE:
            self.run.pause(self.tick.t_next)
            self.tick.say(f"mission paused ({why}) at item {self.run.current_item}")

    def set_current(self, item: int) -> None:
        """The leg at or after ``item`` the current one: flown now if the mission is flying."""
        index = self.run.mission.leg_at(item)
        if self.run.state == ACTIVE:
            self._fly(self.run.start(self.tick.t_next, index))
        else:
            self.run.index = index

    def _fly(self, leg) -> None:
        tk = self.tick
        tk.set_circle(CircleChange(leg.rho, leg.xi).circle(tk.circle, tk.t_next))
        tk.say(f"mission: {leg.describe()}")

    def on_tick(self, t: float, Z, u, ref, compute: float) -> None:
        """A recorded tick (what the controller flew against the circle it tracked): in the leg's
        record; its circle reached, the leg ended: the next leg's circle commanded."""
        run, tk = self.run, self.tick
        if run is None or run.state != ACTIVE:
            return  # (the "complete" below is said once: on the tick the last leg ends)
        n_reached = len(run.reached)
        # a leg progresses only in closed loop
        nxt = run.tick(t, Z, u, ref, compute, progress=tk.armed and not tk.stale and not tk.faults.active)
        if len(run.reached) > n_reached:
            tk.say(f"mission: item {run.reached[-1]} reached")
        if nxt is not None:
            self._fly(nxt)
        elif run.state == COMPLETE:
            tk.say(f"mission complete: flying on at item {run.current_item}")
