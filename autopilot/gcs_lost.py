"""The GCS-lost failsafe: what the vehicle does when its ground stations fall silent (issue 29).

Pure (no sockets, no clock): :class:`GcsLostWatch` is told the time and when a ground station was
last heard; the ground service (``autopilot.service``) calls it every slice and submits the change
it returns, through the one command layer (``autopilot.commands``).

The rule (PX4's ``NAV_DLL_ACT`` and ``COM_DL_LOSS_T`` are the model): armed, with the action
``settings.gcs_lost`` not ``continue`` (the default: off), once a ground station has been heard on
the MAVLink GCS or API port, no valid MAVLink from any of them for ``settings.gcs_lost_s`` seconds
of wall time is a lost link. It acts once per loss: ``hold`` pauses a mission under way (the leg's
circle flown on: a loiter) and puts the constrained RHC in charge if the LQR flew; ``disarm``
disarms. A ground station heard again ends the loss (nothing is undone: the operator resumes),
and a later silence acts again. Zenoh clients are not ground stations here: they are sessions
of the fleet and of the operator's scripts, which the vehicle does not hear between commands.
"""

from __future__ import annotations

from dataclasses import dataclass

from rhcflight.common.mission import ACTIVE
from .commands import ArmChange, Changes, MissionControl

__all__ = ["GcsLostWatch", "GcsLost", "lost_change", "RETRY_S"]


@dataclass(frozen=True)
class GcsLost:
    """A lost link: the action to take and the silence (s) that triggered it."""

    action: str
    silent_s: float

    @property
    def text(self) -> str:
        what = {"hold": "hold (the circle flown, a mission paused)", "disarm": "disarm"}[self.action]
        return f"failsafe: no ground station for {self.silent_s:.1f} s: {what}"


#: A failsafe's change that was refused (the command layer busy, the RHC not buildable now) is
#: asked again this long after (wall s), while the silence lasts.
RETRY_S = 1.0


class GcsLostWatch:
    """Declares a lost ground-station link at most once per silence, and again every
    :data:`RETRY_S` while the change it asked for is refused (:meth:`refused`)."""

    def __init__(self) -> None:
        self.acted_on: float | None = None  # the last_heard the failsafe acted on (None: not lost)
        self.losses = 0
        self._retry: tuple[float, float] | None = None  # (last_heard, not before): a refused change

    def update(self, now: float, last_heard: float | None, armed: bool, action: str,
               timeout_s: float) -> GcsLost | None:
        """The :class:`GcsLost` to act on now, or None.

        Parameters
        ----------
        now, last_heard : float
            Monotonic wall s; ``last_heard`` None before any ground station was heard.
        armed : bool
        action : {"continue", "hold", "disarm"}
        timeout_s : float
        """
        if last_heard is None or action == "continue" or not armed:
            return None
        silent = now - last_heard
        if silent <= timeout_s or self.acted_on == last_heard:
            return None
        retry = self._retry is not None and self._retry[0] == last_heard
        if retry and now < self._retry[1]:
            return None
        self.acted_on, self._retry = last_heard, None
        self.losses += not retry  # a retry is the same loss
        return GcsLost(action, silent)

    def refused(self, now: float) -> None:
        """The change asked for the loss declared last was refused: it is declared again
        :data:`RETRY_S` after ``now`` if no ground station is heard meanwhile (PX4 keeps its
        failsafe action requested until it takes; a vehicle that flies on without its ground
        station because the command layer was busy once has no failsafe)."""
        if self.acted_on is not None:
            self._retry = (self.acted_on, now + RETRY_S)
            self.acted_on = None


def lost_change(lost: GcsLost, view, commands):
    """The change a lost link asks of the flight (``view``, through ``commands``, the command
    layer), or None when the flight already does it (``hold`` on a circle the RHC flies).
    Raises :class:`~rhcflight.autopilot.commands.CommandError` when the RHC cannot be built
    now (busy): the loss is declared, and the vehicle flies on as it was."""
    if lost.action == "disarm":
        return ArmChange(False)
    parts = []
    if view.mission is not None and view.mission.state == ACTIVE:
        parts.append(MissionControl("pause", why="ground station lost"))
    if view.settings.controller != "rhc":
        parts.append(commands.prepare_param("CTRL_TYPE", 0.0, view))
    return Changes(tuple(parts)) if parts else None
