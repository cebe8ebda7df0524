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

import argparse
import os
import sys
import tempfile
import warnings

from .kernels import BACKEND, aot_path

__all__ = ["build", "main"]


def build() -> str:
    """Build the module at :func:`~rhcflight.autopilot.kernels.aot_path` (atomically: a
    concurrent build or a reader never sees half a file); returns its path."""
    target = aot_path()
    target.parent.mkdir(exist_ok=True)
    with warnings.catch_warnings():  # numba.pycc's deprecation notice: known (the module docstring)
        warnings.simplefilter("ignore")
        from numba.pycc import CC

        from . import kernel_loops

        name = target.name.split(".")[0]
        with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
            cc = CC(name)
            cc.output_dir = tmp
            cc.verbose = False
            for fn, signature in kernel_loops.SIGNATURES.items():
                cc.export(fn, signature)(getattr(kernel_loops, fn).py_func)
            cc.compile()
            built = [f for f in os.listdir(tmp) if f.startswith(name)]
            if len(built) != 1:
                raise RuntimeError(f"numba.pycc left {built} in {tmp}, expected one {name}.* module")
            os.replace(os.path.join(tmp, built[0]), target)
    # the builds of earlier sources: no process loads them any more
    for old in target.parent.glob("kernel_loops_aot_*"):
        if old != target:
            old.unlink(missing_ok=True)
    return str(target)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rhcflight.autopilot.kernel_build", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--force", action="store_true", help="build even if the module is up to date")
    args = ap.parse_args(argv)
    if BACKEND == "aot" and not args.force:
        print(f"kernel_build: up to date ({aot_path().name})")
        return 0
    try:
        path = build()
    except Exception as exc:  # any failure of the toolchain: the JIT still serves (module docstring)
        print(f"kernel_build: not built ({type(exc).__name__}: {exc}); the kernels run on numba's JIT "
              f"(start-up ~0.5 s longer)", file=sys.stderr)
        return 0
    print(f"kernel_build: built {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
