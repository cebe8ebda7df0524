"""Defaults several processes share (pure): one place for each number.

- :data:`DEFAULT_HOME`: the floor's origin in WGS-84, the MVWT lab at Caltech (Pasadena, CA):
  latitude and longitude in degrees, altitude in m above MSL (``--home``; the contract's
  HOME_POSITION, GPS_GLOBAL_ORIGIN and GLOBAL_POSITION_INT);
- :data:`DEFAULT_SPIN_S`: ``--spin``'s window, s: on, as it pays on idle cores and, adaptive
  (``transport.SpinPolicy``), costs nothing on busy ones (measured: docs/results.md, "The
  defaults, measured").
"""

from __future__ import annotations

__all__ = ["DEFAULT_HOME", "DEFAULT_SPIN_S"]

DEFAULT_HOME = (34.13765, -118.12530, 237.0)
DEFAULT_SPIN_S = 0.005
