"""The autopilot's state admission rule, in-process: new, repeat, stale, restarted SITL."""

from rhcflight.autopilot.admission import StateAdmission, Verdict


def _flown(*usecs):
    a = StateAdmission()
    for tu in usecs:
        a.flown(tu)
    return a


def test_the_first_state_and_every_newer_one_is_flown():
    a = StateAdmission()
    assert a.judge([0]) == Verdict(fly=0)
    a.flown(0)
    assert a.judge([20_000]) == Verdict(fly=0)


def test_a_repeat_is_answered_again_and_counted():
    assert _flown(0, 20_000).judge([20_000]) == Verdict(fly=None, resend=True, duplicate=1)


def test_an_older_state_is_stale():
    assert _flown(0, 20_000, 40_000).judge([20_000]) == Verdict(fly=None, stale=1)


def test_time_zero_after_a_second_is_a_restarted_sitl_before_it_a_stale_state():
    assert _flown(0, 1_020_000).judge([0]) == Verdict(fly=0, restart=True)
    assert _flown(0, 980_000).judge([0]) == Verdict(fly=None, stale=1)


def test_a_batch_flies_its_newest_and_counts_every_other_state_once():
    """A repeat that comes with a newer state is a duplicate too (the first release's real-time loop
    dropped it uncounted, unlike its lockstep loop)."""
    a = _flown(0, 20_000)
    v = a.judge([20_000, 60_000, 40_000, 0, 20_000])
    assert v == Verdict(fly=1, stale=2, duplicate=2, superseded=1)  # 40_000 (overtaken) and 0 stale, two repeats
    assert v.stale + v.duplicate + 1 == 5


def test_judging_changes_nothing_until_the_state_is_flown():
    a = _flown(0)
    assert a.judge([20_000]).fly == 0 and a.judge([20_000]).fly == 0
    a.flown(20_000)
    assert a.judge([20_000]).resend
