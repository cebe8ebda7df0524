"""Build the compiled loops ahead of time: ``python -m rhcflight.autopilot.kernel_build`` (``make`` runs it).

numba's ahead-of-time compiler (``numba.pycc``) turns :mod:`rhcflight.autopilot.kernel_loops`
(with the structured QP solver's :mod:`rhcflight.autopilot.riccati_loops`) into an extension module with the entry points' fixed types (its ``SIGNATURES``), for a generic
x86-64 CPU (the module is portable; the JIT would tune to this one: the same speed measured,
``docs/results.md``). :mod:`rhcflight.autopilot.kernels` loads it by the source's hash, so a
process's start-up imports no numba. Up to date: nothing to do (no numba imported, ~0.1 s).
A failed build (no C compiler, or ``numba.pycc`` gone: it is deprecated upstream) says why and
exits 0: the kernels then run on numba's JIT, as correct and ~0.5 s slower to start.
"""

from __future__ import annotations

import sys

from rhcflight.common.compiled import build_main

from .kernels import BACKEND, LOOPS_SOURCES, STEM

__all__ = ["main"]


def main(argv=None) -> int:
    return build_main(argv, prog="rhcflight.autopilot.kernel_build", doc=__doc__, sources=LOOPS_SOURCES, stem=STEM,
                      backend=BACKEND, loops_module="rhcflight.autopilot.kernel_loops")


if __name__ == "__main__":
    sys.exit(main())
