"""The tick of the two filters, A/B in one run: Example 2 with mass x1.2, 40 s, the default RHC
(N = 30) with ``--kf-fan-model fit`` (the additive filter) and ``joint`` (the fans' gains as its
states), three pairs alternated in one process, CPU time per tick (the first, cold tick left out).
Not a test: its numbers go to docs/results.md ("Damage in flight")."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from rhcflight.common import options
from rhcflight.ground import harness


def tick_ms(model: str) -> tuple[float, float]:
    """``(p50, p99)`` of the CPU time per tick, ms, of one flight with the filter ``model``."""
    ap = argparse.ArgumentParser(prog="rhc-sim")
    options.add_flight_options(ap)
    spec = options.resolve_spec(ap.parse_args(["--scenario", "example2", "--duration", "40", "--mass-scale", "1.2",
                                               "--kf-fan-model", model]))
    _, log, _ = harness.run_spec(spec)
    c = np.asarray(log.compute_cpu_s[1:]) * 1e3
    return float(np.percentile(c, 50)), float(np.percentile(c, 99))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pairs", type=int, default=3)
    args = ap.parse_args(argv)
    options.limit_blas_threads()
    for _ in range(args.pairs):
        for model in ("fit", "joint"):
            p50, p99 = tick_ms(model)
            print(f"{model}: p50 {p50:.3f} ms, p99 {p99:.3f} ms (CPU time per tick)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
