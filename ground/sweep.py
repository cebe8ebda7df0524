"""``rhc-sim --sweep N --seed S [--mismatch]``: fly N random initial states inside the floor, over all cores.

Initial states: ``r`` uniform in [1.2, 2.6] m, ``beta`` and heading uniform in [-pi, pi),
velocities zero (numpy's seeded generator: the same seed flies the same states). With
``--mismatch`` each flight also draws its own plant (:func:`sweep_plants`): mass x[0.8, 1.2],
inertia x[0.7, 1.3], each fan's gain in [0.9, 1.1], and a constant floor-frame force of magnitude
uniform in [0, 0.3] N in a uniform direction. A flight *passes* when it keeps every constraint
(``radius_violation_m <= 1e-3``, ``force_violation_n <= 1e-6``) and converges within the run: to
its target (``target_converged_s`` not null where the controller flew an estimate against a
target the estimator moved; else ``converged_s``). Under mismatch the commanded circle's heading
is the nominal vehicle's, not the one the true vehicle needs on it, so the true state can settle
a constant angle off it (mass x1.2: |e| 0.089 at 30 s): ``converged_true`` counts the flights that
also converge against the commanded circle itself.

With ``--faults`` (issue 27) each flight also draws a fan fault (:func:`sweep_faults`): one fan,
either side, its gain stepping to a value uniform in [0.5, 1.0] at a time uniform in
[5, 25] s. Such a flight passes when it keeps every constraint and ends within
:data:`FAULT_END_TOL` of what it tracks (the issue's rule: a weakened fan may leave no circle
to converge on by the end, only one to fly near).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from rhcflight.common.fences import check_circle_against_fences, clearances
from rhcflight.common.reference import (DEFAULT_TRIM_MARGIN, InfeasibleReference, ReferenceCircle, check_reference,
                                        reference_circle)
from rhcflight.common.scenario import PlantSettings, Scenario, ScenarioSpec
from rhcflight.common.vehicle import MVWT

from .cluster import map_unordered

__all__ = ["sweep_states", "sweep_plants", "sweep_faults", "wide_flights", "sweep_specs", "xi_limit", "run_sweep", "DRAWS", "sweep_report_text", "RADIUS_TOL", "FORCE_TOL"]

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


#: The wide draw's circles: radius within the floor by this much, |xi| from this up to the trim margin.
WIDE_RHO_MARGIN_M, WIDE_XI_MIN = 0.4, 0.2
#: The wide draw's starts: at least this far from each wall, the speed up to this, the spin up to this.
WIDE_WALL_M, WIDE_SPEED, WIDE_SPIN = 0.1, 0.5, 1.0


def xi_limit(rho: float, params, margin: float = DEFAULT_TRIM_MARGIN) -> float:
    """The largest ``|xi|`` (rad/s) of a circle of radius ``rho`` whose trim keeps ``margin``
    (bisection on :func:`~rhcflight.common.reference.check_reference`; the trim grows with ``|xi|``)."""
    lo, hi = 1e-3, 10.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        try:
            check_reference(reference_circle(rho, mid, 0.0, params), margin)
            lo = mid
        except InfeasibleReference:
            hi = mid
    return lo


def _coasts_on_the_floor(r: float, rdot: float, tangential: float, p) -> bool:
    """The straight coast (fans off) from radius ``r`` with radial and tangential speeds (m/s)
    stays within the floor: radii along ``r e_r + s (rdot e_r + tangential e_t) / |v|`` for
    ``s`` up to ``|v| m / eta`` (friction alone stops it there)."""
    s = np.linspace(0.0, p.m / p.eta, 41)[:, None]  # in units of |v|: the coast's length over |v|
    x, y = r + s * rdot, s * tangential
    radii = np.hypot(x, y)
    return bool(radii.min() >= p.r_min and radii.max() <= p.r_max)


def wide_flights(n: int, seed: int, params=MVWT) -> list[tuple[ReferenceCircle, tuple]]:
    """``n`` random ``(circle, z0)`` of the wide draw, reproducible from ``seed``: the circle's
    ``rho`` uniform in the floor less :data:`WIDE_RHO_MARGIN_M`, ``|xi|`` uniform from
    :data:`WIDE_XI_MIN` to the trim margin's limit with either sign, its phase uniform; the start
    anywhere on the floor (:data:`WIDE_WALL_M` from each wall), any heading, a velocity of up to
    :data:`WIDE_SPEED` m/s in any direction and a spin of up to :data:`WIDE_SPIN` rad/s, drawn again
    unless the vehicle coasting with its fans off (friction alone: a straight line of length
    ``|v| m / eta``) stays on the floor, so that every start has a flight that keeps the floor (a
    start at the wall moving into it has none: the optimum is infeasible and no controller can
    be scored against it)."""
    rng = np.random.default_rng([seed, 2])
    p = params
    out = []
    while len(out) < n:
        rho = rng.uniform(p.r_min + WIDE_RHO_MARGIN_M, p.r_max - WIDE_RHO_MARGIN_M)
        xi = rng.choice([-1.0, 1.0]) * rng.uniform(WIDE_XI_MIN, xi_limit(rho, p))
        circle = reference_circle(float(rho), float(xi), float(rng.uniform(-math.pi, math.pi)), p)
        r = float(rng.uniform(p.r_min + WIDE_WALL_M, p.r_max - WIDE_WALL_M))
        beta, theta = (float(v) for v in rng.uniform(-math.pi, math.pi, 2))
        speed, direction = float(rng.uniform(0.0, WIDE_SPEED)), float(rng.uniform(-math.pi, math.pi))
        rdot, tangential = speed * math.cos(direction), speed * math.sin(direction)
        if not _coasts_on_the_floor(r, rdot, tangential, p):
            continue  # drawn again (the stream stays seeded: the same seed, the same flights)
        out.append((circle, (r, beta, theta, rdot, tangential / r, float(rng.uniform(-WIDE_SPIN, WIDE_SPIN)))))
    return out


#: ``--faults``: a flight passes ending within this of what it tracks (|e|, the summary's norm).
FAULT_END_TOL = 0.05


def sweep_faults(n: int, seed: int, plants: list[PlantSettings]) -> list[PlantSettings]:
    """``plants`` each with a fan fault (module docstring), reproducible from ``seed`` (a stream
    of its own: the starts and the mismatched plants are those of the sweep without ``--faults``)."""
    rng = np.random.default_rng([seed, 3])
    out = []
    for p in plants:
        t, side, gain = float(rng.uniform(5.0, 25.0)), int(rng.integers(2)), float(rng.uniform(0.5, 1.0))
        gains = [p.fan_gain[0], p.fan_gain[1]]
        gains[side] = gain
        out.append(dataclasses.replace(p, fan_fault=(round(t, 2), *gains)))
    return out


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


def _converged_s(s: dict) -> float | None:
    """When the flight converged to what it tracked (module docstring)."""
    return s["target_converged_s"] if "target_converged_s" in s else s["converged_s"]


def _end_error(s: dict) -> float:
    """The final |e| of what the flight tracked (its target, where the estimator moved it)."""
    return s["target_final_error"] if "target_final_error" in s else s["final_error"]


def _why(s: dict, faults: bool = False) -> str:
    reasons = []
    if s["radius_violation_m"] > RADIUS_TOL:
        reasons.append(f"left the floor by {s['radius_violation_m']:.3f} m (r in [{s['r_min']:.2f}, {s['r_max']:.2f}] m)")
    if s["force_violation_n"] > FORCE_TOL:
        reasons.append(f"force outside the fan limits by {s['force_violation_n']:.2g} N")
    if s["fence_violation_m"] > RADIUS_TOL:
        reasons.append(f"entered a keep-out by {s['fence_violation_m']:.3f} m")
    if faults and _end_error(s) >= FAULT_END_TOL:
        reasons.append(f"ended {_end_error(s):.3f} from what it tracked (over {FAULT_END_TOL:g})")
    elif not faults and _converged_s(s) is None:
        reasons.append(f"not converged in {s['duration_s']:g} s (final |e| = {s['final_error']:.3f})")
    if s["qp_failures"]:
        reasons.append(f"{s['qp_failures']} QP fallbacks")
    return "; ".join(reasons)


def _plant_text(p: PlantSettings) -> str:
    f = p.fan_fault
    fault = "" if f is None else f", fan gains ({f[1]:.3f}, {f[2]:.3f}) from {f[0]:g} s"
    return (f"mass x{p.mass_scale:.3f}, inertia x{p.inertia_scale:.3f}, fan gains ({p.fan_gain[0]:.3f}, "
            f"{p.fan_gain[1]:.3f}), force ({p.disturbance_force_n[0]:.3f}, {p.disturbance_force_n[1]:.3f}) N{fault}")


def _fly_all(jobs_in: list, workers: int, progress: bool, cluster: str | None = None,
             per_flight: Path | None = None) -> tuple[list, list]:
    """Every flight's ``(summaries, tick figures)``, in the jobs' order, over ``workers`` local
    processes or the Dask cluster ``cluster`` (ground/cluster.py); each flight, as it lands, one
    JSON line of ``per_flight`` (its index, start and summary)."""
    n = len(jobs_in)
    results: list = [None] * n
    ticks: list = [None] * n
    out = None if per_flight is None else open(per_flight, "w")
    try:
        for i, summary, t in map_unordered(_fly_one, jobs_in, workers=workers, cluster=cluster, progress=progress):
            results[i], ticks[i] = summary, t
            if out is not None:
                z0 = [float(v) for v in jobs_in[i][1].scenario.z0]
                out.write(json.dumps({"index": i, "z0": z0, "summary": summary}) + "\n")
                out.flush()  # a reader follows the sweep (and a lost one keeps what landed)
    finally:
        if out is not None:
            out.close()
    return results, ticks


DRAWS = ("starts", "wide")


def sweep_fences(flights: list, max_fences: int, seed: int, params=MVWT) -> list[tuple]:
    """1 to ``max_fences`` random keep-outs per flight ``(circle, z0)`` that leave it feasible.

    Each disc: a centre uniform on the floor (radius uniform in ``[r_min, r_max]``, any angle), a
    radius uniform in [0.1, 0.4] m, kept when the circle clears it by the feasibility rule
    (:func:`rhcflight.common.fences.check_circle_against_fences`) and the start by 0.1 m (a start
    touching a keep-out would fail the flight before its first plan); drawn again otherwise (at
    most 1000 draws a flight). A stream of its own (``[seed, 3]``): the starts and plants are those
    of the sweep without fences.
    """
    rng = np.random.default_rng([seed, 3])
    out = []
    for circle, z0 in flights:
        want, discs = int(rng.integers(1, max_fences + 1)), []
        x0, y0 = z0[0] * math.cos(z0[1]), z0[0] * math.sin(z0[1])
        for _ in range(1000):
            if len(discs) == want:
                break
            rc, a, rad = rng.uniform(params.r_min, params.r_max), rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 0.4)
            disc = (float(rc * math.cos(a)), float(rc * math.sin(a)), float(rad))
            try:
                check_circle_against_fences(circle.rho, (disc,), None)
            except ValueError:
                continue
            if clearances(x0, y0, (disc,))[0] >= 0.1:
                discs.append(disc)
        out.append(tuple(discs))
    return out


def sweep_specs(spec: ScenarioSpec, n: int, seed: int, draw: str = "starts", mismatch: bool = False,
                fences: int = 0, faults: bool = False) -> list:
    """The sweep's ``n`` flights of ``spec``: ``draw="starts"`` its circle from :func:`sweep_states`,
    ``"wide"`` a circle and start each from :func:`wide_flights`; with ``mismatch``, each its own
    plant (:func:`sweep_plants`); with ``fences``, 1 to ``fences`` keep-outs each (:func:`sweep_fences`)."""
    if draw not in DRAWS:
        raise ValueError(f"draw={draw!r} must be one of {DRAWS}")
    sc = spec.scenario
    if draw == "wide":
        flights = wide_flights(n, seed, sc.params)
    else:
        flights = [(sc.circle, tuple(float(v) for v in z)) for z in sweep_states(n, seed)]
    plants = sweep_plants(n, seed, spec.plant) if mismatch else [spec.plant] * n
    if faults:
        plants = sweep_faults(n, seed, plants)
    st = spec.settings
    settings = ([dataclasses.replace(st, keepouts=st.keepouts + f) for f in sweep_fences(flights, fences, seed, sc.params)]
                if fences else [st] * n)
    return [dataclasses.replace(spec, scenario=Scenario(f"{sc.name}-sweep{i}", c, z0, sc.duration_s), plant=plants[i],
                                settings=settings[i])
            for i, (c, z0) in enumerate(flights)]


def circle_text(c: ReferenceCircle) -> str:
    return f"rho {c.rho:.3f} m, xi {c.xi:+.3f} rad/s, beta0 {c.beta0:+.3f}"


def run_sweep(spec: ScenarioSpec, n: int, seed: int, *, jobs: int | None = None, progress: bool = True,
              mismatch: bool = False, draw: str = "starts", fences: int = 0, faults: bool = False,
              cluster: str | None = None, per_flight: Path | None = None) -> dict:
    """Fly ``n`` random flights of ``spec`` (:func:`sweep_specs`); return the report (a JSON-able
    dict). ``cluster``: a Dask scheduler's address or ``"local"`` (ground/cluster.py);
    ``per_flight``: a JSON-lines file of every flight's summary, written as they land."""
    specs = sweep_specs(spec, n, seed, draw, mismatch, fences, faults)
    Z0 = [s.scenario.z0 for s in specs]
    plants = [s.plant for s in specs]
    sc = spec.scenario
    jobs_in = list(enumerate(specs))
    results, ticks = _fly_all(jobs_in, jobs or os.cpu_count() or 1, progress, cluster, per_flight)
    kept = [s["radius_violation_m"] <= RADIUS_TOL and s["force_violation_n"] <= FORCE_TOL
            and s["fence_violation_m"] <= RADIUS_TOL for s in results]
    conv = ([_end_error(s) < FAULT_END_TOL for s in results] if faults
            else [_converged_s(s) is not None for s in results])
    passed = [k and c for k, c in zip(kept, conv)]
    failures = [
        {"index": i, "z0": [round(float(v), 4) for v in Z0[i]], "why": _why(s, faults),
         **({"circle": circle_text(specs[i].scenario.circle)} if draw == "wide" else {}),
         **({"plant": _plant_text(plants[i])} if mismatch or faults else {}),
         **({"keepouts": [[round(v, 3) for v in k] for k in specs[i].settings.keepouts]} if fences else {}),
         "radius_violation_m": s["radius_violation_m"], "final_error": s["final_error"],
         "converged_s": s["converged_s"]}
        for i, s in enumerate(results) if not passed[i]
    ]
    failures.sort(key=lambda f: (-f["radius_violation_m"], -f["final_error"]))
    conv_t = [_converged_s(s) for s in results if _converged_s(s) is not None]
    slowest = int(np.argmax([t.max for t in ticks]))
    cpu_slowest = int(np.argmax([t.cpu_max for t in ticks]))
    return {
        "flights": n,
        "seed": seed,
        "controller": spec.settings.controller,
        "model": spec.settings.model,
        "estimator": spec.settings.estimator,
        "mismatch": mismatch,
        "draw": draw,
        "fences": fences,
        "faults": faults,
        "duration_s": sc.duration_s,
        "kept_constraints": sum(kept) / n,
        "converged": sum(conv) / n,
        "converged_true": sum(s["converged_s"] is not None for s in results) / n,
        "passed": sum(passed) / n,
        "converged_s_p50": float(np.median(conv_t)) if conv_t else None,
        "converged_s_max": float(np.max(conv_t)) if conv_t else None,
        "worst_radius_violation_m": max(s["radius_violation_m"] for s in results),
        "worst_fence_violation_m": max(s["fence_violation_m"] for s in results),
        "qp_failures": sum(s["qp_failures"] for s in results),
        # wall-clock figures (machine-dependent, unlike everything else here)
        "compute_ms": {"p50_median": float(np.median([s["compute_ms"]["p50"] for s in results])),
                       "p99_max": float(max(s["compute_ms"]["p99"] for s in results)),
                       "max": ticks[slowest].max, "max_flight": slowest, "max_tick_cpu": ticks[slowest].max_cpu,
                       "cpu_max": ticks[cpu_slowest].cpu_max, "cpu_max_flight": cpu_slowest,
                       "cpu_max_by_flight": [t.cpu_max for t in ticks],  # where bench/solvers.hard_tick_max looks
                       "cpu_over_3ms": sum(t.cpu_over for t in ticks), "over_3ms": sum(t.over for t in ticks),
                       "cold_max": max(t.cold for t in ticks)},
        "failures": failures,
    }


