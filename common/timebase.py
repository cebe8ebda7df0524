"""Simulated time on the wire (pure): the one rule that turns seconds into ``time_usec``."""

from __future__ import annotations

__all__ = ["usec"]


def usec(t_s: float) -> int:
    """Simulated time in s -> MAVLink ``time_usec`` (integer microseconds, exact on the tick grid)."""
    return int(round(t_s * 1e6))
