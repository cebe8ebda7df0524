"""The autopilot's state admission rule, in-process: new, repeat, stale, restarted SITL, batches.

The rule is tested here only; ``tests/test_autopilot_core.py`` tests that the controller tick flies
what it admits and counts the rest."""

import pytest

from rhcflight.autopilot.admission import StateAdmission, Verdict


def _flown(*usecs):
    a = StateAdmission()
    for tu in usecs:
        a.flown(tu)
    return a


#: (states flown before, a batch's time_usec in arrival order, the verdict)
RULES = [
    ((), [0], Verdict(fly=0)),  # the first state
    ((0,), [20_000], Verdict(fly=0)),  # every newer one
    ((0, 20_000), [20_000], Verdict(fly=None, resend=True, duplicate=1)),  # a repeat: answered again, counted
    ((0, 20_000, 40_000), [20_000], Verdict(fly=None, stale=1)),  # an older one
    ((0, 1_020_000), [0], Verdict(fly=0, restart=True)),  # time zero after a second: a restarted SITL
    ((0, 980_000), [0], Verdict(fly=None, stale=1)),  # ... before it: a stale state
    # a batch flies its newest and counts every other state once: 40_000 (overtaken) and 0 stale, two
    # repeats (a repeat that comes with a newer state is a duplicate too: the first release's
    # real-time loop dropped it uncounted, unlike its lockstep loop)
    ((0, 20_000), [20_000, 60_000, 40_000, 0, 20_000], Verdict(fly=1, stale=2, duplicate=2, superseded=1)),
]


@pytest.mark.parametrize("flown, batch, verdict", RULES, ids=[f"{len(f)}-flown-{b}" for f, b, _ in RULES])
def test_the_admission_rule(flown, batch, verdict):
    v = _flown(*flown).judge(batch)
    assert v == verdict
    assert v.stale + v.duplicate + (v.fly is not None) == len(batch)  # each state flown or counted, once
    assert v.superseded <= v.stale


def test_judging_changes_nothing_until_the_state_is_flown():
    a = _flown(0)
    assert a.judge([20_000]).fly == 0 and a.judge([20_000]).fly == 0
    a.flown(20_000)
    assert a.judge([20_000]).resend
