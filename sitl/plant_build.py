"""Build the plant's compiled loop ahead of time: ``python -m rhcflight.sitl.plant_build`` (``make kernels`` runs it).

numba's ahead-of-time compiler turns :mod:`rhcflight.sitl.plant_loops` into an extension module
named by the source's hash (:mod:`rhcflight.common.compiled`), which
:mod:`rhcflight.sitl.plant_kernels` loads without importing numba. Up to date: nothing to do. A
failed build says why and exits 0: the loop then runs on numba's JIT.
"""

from __future__ import annotations

import sys

from rhcflight.common.compiled import build_main

from .plant_kernels import BACKEND, LOOPS_SOURCES, STEM

__all__ = ["main"]


def main(argv=None) -> int:
    return build_main(argv, prog="rhcflight.sitl.plant_build", doc=__doc__, sources=LOOPS_SOURCES, stem=STEM,
                      backend=BACKEND, loops_module="rhcflight.sitl.plant_loops")


if __name__ == "__main__":
    sys.exit(main())
