"""The plant's integration compiled (:mod:`rhcflight.sitl.plant_loops`), as :class:`~rhcflight.sitl.plant.Plant` calls it.

The Python loop of :meth:`~rhcflight.sitl.plant.Plant.advance` (the reference, tested equal bit
for bit) took ~50 us of a 20-step tick, the SITL's largest part of a lockstep tick; compiled
~2.5 us (timeit). Loaded from the ahead-of-time build for the source's hash when there is one
(``make kernels`` runs :mod:`rhcflight.sitl.plant_build`), else numba's JIT
(:mod:`rhcflight.common.compiled`); :data:`BACKEND` says which.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rhcflight.common import compiled

__all__ = ["advance", "BACKEND", "LOOPS_SOURCES", "STEM"]

LOOPS_SOURCES = (Path(__file__).with_name("plant_loops.py"),)
STEM = "plant_loops"

# the loaded module: the ahead-of-time build, or plant_loops under the JIT (numba imported only then)
loops, BACKEND = compiled.load(LOOPS_SOURCES, STEM, "rhcflight.sitl.plant_loops")


def advance(X, n: int, h: float, fsum: float, tq: float, ax: float, ay: float, m: float, neta: float, npsi: float,
            J: float) -> np.ndarray:
    """``n`` RK4 steps from the Cartesian state ``X`` (floats as :meth:`Plant.advance` computes
    them): the state after each step, shape ``(n, 6)``."""
    out = np.empty((n, 6))
    loops._advance(np.ascontiguousarray(X, dtype=float), n, h, fsum, tq, ax, ay, m, neta, npsi, J, out)
    return out