def sweep_report_text(r: dict) -> str:
    lines = [
        f"sweep: {r['flights']} flights (seed {r['seed']}, {r['controller']}/{r['model']}, estimator "
        f"{r['estimator']}{', mismatched plants' if r['mismatch'] else ''}{', fan faults' if r.get('faults') else ''}"
        + (f", 1-{r['fences']} keep-outs each" if r.get("fences") else "")
        + f", {r['duration_s']:g} s each)",
        f"  kept every constraint: {100 * r['kept_constraints']:.1f}%",
        f"  converged:             {100 * r['converged']:.1f}% (against the commanded circle itself: "
        f"{100 * r['converged_true']:.1f}%)",
        f"  both:                  {100 * r['passed']:.1f}%",
        (f"  converged_s p50 / max: {r['converged_s_p50']:.2f} / {r['converged_s_max']:.2f}"
         if r["converged_s_p50"] is not None else "  converged_s p50 / max: none converged"),
        f"  worst radius violation: {r['worst_radius_violation_m']:.4f} m; worst keep-out violation: "
        f"{r.get('worst_fence_violation_m', 0.0):.4f} m; QP fallbacks: {r['qp_failures']}",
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
            lines.append(f"    #{f['index']} z0={f['z0']}" + (f" [{f['circle']}]" if "circle" in f else "")
                         + (f" [{f['plant']}]" if "plant" in f else "")
                         + (f" [keep-outs {f['keepouts']}]" if "keepouts" in f else "")
                         + f": {f['why']}")
    return "\n".join(lines)
