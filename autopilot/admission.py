"""Which received state the autopilot flies: the new / repeat / stale / restarted-SITL rule, once.

Pure (no sockets, no clock): the autopilot's lockstep loop judges each state as it comes (a
batch of one), the real-time loop judges every state of a poll at once, by the same rule:

- a state newer than the last one flown is *fresh*; of the fresh states of a batch the newest is
  flown and every other one is counted *stale*;
- ``time_usec = 0`` after more than ``restart_jump_s`` of flight is a restarted SITL: fresh, and
  the flight starts anew;
- a state with the last flown ``time_usec`` is a *repeat* (the SITL re-sent it: our answer was
  lost). Every repeat is counted as a duplicate; when no fresh state came with it, the cached
  answer is sent again, so a resend never changes the flight;
- anything older is counted stale and dropped.

States are validated (parsed, checked for plausibility) before they are judged: an invalid
packet never displaces a valid one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from rhcflight.common.timebase import usec

__all__ = ["Verdict", "StateAdmission", "RESTART_JUMP_S", "usec"]

#: A state at time 0 after this much flight (s) is a restarted SITL, not a stale packet.
RESTART_JUMP_S = 1.0


@dataclass(frozen=True)
class Verdict:
    """What to do with one batch of valid states.

    Attributes
    ----------
    fly : int or None
        Index (in the batch) of the state to fly, or None.
    restart : bool
        The state to fly is a restarted SITL's first: start a new flight before flying it.
    resend : bool
        No state to fly, but a repeat came: send the cached answer again.
    stale, duplicate : int
        How many states of the batch to count as stale and as duplicates.
    superseded : int
        Of the stale ones, how many were fresh but not the newest: states that came in time and
        were not answered before the next (in real time, each is a missed deadline).
    """

    fly: int | None
    restart: bool = False
    resend: bool = False
    stale: int = 0
    duplicate: int = 0
    superseded: int = 0


#: The verdict on a batch of one fresh state, the common case (frozen: one for all).
_FLY_THE_ONE = Verdict(fly=0)


class StateAdmission:
    """The rule above, with the ``time_usec`` of the last state flown as its only state."""

    def __init__(self, restart_jump_s: float = RESTART_JUMP_S):
        self.restart_jump_usec = usec(restart_jump_s)
        self.last_usec: int | None = None

    def _is_restart(self, tu: int) -> bool:
        return tu == 0 and self.last_usec is not None and self.last_usec > self.restart_jump_usec

    def judge(self, usecs: Sequence[int]) -> Verdict:
        """The verdict on a batch of states' ``time_usec`` (it changes nothing: see :meth:`flown`)."""
        last = self.last_usec
        if len(usecs) == 1 and (last is None or usecs[0] > last):
            return _FLY_THE_ONE  # one fresh state (every tick): fly it (newer than the last: no restart)
        fresh = [i for i, tu in enumerate(usecs) if last is None or tu > last or self._is_restart(tu)]
        repeats = sum(1 for tu in usecs if last is not None and tu == last)
        fly = max(fresh, key=lambda i: usecs[i]) if fresh else None
        stale = len(usecs) - len(fresh) - repeats + max(0, len(fresh) - 1)
        return Verdict(fly=fly, restart=fly is not None and self._is_restart(usecs[fly]),
                       resend=fly is None and repeats > 0, stale=stale, duplicate=repeats,
                       superseded=max(0, len(fresh) - 1))

    def flown(self, tu: int) -> None:
        """Record that the state of ``time_usec = tu`` was flown."""
        self.last_usec = tu
