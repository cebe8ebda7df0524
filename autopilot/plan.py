"""A plan the RHC made, or why it made none (what its solvers and its SQP return), and the plan it
keeps (pure)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Plan", "NoPlan", "StoredPlan"]


class Plan(NamedTuple):
    """A plan: polar states ``Z`` ``(N + 1, 6)``, forces ``U`` ``(N, 2)``, and the largest floor
    slack ``slack`` (m; the SQP's: its objective instead, while it descends)."""

    Z: np.ndarray
    U: np.ndarray
    slack: float
    ok = True


class NoPlan(NamedTuple):
    """No plan: the solver's ``status`` (the fallback flies, and says it)."""

    status: str
    ok = False


_TWO_PI = 2.0 * np.pi
_INV_TWO_PI = 1.0 / _TWO_PI


class StoredPlan:
    """The last plan the RHC made: where the next ticks' nominals come from, and what the held
    ticks (``update_s``) and the fallback fly.

    Parameters
    ----------
    N : int
        Its intervals.
    h : float
        Its step, s.
    shift_fn : callable, optional
        ``shift_fn(Z, lo, w)``: the states interpolated at the shifted nodes, row ``k`` ``(1 -
        w_k) Z[lo_k] + w_k Z[lo_k + 1]`` (:func:`rhcflight.autopilot.kernels.shift_states`, the
        compiled one); default: the same as one matrix product (numpy's, the reference).
    """

    def __init__(self, N: int, h: float, shift_fn=None):
        self.N, self.h = N, h
        self._shift_fn = shift_fn
        self.t0: float | None = None  # time of node 0
        self.Z: np.ndarray | None = None  # (N + 1, 6) absolute polar states
        self.U: np.ndarray | None = None  # (N, 2) absolute forces
        self.slack = 0.0
        self._offset, self._map = None, None  # the last shift's offset and map

    @property
    def empty(self) -> bool:
        return self.Z is None

    def store(self, t: float, plan: Plan) -> None:
        self.t0, self.Z, self.U, self.slack = t, plan.Z, plan.U, plan.slack

    def interval(self, t: float) -> int | None:
        """The index of the interval ``t`` lies in, or None (past the plan's end, or no plan)."""
        if self.Z is None:
            return None
        k = int(np.floor((t - self.t0) / self.h + 1e-9))
        return k if 0 <= k < self.N else None

    def shifted(self, t: float):
        """The plan at the nodes of a plan starting at ``t``: states interpolated linearly
        (extrapolated past its end), each node's force the one of the old interval it starts in."""
        idx, interp = self._shift_map((t - self.t0) / self.h)
        # np.dot and take: the same numbers as M @ Z and U[idx], ~4 us where those took ~10; the
        # compiled interpolation: 5.8 -> 4.0 us hot (timeit), the RHC's prepare 3.4 us less in
        # flight, equal to rounding (the BLAS sums and rounds its own way)
        Z = np.dot(interp, self.Z) if self._shift_fn is None else self._shift_fn(self.Z, *interp)
        return Z, self.U.take(idx, axis=0)

    def nominal(self, t: float, Z: np.ndarray):
        """The plan shifted to ``t``'s nodes, its angles on the measured state's branch, node 0 ``Z``."""
        Zbar, Ubar = self.shifted(t)
        # keep the plan's angles on the measured branch (a whole turn apart, or none: usually none)
        for j in (1, 2):
            m = round((Z[j] - Zbar[0, j]) * _INV_TWO_PI)
            if m:
                Zbar[:, j] += _TWO_PI * m
        Zbar[0] = Z
        return Zbar, Ubar

    def _shift_map(self, offset: float):
        """The old-plan interval each new interval starts in, ``offset`` old steps on, and the
        interpolation: as a matrix (``Zbar = M @ plan``: one product, where indexing and blending the
        plan took ~10-18 us a tick), or for ``shift_fn`` as each node's interval (floats) and
        weight. The same offset every tick once flying (a tick after the last plan),
        so it is kept. (The offset comes from float times: ticks apart by the same tick differ by
        ~1e-15 in it, which moves the weights by as little; 1e-12 tells the same shift from
        another.)"""
        if self._offset is None or abs(offset - self._offset) > 1e-12:
            n = self.N + 1
            s = offset + np.arange(n)  # new nodes in old-plan step units
            idx = np.clip(np.floor(s + 1e-9).astype(int), 0, self.N - 1)
            w = s - idx  # > 1 on the tail: extrapolate the last segment
            if self._shift_fn is None:
                interp = np.zeros((n, n))
                interp[np.arange(n), idx] = 1.0 - w
                interp[np.arange(n), idx + 1] += w
            else:
                interp = (idx.astype(float), w)
            self._offset, self._map = offset, (idx[:self.N].copy(), interp)
        return self._map
