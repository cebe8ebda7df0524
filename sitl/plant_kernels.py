"""The plant's integration compiled (:mod:`rhcflight.sitl.plant_loops`), as :class:`~rhcflight.sitl.plant.Plant` calls it.

The loop run by Python (:func:`advance_in_python`: the same numbers bit for bit,
``tests/test_simulator.py``, and RK4 of :func:`~rhcflight.common.vehicle.cartesian_dynamics`
there too) took ~50 us of a 20-step tick, the SITL's largest part of a lockstep tick; compiled
~2.5 us (timeit). Loaded from the ahead-of-time build for the source's hash when there is one
(``make kernels`` runs :mod:`rhcflight.sitl.plant_build`), else numba's JIT
(:mod:`rhcflight.common.compiled`); :data:`BACKEND` says which.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rhcflight.common import compiled

__all__ = ["advance", "advance_in_python", "BACKEND", "LOOPS_SOURCES", "STEM"]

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


def advance_in_python(X, n: int, h: float, fsum: float, tq: float, ax: float, ay: float, m: float, neta: float,
                      npsi: float, J: float) -> np.ndarray:
    """:func:`advance` with the loop's source run by Python (numba's ``py_func``): the reference."""
    from .plant_loops import _advance  # numba: imported for the reference only

    out = np.empty((n, 6))
    _advance.py_func(np.ascontiguousarray(X, dtype=float).tolist(), n, h, fsum, tq, ax, ay, m, neta, npsi, J, out)
    return out
