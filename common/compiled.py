"""Compiled loops, built ahead of time or run on numba's JIT: one mechanism for every package.

A package's per-step numerics are plain Python loops over floats with numba's ``njit`` in a
``*_loops.py`` source and the types its entry points take (its ``SIGNATURES``). numba's
ahead-of-time compiler (``numba.pycc``) turns them into an extension module named by the sources'
hash (:func:`aot_path`), so that an edited source is never served by an old build; a process loads
that module in under a millisecond and imports no numba (:func:`load`). Without the build (not
built yet, or ``numba.pycc``, deprecated upstream, gone) the same functions run on numba's JIT
with its on-disk cache. :func:`build` makes the module (``make kernels`` runs the packages' build
tools: ``autopilot.kernel_build``, ``sitl.plant_build``).

The autopilot's kernels (:mod:`rhcflight.autopilot.kernels`) and the SITL's plant
(:mod:`rhcflight.sitl.plant_kernels`) load theirs this way; neither package imports the other.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.machinery
import importlib.util
import os
import tempfile
import warnings
from pathlib import Path
from types import ModuleType

__all__ = ["aot_path", "load", "build"]


def aot_path(sources: tuple[Path, ...], stem: str) -> Path:
    """Where the ahead-of-time module of ``sources`` is (or would be): the first source's
    ``__pycache__/<stem>_aot_<hash>`` with this interpreter's extension suffix (the hash of every
    source, in order)."""
    digest = hashlib.sha256(b"".join(f.read_bytes() for f in sources)).hexdigest()[:16]
    return sources[0].with_name("__pycache__") / f"{stem}_aot_{digest}{importlib.machinery.EXTENSION_SUFFIXES[0]}"


def load(sources: tuple[Path, ...], stem: str, jit_module: str) -> tuple[ModuleType, str]:
    """``(module, backend)``: the built module when it is there and loads (``"aot"``), else the
    module ``jit_module`` (its loops on numba's JIT: ``"jit"``, numba imported only then)."""
    path = aot_path(sources, stem)
    if path.is_file():
        spec = importlib.util.spec_from_file_location(path.name.split(".")[0], path)
        try:
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            return module, "aot"
        except ImportError:  # built for another numpy or a broken file: the JIT serves instead
            pass
    return importlib.import_module(jit_module), "jit"


def build(sources: tuple[Path, ...], stem: str, loops: ModuleType) -> str:
    """Build the module at :func:`aot_path` from ``loops`` (its ``SIGNATURES``' functions, for a
    generic x86-64 CPU: the module is portable), atomically: a concurrent build or a reader never
    sees half a file. Older builds of the same ``stem`` are removed. Returns the path."""
    target = aot_path(sources, stem)
    target.parent.mkdir(exist_ok=True)
    with warnings.catch_warnings():  # numba.pycc's deprecation notice: known (the module docstring)
        warnings.simplefilter("ignore")
        from numba.pycc import CC

        name = target.name.split(".")[0]
        with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
            cc = CC(name)
            cc.output_dir = tmp
            cc.verbose = False
            for fn, signature in loops.SIGNATURES.items():
                cc.export(fn, signature)(getattr(loops, fn).py_func)
            cc.compile()
            built = [f for f in os.listdir(tmp) if f.startswith(name)]
            if len(built) != 1:
                raise RuntimeError(f"numba.pycc left {built} in {tmp}, expected one {name}.* module")
            os.replace(os.path.join(tmp, built[0]), target)
    for old in target.parent.glob(f"{stem}_aot_*"):  # the builds of earlier sources: no process loads them
        if old != target:
            old.unlink(missing_ok=True)
    return str(target)


def build_main(argv, *, prog: str, doc: str, sources: tuple[Path, ...], stem: str, backend: str,
               loops_module: str) -> int:
    """A package's build tool (``python -m <prog>``): build unless the loaded ``backend`` is the
    current build already (``--force``: build anyway). Never fails: a failed build (no C
    compiler, ``numba.pycc`` gone) says why and exits 0, the loops then running on the JIT."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog=f"python -m {prog}", description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--force", action="store_true", help="build even if the module is up to date")
    args = ap.parse_args(argv)
    label = prog.rsplit(".", 1)[-1]
    if backend == "aot" and not args.force:
        print(f"{label}: up to date ({aot_path(sources, stem).name})")
        return 0
    try:
        path = build(sources, stem, importlib.import_module(loops_module))
    except Exception as exc:  # any failure of the toolchain: the JIT still serves (module docstring)
        print(f"{label}: not built ({type(exc).__name__}: {exc}); the loops run on numba's JIT "
              f"(start-up ~0.5 s longer)", file=sys.stderr)
        return 0
    print(f"{label}: built {path}")
    return 0
