"""The hard-tick policy on its own: its events passed in, its state read out (as PX4's Takeoff)."""

from rhcflight.autopilot.hard_ticks import HardState, HardTickPolicy


def _hard_osqp_tick(p: HardTickPolicy, max_iter=60):
    """OSQP takes the QP, does not finish it, the hard solver does: returns OSQP's cap."""
    cap = p.osqp_started(max_iter)
    p.hard_solved_after_osqp()
    return cap


def test_a_stretch_holds_then_retries_then_doubles_then_resets():
    p = HardTickPolicy(hard_hold=2, hard_hold_max=6, retry_iter=30)
    assert p.state is HardState.OSQP and not p.route(True)
    assert _hard_osqp_tick(p) is None  # the usual cap: no retry
    assert p.state is HardState.HOLD and p.held == 2
    for left in (1, 0):  # the hold: straight to the hard solver
        assert p.route(True)
        p.held_solved()
        assert p.held == left
    assert p.state is HardState.RETRY
    assert not p.route(True)
    assert _hard_osqp_tick(p) == 30  # the retry's cap, not finished: a hold twice as long
    assert p.held == 4
    for _ in range(4):
        assert p.route(True)
        p.held_solved()
    assert _hard_osqp_tick(p) == 30 and p.held == 6  # no longer than hard_hold_max
    for _ in range(6):
        assert p.route(True)
        p.held_solved()
    assert p.osqp_started(60) == 30  # the retry finishes: the stretch is over
    assert p.state is HardState.OSQP and p.osqp_started(60) is None
    assert _hard_osqp_tick(p) is None and p.held == 2  # a new stretch: the first hold again


def test_no_hold_where_a_tick_may_not_skip_osqp():
    """A time budget (OSQP's own timer) or the update_s scheme's SQP: every QP tries OSQP first."""
    p = HardTickPolicy(hard_hold=3, hard_hold_max=8, retry_iter=30)
    _hard_osqp_tick(p)
    assert not p.route(False) and p.held == 3  # the hold waits for a QP that may take it
    assert p.route(True) and p.held == 2


def test_a_held_qp_the_hard_solver_fails_goes_to_osqp_with_the_hold_counted():
    p = HardTickPolicy(hard_hold=1, hard_hold_max=4, retry_iter=20)
    _hard_osqp_tick(p)
    assert p.route(True)  # held, but the hard solver fails (no held_solved): OSQP takes it
    assert p.osqp_started(60) is None and p.state is HardState.OSQP
