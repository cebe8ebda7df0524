"""The ground service's rate limits (pure) and the parameter list's pacing (GcsHandler, in-process)."""

import pytest

from rhcflight.autopilot.budget import Limits, PeerLimiter, TokenBucket
from rhcflight.autopilot.gcs import PARAM_LIST_EVERY_S, PARAM_PACE_S
from rhcflight.common.link import mavlink
from rhcflight.autopilot.params import PARAMS

from .test_autopilot_core import _X0, _from_gcs, _gcs


def test_a_token_bucket_allows_its_burst_then_its_rate():
    b = TokenBucket(rate=10.0, burst=3.0)
    assert [b.take(0.0) for _ in range(4)] == [True, True, True, False]
    assert not b.take(0.05) and b.take(0.1)  # one token per 0.1 s
    assert [b.take(10.0) for _ in range(4)] == [True, True, True, False]  # never more than the burst
    with pytest.raises(ValueError, match="rate=0"):
        TokenBucket(0, 1)


def test_one_noisy_peer_does_not_take_the_others_share_and_all_together_not_the_total():
    lim = PeerLimiter(Limits(peer_rate=10, peer_burst=5, total_rate=100, total_burst=12), max_peers=3)
    noisy = [lim.allow("a", 0.0) for _ in range(50)]
    assert sum(noisy) == 5 and lim.refused == 45  # its own bucket: the total untouched beyond it
    assert sum(lim.allow("b", 0.0) for _ in range(10)) == 5
    assert sum(lim.allow("c", 0.0) for _ in range(10)) == 2  # the total's 12 spent
    for k in range(1000):  # many source ports: the table stays bounded
        lim.allow(("127.0.0.1", 40000 + k), 1.0 + k)
    assert len(lim) == 3


def test_a_parameter_list_is_answered_paced_and_one_at_a_time():
    tk, g, mav = _gcs()
    tk.receive([(0, _X0())])
    sent = []
    req = _from_gcs(mav.param_request_list_encode(1, 1))
    g.periodic(0.0)
    for _ in range(100):  # a flood of requests: one list
        g.handle([req], reply=sent.append)
    assert sent == []  # nothing at once: the list goes out with the telemetry, paced
    out = [m for m in g.periodic(0.0 + 0.5 * PARAM_PACE_S) if m.get_type() == "PARAM_VALUE"]
    assert len(out) == 1
    t, values = 0.0, out
    while t < 1.0:
        t += PARAM_PACE_S
        values += [m for m in g.periodic(t) if m.get_type() == "PARAM_VALUE"]
    assert [m.param_index for m in values] == list(range(len(PARAMS)))  # the whole list, once
    g.handle([req], reply=sent.append)  # a new request after PARAM_LIST_EVERY_S: a new list
    more = [m for k in range(1, 40) for m in g.periodic(t + k * PARAM_PACE_S) if m.get_type() == "PARAM_VALUE"]
    assert len(more) == len(PARAMS) and t >= PARAM_LIST_EVERY_S
    assert mavlink.MAVLINK_MSG_ID_PARAM_VALUE == values[0].id
