"""Rate limits for what the ground-station links may ask of the autopilot (pure: the caller passes
the time in).

:class:`TokenBucket` is the classic limiter: ``rate`` tokens a second up to ``burst``; a request
takes one or is refused. :class:`PeerLimiter` keeps one bucket per peer (an address, a Zenoh
session) and one for all of them together, so that one noisy peer cannot take the others' share,
and many peers together cannot take more than the total. Its table of peers is bounded (the oldest
forgotten first): a flood from many source ports cannot grow memory.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

__all__ = ["TokenBucket", "PeerLimiter", "Limits"]


class TokenBucket:
    """``rate`` requests a second on average, up to ``burst`` at once.

    Parameters
    ----------
    rate : float
        Tokens added per second (> 0).
    burst : float
        The bucket's size (>= 1): how many requests may come at once after a quiet spell.
    """

    __slots__ = ("rate", "burst", "_tokens", "_t")

    def __init__(self, rate: float, burst: float):
        if not (math.isfinite(rate) and rate > 0.0 and math.isfinite(burst) and burst >= 1.0):
            raise ValueError(f"token bucket rate={rate!r} must be > 0 and burst={burst!r} >= 1")
        self.rate, self.burst = float(rate), float(burst)
        self._tokens = float(burst)
        self._t: float | None = None

    def take(self, now: float, n: float = 1.0) -> bool:
        """Take ``n`` tokens at time ``now`` (s, monotonic): True if there were enough."""
        if self._t is not None and now > self._t:
            self._tokens = min(self.burst, self._tokens + (now - self._t) * self.rate)
        if self._t is None or now > self._t:
            self._t = now
        if self._tokens >= n:
            self._tokens -= n
            return True
        return False


@dataclass(frozen=True)
class Limits:
    """One limit: per peer and in total, each ``rate`` a second with a ``burst``."""

    peer_rate: float
    peer_burst: float
    total_rate: float
    total_burst: float


class PeerLimiter:
    """A bucket per peer and one for all peers (see the module docstring).

    Parameters
    ----------
    limits : Limits
    max_peers : int
        Peers remembered at once; a new one beyond it evicts the least recently seen (which
        starts with a full bucket if it comes back: the total still bounds them all).
    """

    def __init__(self, limits: Limits, max_peers: int = 256):
        self.limits = limits
        self.max_peers = max_peers
        self._total = TokenBucket(limits.total_rate, limits.total_burst)
        self._peers: OrderedDict = OrderedDict()
        self.refused = 0

    def __len__(self) -> int:
        """Peers remembered now (at most ``max_peers``)."""
        return len(self._peers)

    def allow(self, peer, now: float) -> bool:
        """One request from ``peer`` at ``now``: True if within both limits (counted in
        :attr:`refused` if not)."""
        b = self._peers.get(peer)
        if b is None:
            b = self._peers[peer] = TokenBucket(self.limits.peer_rate, self.limits.peer_burst)
            if len(self._peers) > self.max_peers:
                self._peers.popitem(last=False)
        else:
            self._peers.move_to_end(peer)
        # the peer's own bucket first: a peer over its share does not drain the total
        if b.take(now) and self._total.take(now):
            return True
        self.refused += 1
        return False
