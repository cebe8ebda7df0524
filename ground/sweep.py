"""``rhc-sim --sweep N --seed S [--mismatch]``: fly N random initial states inside the floor, over all cores.

Initial states: ``r`` uniform in [1.2, 2.6] m, ``beta`` and heading uniform in [-pi, pi),
velocities zero (numpy's seeded generator: the same seed flies the same states). With
``--mismatch`` each flight also draws its own plant (:func:`sweep_plants`): mass x[0.8, 1.2],
inertia x[0.7, 1.3], each fan's gain in [0.9, 1.1], and a constant floor-frame force of magnitude
uniform in [0, 0.3] N in a uniform direction. A flight *passes* when it keeps every constraint
(``radius_violation_m <= 1e-3``, ``force_violation_n <= 1e-6``) and converges (``converged_s`` not
null) within the run.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import os
from typing import NamedTuple

import numpy as np

from rhcflight.common.options import limit_blas_threads
from rhcflight.common.scenario import PlantSettings, Scenario, ScenarioSpec

__all__ = ["sweep_states", "sweep_plants", "run_sweep", "sweep_report_text", "RADIUS_TOL", "FORCE_TOL"]

#: Constraint tolerances a flight must meet to count as "kept every constraint".
RADIUS_TOL = 1e-3
FORCE_TOL = 1e-6
R_RANGE = (1.2, 2.6)
#: A warm tick slower than this (CPU time, ms) is counted: issue 15's bound on the sweep's ticks.
SLOW_TICK_MS = 3.0


def sweep_states(n: int, seed: int) -> np.ndarray:
    """``n`` initial polar states, reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    Z = np.zeros((n, 6))
    Z[:, 0] = rng.uniform(*R_RANGE, n)
    Z[:, 1] = rng.uniform(-math.pi, math.pi, n)
    Z[:, 2] = rng.uniform(-math.pi, math.pi, n)
    return Z


def sweep_plants(n: int, seed: int, base: PlantSettings = PlantSettings()) -> list[PlantSettings]:
    """``n`` mismatched plants (module docstring), reproducible from ``seed`` (a stream of its own,
    so the initial states are those of the sweep without ``--mismatch``)."""
    rng = np.random.default_rng([seed, 1])
    out = []
    for _ in range(n):
        mass, inertia = rng.uniform(0.8, 1.2), rng.uniform(0.7, 1.3)
        gains = rng.uniform(0.9, 1.1, 2)
        f, a = rng.uniform(0.0, 0.3), rng.uniform(-math.pi, math.pi)
        out.append(dataclasses.replace(base, mass_scale=float(mass), inertia_scale=float(inertia),
                                       fan_gain=(float(gains[0]), float(gains[1])),
                                       disturbance_force_n=(float(f * math.cos(a)), float(f * math.sin(a)))))
    return out


class _Ticks(NamedTuple):
    """One flight's controller time per tick, ms: the first (cold-start) tick apart from the
    others (warm), in wall-clock and CPU time (the workers share the cores with each other and the OS)."""

    cold: float
    max: float  # the slowest warm tick by the wall clock
    max_cpu: float  # that tick's CPU time: far below it, the tick waited for the core
    cpu_max: float  # the slowest warm tick in CPU time
    over: int  # warm ticks over SLOW_TICK_MS, wall clock
    cpu_over: int  # ... in CPU time


def _fly_one(job):
    """Worker: one flight (module-level so that it pickles)."""
    from .harness import run_spec

    index, spec = job
    summary, log, _ = run_spec(spec)
    c, cpu = np.asarray(log.compute_s) * 1e3, np.asarray(log.compute_cpu_s) * 1e3
    w, wcpu = c[1:], cpu[1:]
    if not len(w):
        return index, summary, _Ticks(float(c[0]), 0.0, 0.0, 0.0, 0, 0)
    k = int(np.argmax(w))
    return index, summary, _Ticks(float(c[0]), float(w[k]), float(wcpu[k]), float(wcpu.max()),
                                  int(np.count_nonzero(w > SLOW_TICK_MS)), int(np.count_nonzero(wcpu > SLOW_TICK_MS)))


def _why(s: dict) -> str:
    reasons = []
    if s["radius_violation_m"] > RADIUS_TOL:
        reasons.append(f"left the floor by {s['radius_violation_m']:.3f} m (r in [{s['r_min']:.2f}, {s['r_max']:.2f}] m)")
    if s["force_violation_n"] > FORCE_TOL:
        reasons.append(f"force outside the fan limits by {s['force_violation_n']:.2g} N")
    if s["converged_s"] is None:
        reasons.append(f"not converged in {s['duration_s']:g} s (final |e| = {s['final_error']:.3f})")
    if s["qp_failures"]:
        reasons.append(f"{s['qp_failures']} QP fallbacks")
    return "; ".join(reasons)


def _plant_text(p: PlantSettings) -> str:
    return (f"mass x{p.mass_scale:.3f}, inertia x{p.inertia_scale:.3f}, fan gains ({p.fan_gain[0]:.3f}, "
            f"{p.fan_gain[1]:.3f}), force ({p.disturbance_force_n[0]:.3f}, {p.disturbance_force_n[1]:.3f}) N")


