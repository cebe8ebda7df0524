"""``rhc-optimum --sweep N --seed S [--jobs J]``: the gap to the optimum over random flights.

Each flight of the sweep's draw (:func:`~rhcflight.ground.sweep.sweep_specs`, ``--draw wide`` by
default: a random circle each, ``xi`` of either sign, a start anywhere on the floor with any
heading and velocity) is flown three times on the same plant: by the RHC (the settings given),
by the LQR law, and open loop by the whole-window optimum (:func:`~rhcflight.ground.optimum.optimum_flight`,
every start of it). The report gives, per controller, the ratio of its flight cost to the
optimum's (both the summary's ``cost`` over the flight): median, p90 and max, the constraints
kept, and the worst five flights named with their circle and start; and how many of the
optimum's starts converged and how many reached its best.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from rhcflight.common.scenario import ScenarioSpec

from .cluster import map_unordered
from .sweep import FORCE_TOL, RADIUS_TOL, circle_text, sweep_specs

__all__ = ["run_optimum_sweep", "optimum_sweep_text", "plot_ratios"]


def _fly_three(job):
    """Worker: one flight by the RHC, the LQR law and the optimum (module-level: it pickles)."""
    from .harness import run_spec

    index, spec, n_starts, window_s, optimum_flight = job
    rhc, _, _ = run_spec(spec)
    lqr, _, _ = run_spec(dataclasses.replace(spec, settings=dataclasses.replace(spec.settings, controller="lqr")))
    try:
        opt, _ = optimum_flight(spec, window_s=window_s, n_starts=n_starts)
    except RuntimeError as exc:  # IPOPT failed from every start: reported, not a crash
        opt = {"error": str(exc)}
    return index, rhc, lqr, opt


def _stats(ratios: list[float]) -> dict:
    a = np.asarray([r for r in ratios if r is not None], dtype=float)
    if not a.size:
        return {"median": None, "p90": None, "max": None}
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "max": float(a.max())}


def _kept(s: dict) -> bool:
    return s["radius_violation_m"] <= RADIUS_TOL and s["force_violation_n"] <= FORCE_TOL


def run_optimum_sweep(spec: ScenarioSpec, n: int, seed: int, optimum_flight, *, jobs: int | None = None,
                      n_starts: int = 13, window_s: float | None = None, draw: str = "wide",
                      progress: bool = True, cluster: str | None = None) -> dict:
    """The report (module docstring) of ``n`` flights of ``spec`` drawn from ``seed``, the optimum
    of each by ``optimum_flight`` (:func:`rhcflight.ground.optimum.optimum_flight`, passed in:
    ``rhc-optimum`` calls this module)."""
    specs = sweep_specs(spec, n, seed, draw)
    work = [(i, s, n_starts, window_s, optimum_flight) for i, s in enumerate(specs)]
    out: list = [None] * n
    for i, rhc, lqr, opt in map_unordered(_fly_three, work, workers=jobs or os.cpu_count() or 1, cluster=cluster,
                                          progress=progress, desc="optimum-sweep"):
        out[i] = (rhc, lqr, opt)
    flights = []
    for i, (rhc, lqr, opt) in enumerate(out):
        ok = "cost" in opt
        flights.append({
            "index": i, "circle": circle_text(specs[i].scenario.circle),
            "z0": [round(float(v), 4) for v in specs[i].scenario.z0],
            "optimum": opt["cost"] if ok else None, "rhc": rhc["cost"], "lqr": lqr["cost"],
            "rhc_ratio": rhc["cost"] / opt["cost"] if ok else None,
            "lqr_ratio": lqr["cost"] / opt["cost"] if ok else None,
            "rhc_kept": _kept(rhc), "rhc_converged_s": rhc["converged_s"], "optimum_kept": ok and _kept(opt),
            "starts_converged": opt.get("starts_converged"), "starts_reached_best": opt.get("starts_reached_best"),
            "best_start": opt.get("best_start"), **({} if ok else {"optimum_error": opt["error"]}),
        })
    solved = [f for f in flights if f["optimum"] is not None]
    worst = sorted(solved, key=lambda f: -f["rhc_ratio"])[:5]
    return {
        "flights": n, "seed": seed, "draw": draw, "duration_s": spec.scenario.duration_s,
        "controller": spec.settings.controller, "model": spec.settings.model, "estimator": spec.settings.estimator,
        "starts": n_starts, "optimum_solved": len(solved),
        "rhc": {**_stats([f["rhc_ratio"] for f in solved]), "kept_constraints": sum(f["rhc_kept"] for f in flights) / n,
                "converged": sum(f["rhc_converged_s"] is not None for f in flights) / n},
        "lqr": _stats([f["lqr_ratio"] for f in solved]),
        "optimum_kept_constraints": sum(f["optimum_kept"] for f in solved) / max(1, len(solved)),
        "starts_converged_min": min((f["starts_converged"] for f in solved), default=None),
        "reached_best_once": sum(f["starts_reached_best"] == 1 for f in solved),
        "worst": worst,
        "per_flight": flights,
    }


def optimum_sweep_text(r: dict) -> str:
    def row(name, s):
        if s["median"] is None:
            return f"  {name}/optimum: no optimum solved"
        return f"  {name}/optimum: median {s['median']:.4f}, p90 {s['p90']:.4f}, max {s['max']:.4f}"

    lines = [
        f"optimum sweep: {r['flights']} flights (seed {r['seed']}, draw {r['draw']}, {r['controller']}/{r['model']}, "
        f"estimator {r['estimator']}, {r['duration_s']:g} s each, {r['starts']} NLP starts)",
        f"  optimum solved: {r['optimum_solved']}/{r['flights']} (kept every constraint: "
        f"{100 * r['optimum_kept_constraints']:.0f}%); fewest starts converged {r['starts_converged_min']}, "
        f"best reached by one start only: {r['reached_best_once']} flights",
        row("RHC", r["rhc"]),
        f"  RHC kept every constraint: {100 * r['rhc']['kept_constraints']:.1f}%, converged: "
        f"{100 * r['rhc']['converged']:.1f}%",
        row("LQR", r["lqr"]),
        "  the worst five (RHC/optimum):",
    ]
    for f in r["worst"]:
        lines.append(f"    #{f['index']} {f['rhc_ratio']:.4f} (RHC {f['rhc']:.2f}, optimum {f['optimum']:.2f}, "
                     f"LQR {f['lqr_ratio']:.3f}x) [{f['circle']}] z0={f['z0']}")
    for f in r["per_flight"]:
        if f["optimum"] is None:
            lines.append(f"    #{f['index']}: no optimum ({f['optimum_error']})")
    return "\n".join(lines)


def plot_ratios(r: dict, path) -> str:
    """The distribution of RHC/optimum and LQR/optimum (empirical CDFs) as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for key, label in (("rhc_ratio", "RHC"), ("lqr_ratio", "LQR")):
        a = np.sort([f[key] for f in r["per_flight"] if f[key] is not None])
        ax.step(a, np.arange(1, a.size + 1) / a.size, where="post", label=label)
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))  # 1.03, not 1.03e0
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    top = max(2.0, max((f[k] or 1.0) for f in r["per_flight"] for k in ("rhc_ratio", "lqr_ratio")))
    ax.set_xticks([t for t in (1.0, 1.03, 1.1, 1.3, 2.0, 3.0, 5.0, 10.0) if t <= 1.05 * top])
    ax.set_xlabel("flight cost / whole-window optimum")
    ax.set_ylabel("fraction of flights")
    ax.set_title(f"{r['flights']} random flights (seed {r['seed']}, draw {r['draw']})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)
