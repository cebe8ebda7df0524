"""Seeded fault injection on the SITL's side of the sim link, both ways (boundary: reads the
wall clock to hold datagrams back). The SITL's loops see a :class:`FaultyLink` exactly as an
:class:`~rhcflight.common.link.Endpoint` (``send``, ``poll``, ``mav``, ``counters``).
"""

from __future__ import annotations

import heapq
import time

import numpy as np

from rhcflight.common import link

from .simulator import LinkFaults

__all__ = ["FaultyLink"]


class FaultyLink:
    """Fault injection on the sim link, both ways, seeded: loss, delay + jitter, duplication,
    reordering (a reordered datagram is held back by an extra ``2 * jitter + tick``)."""

    def __init__(self, ep: link.Endpoint, faults: LinkFaults, rng: np.random.Generator, *, hold: float = 0.02):
        self._ep, self._rng = ep, rng
        self._loss, self._delay, self._jitter = faults.loss, faults.delay, faults.jitter
        self._dup, self._reorder, self._hold = faults.duplicate, faults.reorder, hold
        self.mav, self.counters = ep.mav, ep.counters
        self.faults = {"dropped": 0, "duplicated": 0, "reordered": 0}
        self._out: list = []  # heap of (due, seq, bytes)
        self._in: list = []  # heap of (due, seq, message)
        self._seq = 0

    def _schedule(self, heap, item) -> None:
        """Copies of ``item`` into ``heap`` with their faults (none if it is lost)."""
        r = self._rng
        if r.random() < self._loss:
            self.faults["dropped"] += 1
            return
        copies = 2 if r.random() < self._dup else 1
        self.faults["duplicated"] += copies - 1
        now = time.monotonic()
        for _ in range(copies):
            due = now + self._delay + self._jitter * r.random()
            if r.random() < self._reorder:
                due += 2.0 * self._jitter + self._hold
                self.faults["reordered"] += 1
            self._seq += 1
            heapq.heappush(heap, (due, self._seq, item))

    def _due(self, heap) -> list:
        now, out = time.monotonic(), []
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        return out

    def send(self, msg) -> None:
        self._send_packed(self._ep.pack(msg))

    def send_fields(self, cls, fields) -> None:
        self._send_packed(self._ep.pack_fields(cls, fields))

    def _send_packed(self, buf: bytes) -> None:
        # packed when sent: the sequence number and signing time are the sender's
        self._schedule(self._out, buf)
        for b in self._due(self._out):
            self._ep.send_bytes(b)

    def poll(self, timeout: float) -> list:
        end = time.monotonic() + max(0.0, timeout)
        while True:
            for b in self._due(self._out):
                self._ep.send_bytes(b)
            ready = self._due(self._in)
            if ready:
                return ready
            nxt = min([end] + [h[0][0] for h in (self._out, self._in) if h])
            for m in self._ep.poll(max(0.0, nxt - time.monotonic())):
                self._schedule(self._in, m)
            if time.monotonic() >= end and not (self._in and self._in[0][0] <= end):
                return self._due(self._in)

    def close(self) -> None:
        self._ep.close()