def _fly_all(jobs_in: list, workers: int, progress: bool) -> tuple[list, list]:
    """Every flight's ``(summaries, tick figures)``, in the jobs' order, over ``workers`` processes."""
    n = len(jobs_in)
    results: list = [None] * n
    ticks: list = [None] * n
    # spawn, not fork: a clean interpreter per worker (no inherited solver or thread state)
    with mp.get_context("spawn").Pool(workers, initializer=limit_blas_threads) as pool:
        it = pool.imap_unordered(_fly_one, jobs_in)
        if progress:
            from tqdm import tqdm

            it = tqdm(it, total=n, desc="sweep", unit="flight")
        for i, summary, t in it:
            results[i], ticks[i] = summary, t
    return results, ticks


def run_sweep(spec: ScenarioSpec, n: int, seed: int, *, jobs: int | None = None, progress: bool = True,
              mismatch: bool = False) -> dict:
    """Fly ``n`` random initial states of ``spec`` (with ``mismatch``, each with its own plant);
    return the report (a JSON-able dict)."""
    Z0 = sweep_states(n, seed)
    plants = sweep_plants(n, seed, spec.plant) if mismatch else [spec.plant] * n
    sc = spec.scenario
    jobs_in = [
        (i, dataclasses.replace(spec, scenario=Scenario(f"{sc.name}-sweep{i}", sc.circle, tuple(Z0[i]), sc.duration_s),
                                plant=plants[i]))
        for i in range(n)
    ]
    results, ticks = _fly_all(jobs_in, jobs or os.cpu_count() or 1, progress)
    kept = [s["radius_violation_m"] <= RADIUS_TOL and s["force_violation_n"] <= FORCE_TOL for s in results]
    conv = [s["converged_s"] is not None for s in results]
    passed = [k and c for k, c in zip(kept, conv)]
    failures = [
        {"index": i, "z0": [round(float(v), 4) for v in Z0[i]], "why": _why(s),
         **({"plant": _plant_text(plants[i])} if mismatch else {}),
         "radius_violation_m": s["radius_violation_m"], "final_error": s["final_error"],
         "converged_s": s["converged_s"]}
        for i, s in enumerate(results) if not passed[i]
    ]
    failures.sort(key=lambda f: (-f["radius_violation_m"], -f["final_error"]))
    conv_t = [s["converged_s"] for s in results if s["converged_s"] is not None]
    slowest = int(np.argmax([t.max for t in ticks]))
    cpu_slowest = int(np.argmax([t.cpu_max for t in ticks]))
    return {
        "flights": n,
        "seed": seed,
        "controller": spec.settings.controller,
        "model": spec.settings.model,
        "estimator": spec.settings.estimator,
        "mismatch": mismatch,
        "duration_s": sc.duration_s,
        "kept_constraints": sum(kept) / n,
        "converged": sum(conv) / n,
        "passed": sum(passed) / n,
        "converged_s_p50": float(np.median(conv_t)) if conv_t else None,
        "converged_s_max": float(np.max(conv_t)) if conv_t else None,
        "worst_radius_violation_m": max(s["radius_violation_m"] for s in results),
        "qp_failures": sum(s["qp_failures"] for s in results),
        # wall-clock figures (machine-dependent, unlike everything else here)
        "compute_ms": {"p50_median": float(np.median([s["compute_ms"]["p50"] for s in results])),
                       "p99_max": float(max(s["compute_ms"]["p99"] for s in results)),
                       "max": ticks[slowest].max, "max_flight": slowest, "max_tick_cpu": ticks[slowest].max_cpu,
                       "cpu_max": ticks[cpu_slowest].cpu_max, "cpu_max_flight": cpu_slowest,
                       "cpu_over_3ms": sum(t.cpu_over for t in ticks), "over_3ms": sum(t.over for t in ticks),
                       "cold_max": max(t.cold for t in ticks)},
        "failures": failures,
    }


def sweep_report_text(r: dict) -> str:
    lines = [
        f"sweep: {r['flights']} flights (seed {r['seed']}, {r['controller']}/{r['model']}, estimator "
        f"{r['estimator']}{', mismatched plants' if r['mismatch'] else ''}, {r['duration_s']:g} s each)",
        f"  kept every constraint: {100 * r['kept_constraints']:.1f}%",
        f"  converged:             {100 * r['converged']:.1f}%",
        f"  both:                  {100 * r['passed']:.1f}%",
        (f"  converged_s p50 / max: {r['converged_s_p50']:.2f} / {r['converged_s_max']:.2f}"
         if r["converged_s_p50"] is not None else "  converged_s p50 / max: none converged"),
        f"  worst radius violation: {r['worst_radius_violation_m']:.4f} m; QP fallbacks: {r['qp_failures']}",
        f"  controller time per tick, ms: p50 (median of flights) {r['compute_ms']['p50_median']:.3f}, p99 (worst "
        f"flight) {r['compute_ms']['p99_max']:.2f}, max {r['compute_ms']['max']:.2f} (#{r['compute_ms']['max_flight']}; "
        f"{r['compute_ms']['max_tick_cpu']:.2f} of it CPU time), "
        f"max in CPU time {r['compute_ms']['cpu_max']:.2f} (#{r['compute_ms']['cpu_max_flight']}), "
        f"warm ticks over {SLOW_TICK_MS:g} ms: {r['compute_ms']['over_3ms']} (wall clock), "
        f"{r['compute_ms']['cpu_over_3ms']} (CPU); "
        f"the cold first tick up to {r['compute_ms']['cold_max']:.2f}",
    ]
    if r["failures"]:
        lines.append("  the others:")
        for f in r["failures"][:20]:
            lines.append(f"    #{f['index']} z0={f['z0']}" + (f" [{f['plant']}]" if "plant" in f else "")
                         + f": {f['why']}")
    return "\n".join(lines)
