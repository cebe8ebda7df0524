"""Which solver takes the RHC's next QP: the hard-tick policy, a small state machine.

Pure. Hard ticks come in stretches (a far-off start, a floor constraint coming active): OSQP
spends its whole iteration cap on each (60 iterations: ~0.9 ms of a 1.6 ms tick) before the hard
solver (DAQP on the condensed QP) takes it. So once OSQP has not finished a QP and the hard solver
has, the next ``hard_hold`` QPs go to the hard solver at once (a *hold*); then OSQP gets one QP
back with only ``retry_iter`` iterations (the *retry*): if it finishes, the stretch is over; if not,
the hard solver takes that QP too and the next hold is twice as long (up to ``hard_hold_max``).
Holds apply only where a tick may skip OSQP: plans made every tick (not the ``update_s`` scheme's
SQP) without a time budget (the budget is OSQP's own timer).

As PX4's ``Takeoff`` state machine, it is driven from outside and tested by passing its events in
(:meth:`HardTickPolicy.route`, :meth:`HardTickPolicy.held_solved`, :meth:`HardTickPolicy.osqp_started`,
:meth:`HardTickPolicy.hard_solved_after_osqp`).
"""

from __future__ import annotations

from enum import Enum

__all__ = ["HardState", "HardTickPolicy"]


class HardState(Enum):
    """Where the policy is: OSQP first (``OSQP``), the hard solver at once (``HOLD``, ``held``
    QPs to go), or OSQP's capped retry next (``RETRY``)."""

    OSQP = "osqp"
    HOLD = "hold"
    RETRY = "retry"


class HardTickPolicy:
    """See the module docstring.

    Parameters
    ----------
    hard_hold, hard_hold_max : int
        The first hold's length and the longest, QPs.
    retry_iter : int
        OSQP's cap on a retry.
    """

    def __init__(self, hard_hold: int, hard_hold_max: int, retry_iter: int):
        self.hard_hold, self.hard_hold_max, self.retry_iter = hard_hold, hard_hold_max, retry_iter
        self.held = 0  # QPs still to go straight to the hard solver
        self.hold_len = hard_hold  # the next hold's length (doubled by a retry OSQP did not finish)
        self._retry = False  # the next OSQP solve is a hold's retry
        self._this_retry = False  # the OSQP solve under way is one

    @property
    def state(self) -> HardState:
        if self.held:
            return HardState.HOLD
        return HardState.RETRY if self._retry else HardState.OSQP

    def route(self, may_hold: bool) -> bool:
        """The next QP: True if it goes to the hard solver at once (a hold's; counted off the
        hold). ``may_hold``: this QP may skip OSQP (a per-tick plan, no time budget)."""
        if self.held > 0 and may_hold:
            self.held -= 1
            return True
        return False

    def held_solved(self) -> None:
        """The hold's QP was solved by the hard solver: the hold's last one makes the next a retry."""
        self._retry = self.held == 0

    def osqp_started(self, max_iter: int) -> int | None:
        """OSQP takes the QP: its cap for this solve (a retry's, else None: the usual one)."""
        self._this_retry, self._retry = self._retry, False
        return min(max_iter, self.retry_iter) if self._this_retry else None

    def hard_solved_after_osqp(self) -> None:
        """OSQP did not finish and the hard solver did: a hold starts (twice as long after a retry)."""
        self.hold_len = min(2 * self.hold_len, self.hard_hold_max) if self._this_retry else self.hard_hold
        self.held = self.hold_len
