"""The QP solvers side by side (issue 31), for ``make bench`` (bench/run.py calls :func:`report`).

1. The same QPs: every QP of a default Example 2 flight (LTV, N = 30; 30 s at 50 Hz), captured
   as the controller staged it, then solved again by each solver from the flight's warm start:
   the structured solver (``RiccatiQp.solve``) against OSQP as today's path runs it (the model's
   values, the bounds and the warm start updated, then solved at its default tolerances).
   Interleaved: each QP by both in turn, the order alternating.
2. The tick: the bare RHC (``bench_ticks``, its phases) and the default controller with its
   filter as ``rhc-sim`` reports it (the summary's ``compute_ms``), structured against OSQP
   (``--qp-solver osqp``), A B A B in one run.
"""

from __future__ import annotations

import time

import numpy as np

from rhcflight.autopilot import kernels
from rhcflight.autopilot.qp_solvers import OsqpBackend
from rhcflight.autopilot.riccati_qp import RiccatiQp
from rhcflight.common.scenario import ControllerSettings, ScenarioSpec, example2
from rhcflight.common.settings import RhcTuning
from rhcflight.common.summary import QuantileSketch
from rhcflight.ground.harness import capture_qps, run_spec


def _stats_us(seconds) -> dict:
    q = QuantileSketch()
    q.add(seconds)
    return {k: 1e3 * v for k, v in q.stats_ms().items()}


def same_qps(n_pred: int = 30) -> dict:
    """Each captured QP solved by the structured solver and by OSQP (today's path): times, and
    the first moves' largest difference."""
    # flown on OSQP (its layout holds every bound; the structured solver reads them from there)
    st = ControllerSettings(horizon_s=0.1 * n_pred, dt_pred_s=0.1, estimator="none",
                            tuning=RhcTuning(qp_solver="osqp"))
    caps, ctl = capture_qps(st)  # (ground.harness: the QPs the solvers' tests take too)
    tn, lay, N = st.tuning, ctl.qp.layout, ctl.N
    rq = RiccatiQp(N, 0, ctl.Qd, ctl.Rd, caps[0]["P_T"], tn.slack_weight, tn.slack_quadratic, tn.ipm_tol,
                   tn.ipm_max_iter, kernels)
    q = np.zeros(lay.n)
    q[lay.nx + lay.nu:] = tn.slack_weight
    lay.l[:], lay.u[:] = caps[0]["l"], caps[0]["u"]
    osqp = OsqpBackend(lay, lay.P_values(ctl.Qd, ctl.Rd, caps[0]["P_T"], tn.slack_quadratic),
                       lay.A_values(caps[0]["Ad"], caps[0]["Bd"]), q, max_iter=tn.max_iter, eps_abs=tn.eps_abs,
                       eps_rel=tn.eps_rel, check_termination=tn.check_termination, scaling=tn.scaling)
    t_ric, t_osqp, gap, kinds = [], [], 0.0, {"riccati": 0, "ipm": 0, "failed": 0}
    for i, cp in enumerate(caps):
        rq.set_floor(cp["l"][lay.row_rlo], cp["u"][lay.row_rhi])
        rq.set_trim(cp["Ur"], cp["f_hi"])
        rq.set_tick(cp["u_fixed"], cp["Ur"])
        moves = {}
        for which in (("ric", "osqp") if i % 2 == 0 else ("osqp", "ric")):
            if which == "ric":
                X = cp["x0"][:lay.nx].reshape(N + 1, 6).copy()
                U = cp["x0"][lay.nx:lay.nx + lay.nu].reshape(N, 2).copy()
                t0 = time.perf_counter()
                out = rq.solve(cp["Ad"], cp["Bd"], cp["c"], cp["e0"], X, U)
                t_ric.append(time.perf_counter() - t0)
                kinds["failed" if out is None else ("ipm" if rq.iterations else "riccati")] += 1
                moves[which] = None if out is None else out[1][0]
            else:
                lay.l[:], lay.u[:] = cp["l"], cp["u"]
                t0 = time.perf_counter()
                osqp.update_model(lay.A_x(cp["Ad"], cp["Bd"]))
                osqp.update_bounds(cp["x0"])
                res = osqp.solve()
                t_osqp.append(time.perf_counter() - t0)
                moves[which] = res.x[lay.nx:lay.nx + 2].copy() if res.usable else None
        if moves["ric"] is not None and moves["osqp"] is not None:
            gap = max(gap, float(np.abs(moves["ric"] - moves["osqp"]).max()))
    return {"qps": len(caps), "riccati_us": _stats_us(t_ric), "osqp_us": _stats_us(t_osqp), "kinds": kinds,
            "first_move_gap_n": gap}


def ticks(bench_ticks) -> dict:
    """The bare RHC's tick (bench_ticks) and the default controller's (rhc-sim's summary), each
    structured, OSQP, structured, OSQP."""
    out = {"bare": {"riccati": [], "osqp": []}, "default": {"riccati": [], "osqp": []}}
    for solver in ("riccati", "osqp", "riccati", "osqp"):
        r = bench_ticks(30, "ltv", RhcTuning(qp_solver=solver))
        out["bare"][solver].append({"tick": r["tick"], "solve": r["solve"], "update": r["update"],
                                    "linearize": r["linearize"], "cost": r["cost"]})
        st = ControllerSettings(tuning=RhcTuning(qp_solver=solver))
        s, _, _ = run_spec(ScenarioSpec(example2(), st))
        out["default"][solver].append({"tick": s["compute_ms"], "cost": s["cost"]})
    return out


def report(bench_ticks) -> dict:
    """Print both tables; the figures for bench/run.py's JSON."""
    r = same_qps()
    k = r["kinds"]
    print(f"\nThe same QPs (Example 2's default flight, LTV, N = 30: {r['qps']} QPs, each by both in turn), us:")
    for name, key in (("structured (riccati)", "riccati_us"), ("OSQP, today's path", "osqp_us")):
        s = r[key]
        print(f"  {name:<21} p50 {s['p50']:7.1f}  p99 {s['p99']:7.1f}  max {s['max']:8.1f}")
    print(f"  structured / OSQP: p50 {r['riccati_us']['p50'] / r['osqp_us']['p50']:.2f}, p99 "
          f"{r['riccati_us']['p99'] / r['osqp_us']['p99']:.2f}; the structured solver's QPs: {k['riccati']} by "
          f"the active set, {k['ipm']} by the interior point, {k['failed']} not solved; largest first-move "
          f"gap {r['first_move_gap_n']:.1e} N (OSQP at eps 1e-4)")
    t = ticks(bench_ticks)
    print("\nThe tick, structured against OSQP (riccati, osqp, riccati, osqp; Example 2, LTV, N = 30), ms:")
    for which, label in (("bare", "bare RHC (make bench's)"), ("default", "default, with the filter (rhc-sim's)")):
        rows = t[which]
        for solver in ("riccati", "osqp"):
            ticks_ = rows[solver]
            print(f"  {label:<36} {solver:<8} p50 " + ", ".join(f"{x['tick']['p50']:.3f}" for x in ticks_)
                  + "  p99 " + ", ".join(f"{x['tick']['p99']:.3f}" for x in ticks_)
                  + f"  cost {ticks_[0]['cost']:.4f}")
        p50 = np.mean([x["tick"]["p50"] for x in rows["riccati"]]) / np.mean([x["tick"]["p50"] for x in rows["osqp"]])
        p99 = np.mean([x["tick"]["p99"] for x in rows["riccati"]]) / np.mean([x["tick"]["p99"] for x in rows["osqp"]])
        print(f"  {'':<36} structured / OSQP: p50 {p50:.2f}, p99 {p99:.2f}")
    return {"same_qps": r, "ticks": t}


if __name__ == "__main__":
    from run import bench_ticks as _bench_ticks  # noqa: E402 - bench/run.py beside this file

    report(_bench_ticks)


def hard_tick_max(spec: ScenarioSpec, n: int, seed: int, cpu_by_flight, limit_ms: float = 1.0, repeats: int = 3,
                  most: int = 40) -> dict:
    """The sweep's hardest tick in CPU time with the machine's noise taken out.

    On a VM a thread's CPU time counts what the host took while it ran (the guest sees its
    steal as running): the sweep's largest tick in CPU time is the hardest tick or a stolen one.
    A lockstep flight repeats its ticks exactly, and noise only adds, so each flight whose sweep
    maximum is over ``limit_ms`` is flown ``repeats`` times more (the slowest first, at most
    ``most``) and each tick's least CPU time kept: the largest of those is that flight's hardest
    tick. A flight not flown again has no tick harder than its sweep maximum, under
    ``limit_ms``. ``cpu_by_flight``: the sweep's ``cpu_max_by_flight`` (ms)."""
    from rhcflight.ground.sweep import sweep_specs

    specs = sweep_specs(spec, n, seed)
    order = [int(i) for i in np.argsort(cpu_by_flight)[::-1] if cpu_by_flight[i] > limit_ms]
    best, where = 0.0, None
    for i in order[:most]:
        runs = np.array([run_spec(specs[i])[1].compute_cpu_s for _ in range(repeats)]) * 1e3
        least = runs[:, 1:].min(axis=0)  # each warm tick's least CPU time (the first is the cold start)
        k = int(np.argmax(least))
        if least[k] > best:
            best, where = float(least[k]), (i, k + 1)
    rest = [float(c) for j, c in enumerate(cpu_by_flight) if j not in order[:most]]
    return {"hard_tick_cpu_ms": best, "flight": where[0] if where else None, "tick": where[1] if where else None,
            "flights_over_limit": len(order), "flights_reflown": order[:most], "limit_ms": limit_ms,
            "repeats": repeats, "others_max_ms": max(rest) if rest else 0.0}


def realtime(tick_s: float = 0.004, duration: float = 60.0, instance: int = 26, solver: str = "auto") -> dict:
    """rhc-autopilot and rhc-sitl in real time at ``1 / tick_s`` Hz for ``duration`` s (Example
    2, the default controller with its filter, Zenoh on; no subscriber, so no telemetry sample is
    built: ``docs/zenoh.md``): the deadline misses and compute
    time the autopilot reports, the constraints as the SITL saw them."""
    from rhcflight.ground.launch import Launcher

    common = ["--scenario", "example2", "--realtime", "--tick", f"{tick_s:g}", "--instance", str(instance), "--json"]
    with Launcher() as launch:
        ap = launch.start("rhc-autopilot", *common, "--qp-solver", solver)
        ap.wait_for("autopilot up", timeout=60)
        sitl = launch.start("rhc-sitl", *common, "--duration", f"{duration:g}")
        rc, _, err = sitl.finish(timeout=duration + 120)
        if rc != 0:
            raise RuntimeError(f"rhc-sitl exited with {rc}: {err[-500:]}")
        s_sitl = sitl.summary()
        ap.stop(timeout=60)
        s_ap = ap.summary()
    return {"tick_s": tick_s, "duration_s": duration, "solver": solver, "ticks": s_ap["ticks"],
            "deadline_misses": s_ap["deadline_misses"], "compute_ms": s_ap["compute_ms"],
            "qp_failures": s_ap["qp_failures"], "r_min": s_sitl.get("r_min"),
            "radius_violation_m": s_sitl.get("radius_violation_m"), "final_error": s_sitl.get("final_error")}
