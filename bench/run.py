"""``make bench``: timing figures, printed (not a test). Every number here is measured now.

1. The RHC's per-tick compute on Example 2 (30 s, 50 Hz, LTV and LTI) for N = 10, 30, 60
   prediction steps (dt_pred = 0.1 s, so T = 1, 3, 6 s): p50 / p99 / max of the whole tick and
   of its linearize / update / solve phases; then the default controller's tick with the
   offset-free estimator against the bare RHC's (the estimator's share).
2. Cost against the optimum: every flight of the results table (``docs/results.md``) and its
   cost over the optimal-control oracle's (``rhc-optimum``) for the same scenario.
3. Memory: each process's peak RSS after lockstep flights of 10k and 100k ticks.
4. Side by side, python-control's ``control.optimal.solve_ocp`` on the identical LTI problem
   (same discrete model, horizon, weights, terminal cost, bounds) from Example 1's start,
   against one cold solve of ours (the structured solver): both times, their ratio, both objective values.
5. The controller's time per tick over the 200-flight sweep (``rhc-sim --sweep 200 --seed 1 --jobs 1``)
   in wall-clock and CPU time, beside the machine's own gaps (a loop only reading the clock),
   and above, the numpy reference path's N = 30 tick beside the compiled one.
6. Two processes over MAVLink: lockstep speed of the RHC (default adaptive spin, and none), of
   the LQR, and of the RHC with two CPU hogs running; a real-time round trip; 60 s of real time
   at 250 Hz (deadline misses, the constraints).
7. (after 1) The structured QP solver against OSQP (bench/solvers.py): the same QPs, and the tick
   of the bare RHC and of the default controller with its filter, A B A B; then both ticks against
   the build of the commit before issue 31 (bench/baseline.py), interleaved; after 5, the sweep's
   hardest tick with the machine's noise out (``solvers.hard_tick_max``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import subprocess
import statistics
import sys
import time
import warnings

import numpy as np

from rhcflight.common.transport import DEFAULT_SPIN_S
from rhcflight.common.options import limit_blas_threads, rt_priority_allowed
from rhcflight.autopilot.rhc import RecedingHorizonController
from rhcflight.common.settings import RhcTuning
from rhcflight.common.scenario import ControllerSettings, example1, example2
from rhcflight.common.summary import QuantileSketch, plant_fields
from rhcflight.ground.launch import Launcher
from rhcflight.ground.harness import fly, summarize


def _stats(seconds) -> dict:
    """p50 / p99 / max in ms: the summary's own rule (:class:`rhcflight.common.summary.QuantileSketch`)."""
    q = QuantileSketch()
    q.add(seconds)
    return {**q.stats_ms(), "mean": float(np.mean(seconds)) * 1e3}


class _PhaseLog:
    """Wraps a controller: collects its phase times after every tick."""

    def __init__(self, ctl):
        self.ctl, self.phases = ctl, []
        self.Q, self.R = ctl.Q, ctl.R

    def step(self, t, Z):
        out = self.ctl.step(t, Z)
        self.phases.append(dict(self.ctl.phase_s))
        return out

    def set_reference(self, circle):
        self.ctl.set_reference(circle)

    def prepare(self, t):
        self.ctl.prepare(t)

    @property
    def reference(self):
        return self.ctl.reference


#: Three keep-outs for the fences' block: one on Example 2's path (issue 26's), two off it.
KEEPOUTS = ((-2.3445, -0.4835, 0.3), (1.2, 2.2, 0.3), (2.6, -0.5, 0.2))


def bench_ticks(n_pred: int, model: str, tuning: RhcTuning = RhcTuning(), keepouts=()) -> dict:
    sc = example2()
    st = ControllerSettings(model=model, horizon_s=0.1 * n_pred, dt_pred_s=0.1, tuning=tuning, keepouts=keepouts)
    ctl = _PhaseLog(RecedingHorizonController(sc.circle, st, clock=time.perf_counter))
    log = fly(sc, st, controller=ctl)
    s = summarize(log, sc, st, ctl.Q, ctl.R, sc.params)
    ph = ctl.phases[1:]  # the first tick is the cold start (several SQP iterations): reported apart
    # a tick's compute is its step and the next tick's preparation (harness.fly); the step
    # alone, state to forces, is the feedback: it used the preparation the tick before made
    prep = np.array([p.get("prepare", 0.0) for p in ctl.phases])
    return {
        "N": n_pred, "model": model, "ticks": len(log.t),
        "tick": _stats(log.compute_s[1:]),
        "feedback": _stats(log.compute_s[1:-1] - prep[2:]),
        "prepare": _stats(prep[2:]),
        "linearize": _stats([p["linearize"] for p in ph]),
        "update": _stats([p["update"] for p in ph]),
        "solve": _stats([p["solve"] for p in ph]),
        "cold_start_ms": float(log.compute_s[0] * 1e3),
        "qp_failures": log.qp_failures,
        "radius_violation_m": plant_fields(log.X_steps, log.forces_applied, sc.params)["radius_violation_m"],
        "cost": s["cost"], "converged_s": s["converged_s"],
    }


def bench_estimator(n_pred: int = 30) -> dict:
    """The N = 30 tick with the offset-free estimator (the default controller) against the bare
    RHC, Example 2 with mass x1.2: p50s and the estimator's share of the tick."""
    from rhcflight.autopilot.factory import make_controller
    from rhcflight.common.scenario import PlantSettings

    sc = example2()
    plant = PlantSettings(mass_scale=1.2)
    out = {}
    for est in ("kf", "none"):
        st = ControllerSettings(horizon_s=0.1 * n_pred, dt_pred_s=0.1, estimator=est)
        log = fly(sc, st, plant=plant, controller=make_controller(sc.circle, st))
        out[est] = _stats(log.compute_s[1:])
    share = (out["kf"]["p50"] - out["none"]["p50"]) / out["kf"]["p50"]
    return {"N": n_pred, "with_kf": out["kf"], "without": out["none"], "estimator_share_p50": share}


def _objective(ctl, X, U) -> float:
    """The QP's objective (no slack) for error states X (N+1, 6) and force errors U (N, 2)."""
    J = sum(x @ ctl.Qd @ x for x in X[:-1]) + sum(u @ ctl.Rd @ u for u in U)
    return float(J + X[-1] @ ctl.P_T @ X[-1])


def bench_python_control(n_pred: int = 30) -> dict:
    import control
    import control.optimal as opt

    sc = example1()
    c = sc.circle
    tight = RhcTuning(eps_abs=1e-8, eps_rel=1e-8, max_iter=100_000)
    st = ControllerSettings(model="lti", horizon_s=0.1 * n_pred, dt_pred_s=0.1, tuning=tight)
    ctl = RecedingHorizonController(c, st)
    e0 = np.array(sc.z0) - c.state(0.0)
    Ur, p = np.array(c.trim_forces), c.params
    # ours: one cold solve of the LTI problem
    t0 = time.perf_counter()
    out = ctl.step(0.0, np.array(sc.z0))
    ours_s = time.perf_counter() - t0
    X_ours = out.plan - (np.array(sc.z0) - e0 + np.outer(0.1 * np.arange(n_pred + 1), [0, c.xi, c.xi, 0, 0, 0]))
    U_ours = out.plan_forces - Ur
    # python-control on the same discrete-time problem (hard floor: our slack is 0 here)
    sys_d = control.ss(*ctl.lti, np.eye(6), np.zeros((6, 2)), 0.1)
    timepts = np.arange(n_pred + 1) * 0.1
    cost = opt.quadratic_cost(sys_d, ctl.Qd, ctl.Rd)
    term = opt.quadratic_cost(sys_d, ctl.P_T, None)
    lb_x = np.full(6, -np.inf); ub_x = np.full(6, np.inf)
    lb_x[0], ub_x[0] = p.r_min - c.rho, p.r_max - c.rho
    cons = [opt.input_range_constraint(sys_d, -Ur, p.f_max - Ur), opt.state_range_constraint(sys_d, lb_x, ub_x)]
    t0 = time.perf_counter()
    with warnings.catch_warnings():  # scipy notes the unbounded state entries; expected here
        warnings.simplefilter("ignore")
        res = opt.solve_ocp(sys_d, timepts, e0, cost, cons, terminal_cost=term, print_summary=False)
    pc_s = time.perf_counter() - t0
    X_pc, U_pc = res.states.T, res.inputs.T[:n_pred]
    return {
        "N": n_pred,
        "ours_ms": ours_s * 1e3,
        "python_control_ms": pc_s * 1e3,
        "ratio": pc_s / ours_s,
        "ours_objective": _objective(ctl, X_ours, U_ours),
        "python_control_objective": _objective(ctl, X_pc, U_pc),
        "python_control_success": bool(res.success),
        "python_control_message": str(res.message),
        "first_move_gap_n": float(np.abs(U_pc[0] - U_ours[0]).max()),
    }


def bench_two_process(controller: str, instance: int, realtime: bool = False, duration: float = 30.0,
                      spin: float | None = None, rt_priority: int = 0) -> dict:
    """rhc-sitl + rhc-autopilot as processes on Example 2: speed factor, start-up, link round trip
    (``spin`` None: the processes' default; ``rt_priority`` both processes' ``--rt-priority``)."""

    mode = ["--realtime"] if realtime else []
    spin_opt = [] if spin is None else ["--spin", str(spin)]
    rt_opt = ["--rt-priority", str(rt_priority)] if rt_priority else []
    common = ["--scenario", "example2", "--instance", str(instance), *spin_opt, *rt_opt, *mode]
    t0 = time.perf_counter()
    with Launcher() as launch:
        ap = launch.start("rhc-autopilot", *common, "--controller", controller, "--json")
        ap.wait_for("autopilot up", timeout=30)  # bounded: an autopilot that dies before it is up ends the bench
        ap_start = time.perf_counter() - t0
        t1 = time.perf_counter()
        sitl = launch.start("rhc-sitl", *common, "--duration", str(duration), "--json")
        rc, _, err = sitl.finish(timeout=600)
        sitl_total = time.perf_counter() - t1
        if rc != 0:
            raise RuntimeError(f"rhc-sitl exited with {rc}: {err[-500:]}")
        s = sitl.summary()
    return {"controller": controller, "mode": "realtime" if realtime else "lockstep",
            "spin_s": DEFAULT_SPIN_S if spin is None else spin, "rt_priority": rt_priority,
            "duration_s": duration,
            "wall_s": s["wall_s"], "speed": duration / s["wall_s"], "autopilot_startup_s": ap_start,
            "sitl_startup_and_exit_s": sitl_total - s["wall_s"], "round_trip_ms": s["round_trip_ms"]}


def bench_clock_gaps(seconds: float = 20.0) -> dict:
    """The machine's own jitter: a loop doing nothing but read the clock for ``seconds``; every gap
    between two reads over 1 ms is time the process did not run (the OS's or, on a VM, the
    host's). A tick cannot be bounded by wall-clock time below this machine's gaps."""
    gaps, longest = [], 0.0
    last = t0 = time.perf_counter()
    while last - t0 < seconds:
        now = time.perf_counter()
        if now - last > 1e-3:
            gaps.append(now - last)
        longest = max(longest, now - last)
        last = now
    return {"seconds": seconds, "over_1ms": len(gaps), "over_3ms": sum(g > 3e-3 for g in gaps),
            "max_ms": 1e3 * longest}


def bench_hogs_fifo(pairs: int = 3, hogs: int = 2, priority: int = 10) -> dict | None:
    """Lockstep RHC under ``hogs`` CPU hogs, the normal scheduler and ``--rt-priority`` on both
    processes alternating (``pairs`` of each, one hog set for all): None, said, where the kernel
    refuses SCHED_FIFO to this user."""
    if not rt_priority_allowed(priority):
        print(f"  lockstep rhc, {hogs} CPU hogs, --rt-priority {priority}: skipped (SCHED_FIFO needs root or CAP_SYS_NICE)")
        return None
    speeds: dict[int, list] = {0: [], priority: []}
    with cpu_hogs(hogs):
        for k in range(pairs):
            for rt in (0, priority):
                speeds[rt].append(bench_two_process("rhc", 27 + k, rt_priority=rt)["speed"])
    for rt, label in ((0, "the normal scheduler"), (priority, f"--rt-priority {priority} (SCHED_FIFO)")):
        print(f"  lockstep rhc, {hogs} CPU hogs, {label}: {', '.join(f'{x:.1f}x' for x in speeds[rt])} "
              f"(median {statistics.median(speeds[rt]):.1f}x; the two alternating)")
    return {"cpu_hogs": hogs, "normal": speeds[0], "fifo": speeds[priority], "rt_priority": priority}


@contextlib.contextmanager
def cpu_hogs(n: int):
    """``n`` busy processes (``python -c "while True: pass"``) for the duration, ended by PID."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=10)


def bench_memory(ticks: int, instance: int, controller: str = "lqr") -> dict:
    """Peak RSS (MB) of the autopilot, the SITL and the recorder after a lockstep flight of ``ticks``.

    Each process reports its own peak (``max_rss_mb`` in its JSON line). LQR by default: the
    memory of the shells does not depend on the controller, and 100k RHC ticks take 2 minutes.
    """
    import tempfile

    duration = ticks * 0.02
    common = ["--scenario", "example2", "--instance", str(instance), "--duration", f"{duration:g}"]
    with tempfile.TemporaryDirectory() as tmp, Launcher() as launch:
        ap = launch.start("rhc-autopilot", *common, "--controller", controller, "--json")
        recorder = launch.start("rhc-ground", "record", "--out", f"{tmp}/m.rrd", "--vehicle", str(instance))
        recorder.wait_for("recording", timeout=30)
        ap.wait_for("autopilot up", timeout=30)
        recorder.wait_for(f"vehicle {instance} seen", timeout=30)
        time.sleep(0.3)  # the recorder's subscription meets the autopilot's session
        sitl = launch.start("rhc-sitl", *common, "--json")
        sitl.finish(timeout=3600)
        out = {"ticks": ticks, "sitl": sitl.summary()["max_rss_mb"]}
        time.sleep(0.5)
        for name, p in (("autopilot", ap), ("recorder", recorder)):
            p.stop(timeout=120)
            out[name] = p.summary()["max_rss_mb"]
        return out


#: The flights of docs/results.md's table: (scenario, label, rhc-sim options).
RESULT_FLIGHTS = (
    ("example1", "LQR", ["--controller", "lqr"]),
    ("example1", "RHC (ltv, default)", []),
    ("example2", "LQR (clipped)", ["--controller", "lqr"]),
    ("example2", "RHC (ltv, default)", []),
    ("example2", "RHC (lti)", ["--model", "lti"]),
    ("example2", "RHC --paper", ["--paper"]),
)


def bench_cost_ratios(starts: int = 2) -> list[dict]:
    """Each results-table flight's summary and its cost over the oracle's for its scenario."""
    from rhcflight.common.options import add_flight_options, resolve_spec
    from rhcflight.ground.optimum import optimum_flight
    from rhcflight.ground.harness import run_spec

    def spec_of(scenario, extra):
        ap = argparse.ArgumentParser(prog="rhc-sim")
        add_flight_options(ap)
        return resolve_spec(ap.parse_args(["--scenario", scenario, *extra]))

    optimum = {sc: optimum_flight(spec_of(sc, []), n_starts=starts)[0] for sc in ("example1", "example2")}
    rows = []
    for sc, label, extra in RESULT_FLIGHTS:
        s, _, _ = run_spec(spec_of(sc, extra))
        rows.append({"scenario": sc, "flight": label, **{k: s[k] for k in (
            "r_min", "radius_violation_m", "converged_s", "cost")}, "ratio": s["cost"] / optimum[sc]["cost"]})
    for sc, s in optimum.items():
        rows.append({"scenario": sc, "flight": f"optimum ({s['starts']} starts, {s['window_s']:g} s window)",
                     **{k: s[k] for k in ("r_min", "radius_violation_m", "converged_s", "cost")}, "ratio": 1.0})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    ap.add_argument("--skip-python-control", action="store_true")
    args = ap.parse_args(argv)
    limit_blas_threads()  # as the processes measured here do
    results = {"ticks": [], "python_control": None}
    print("RHC per-tick compute, Example 2 (30 s at 50 Hz), ms  [command: make bench]")
    print(f"{'model':>5} {'N':>3} | {'tick p50':>8} {'p99':>6} {'max':>6} | {'fb p50':>6} {'p99':>5} | {'prep p50':>8} "
          f"{'lin p50':>7} {'upd p50':>7} {'sol p50':>7} | {'sol p99':>7} | {'cold':>6} | fails")
    for model, N in (("ltv", 10), ("ltv", 30), ("ltv", 60), ("lti", 30)):
        r = bench_ticks(N, model)
        results["ticks"].append(r)
        print(f"{model:>5} {N:>3} | {r['tick']['p50']:8.3f} {r['tick']['p99']:6.2f} {r['tick']['max']:6.2f} | "
              f"{r['feedback']['p50']:6.3f} {r['feedback']['p99']:5.2f} | {r['prepare']['p50']:8.3f} "
              f"{r['linearize']['p50']:7.3f} {r['update']['p50']:7.3f} {r['solve']['p50']:7.3f} | "
              f"{r['solve']['p99']:7.3f} | {r['cold_start_ms']:6.1f} | {r['qp_failures']}")
        sys.stdout.flush()
    r = next(r for r in results["ticks"] if (r["model"], r["N"]) == ("ltv", 30))
    shares = {k: r[k]["mean"] / r["tick"]["mean"] for k in ("linearize", "update", "solve")}
    print("  ltv N = 30, shares of the mean tick: " + ", ".join(f"{k} {100 * v:.0f}%" for k, v in shares.items())
          + f", the rest {100 * (1 - sum(shares.values())):.0f}% (initial error, nominal shift, the plan out)")
    # the structured QP solver against OSQP (issue 31): the same QPs, then the tick, A B A B
    import solvers  # bench/solvers.py, beside this file

    results["solvers"] = solvers.report(bench_ticks)
    sys.stdout.flush()
    import baseline  # bench/baseline.py: the tick against the commit before issue 31's, interleaved

    results["baseline"] = baseline.report(8)
    sys.stdout.flush()
    ref = bench_ticks(30, "ltv", RhcTuning(kernels="numpy"))
    new = next(r for r in results["ticks"] if (r["model"], r["N"]) == ("ltv", 30))
    results["reference_path"] = ref
    print(f"\nThe numpy reference path (RhcTuning(kernels='numpy'); ltv, N = 30): tick p50 {ref['tick']['p50']:.3f} ms "
          f"(linearize {ref['linearize']['p50']:.3f}), p99 {ref['tick']['p99']:.2f}, max {ref['tick']['max']:.2f} ms; "
          f"compiled / reference p50 {new['tick']['p50'] / ref['tick']['p50']:.2f}; cost {new['cost']:.6f} vs "
          f"{ref['cost']:.6f}, converged {new['converged_s']} vs {ref['converged_s']} s")
    # scouting (issue 25) against none, the same run, alternated (A B A B): its price is the cold
    # tick and the ticks it scouts; the warm p50 should not move
    pairs = [(bench_ticks(30, "ltv", RhcTuning(scout=m)), m) for m in ("off", "on", "off", "on")]
    p50 = {m: [r["tick"]["p50"] for r, mm in pairs if mm == m] for m in ("off", "on")}
    cold = {m: [r["cold_start_ms"] for r, mm in pairs if mm == m] for m in ("off", "on")}
    results["scouting"] = {"p50_ms": p50, "cold_ms": cold, "tick_max_ms": {m: [r["tick"]["max"] for r, mm in pairs
                                                                              if mm == m] for m in ("off", "on")}}
    print(f"\nScouting (ltv, N = 30, Example 2; off, on, off, on): warm tick p50 {p50['off'][0]:.3f}, "
          f"{p50['on'][0]:.3f}, {p50['off'][1]:.3f}, {p50['on'][1]:.3f} ms (on / off {np.mean(p50['on']) / np.mean(p50['off']):.3f}); "
          f"cold tick {cold['off'][0]:.1f}, {cold['on'][0]:.1f}, {cold['off'][1]:.1f}, {cold['on'][1]:.1f} ms")
    # keep-outs (issue 26): 3 discs (F N more rows, the A values every tick) against none, A B A B
    pairs = [(bench_ticks(30, "ltv", keepouts=k), n) for k, n in (((), 0), (KEEPOUTS, 3), ((), 0), (KEEPOUTS, 3))]
    kp = {n: [r["tick"]["p50"] for r, nn in pairs if nn == n] for n in (0, 3)}
    results["keepouts"] = {"p50_ms": kp, "cost": {n: [r["cost"] for r, nn in pairs if nn == n][0] for n in (0, 3)}}
    print(f"\nKeep-outs (ltv, N = 30, Example 2; none, 3, none, 3): tick p50 {kp[0][0]:.3f}, {kp[3][0]:.3f}, "
          f"{kp[0][1]:.3f}, {kp[3][1]:.3f} ms (3 / none {np.mean(kp[3]) / np.mean(kp[0]):.3f}); cost "
          f"{results['keepouts']['cost'][0]:.2f} / {results['keepouts']['cost'][3]:.2f}")
    r = bench_estimator()
    results["estimator"] = r
    print(f"\nWith the estimator (default; Example 2, mass x1.2, N = {r['N']}): tick p50 {r['with_kf']['p50']:.3f} ms, "
          f"p99 {r['with_kf']['p99']:.2f} ms; without {r['without']['p50']:.3f} ms: the estimator's share of the p50 "
          f"tick {100 * r['estimator_share_p50']:.0f}%")
    print("\nCost against the optimum (rhc-optimum, 2 starts), 30 s flights:")
    print(f"  {'scenario':<9} {'flight':<34} {'r_min':>6} {'viol':>6} {'conv s':>7} {'cost':>8} {'/ opt':>6}")
    results["cost_ratios"] = bench_cost_ratios()
    for r in results["cost_ratios"]:
        conv = "never" if r["converged_s"] is None else f"{r['converged_s']:.2f}"
        print(f"  {r['scenario']:<9} {r['flight']:<34} {r['r_min']:6.3f} {r['radius_violation_m']:6.3f} {conv:>7} "
              f"{r['cost']:8.2f} {r['ratio']:6.3f}")
    sys.stdout.flush()
    if not args.skip_python_control:
        r = bench_python_control()
        results["python_control"] = r
        print("\nIdentical LTI problem (N = 30, Example 1 start), one solve:")
        print(f"  ours (structured, cold): {r['ours_ms']:9.2f} ms   objective {r['ours_objective']:.6f}")
        print(f"  python-control solve_ocp: {r['python_control_ms']:9.2f} ms   objective {r['python_control_objective']:.6f}"
              f"   success={r['python_control_success']} ({r['python_control_message']})")
        print(f"  ratio: {r['ratio']:.0f}x; first-move gap {r['first_move_gap_n']:.2e} N")
    print("\nTwo processes over MAVLink on 127.0.0.1 (Example 2, 50 Hz, Zenoh on, no subscriber: no telemetry sample built), best of 3 lockstep runs:")
    results["two_process"] = []
    for controller, spin, hogs in (("rhc", None, 0), ("rhc", 0.0, 0), ("lqr", None, 0), ("rhc", None, 2)):
        with cpu_hogs(hogs):
            runs = [bench_two_process(controller, 20 + k, spin=spin) for k in range(3)]
        r = max(runs, key=lambda x: x["speed"])
        results["two_process"].append({**r, "speeds": [x["speed"] for x in runs], "cpu_hogs": hogs})
        label = f"--spin {r['spin_s']:g}" + (" (default)" if spin is None else "") + (f", {hogs} CPU hogs" if hogs else "")
        print(f"  lockstep {controller} {label}: 30 s flown in {r['wall_s']:.2f} s = {r['speed']:.1f}x real time "
              f"(runs: {', '.join(f'{x:.1f}x' for x in results['two_process'][-1]['speeds'])}); "
              f"round trip p50 {r['round_trip_ms']['p50']:.3f} ms, p99 {r['round_trip_ms']['p99']:.3f} ms; "
              f"start-up: autopilot {r['autopilot_startup_s']:.2f} s, sitl start+exit {r['sitl_startup_and_exit_s']:.2f} s")
        sys.stdout.flush()
    lq = {r["controller"]: r["speed"] for r in results["two_process"][::-1] if r.get("cpu_hogs") == 0}
    print(f"  lockstep rhc / lqr (default spin, best of 3 each): {lq['rhc'] / lq['lqr']:.2f}")
    results["two_process_fifo"] = bench_hogs_fifo()
    r = bench_two_process("rhc", 24, realtime=True, duration=10.0)
    results["two_process"].append(r)
    print(f"  real time rhc (10 s): state-to-controls round trip p50 {r['round_trip_ms']['p50']:.3f} ms, "
          f"p99 {r['round_trip_ms']['p99']:.3f} ms")
    r = results["realtime_250hz"] = solvers.realtime(0.004, 60.0, 26)
    print(f"  real time at 250 Hz (--tick 0.004, 60 s, the default controller): {r['deadline_misses']} deadline "
          f"misses in {r['ticks']} ticks ({100 * r['deadline_misses'] / max(r['ticks'], 1):.3f}%), compute p50 "
          f"{r['compute_ms']['p50']:.3f} ms, p99 {r['compute_ms']['p99']:.3f} ms, max {r['compute_ms']['max']:.2f} ms; "
          f"{r['qp_failures']} fallbacks; r_min {r['r_min']:.3f} m, radius violation {r['radius_violation_m']:.4f} m")
    print("\nMemory in flight length: peak RSS (MB) after lockstep flights of 10k and 100k ticks (LQR, Example 2,"
          " with the recorder):")
    mem = [bench_memory(n, 25) for n in (10_000, 100_000)]
    results["memory"] = mem
    for name in ("autopilot", "sitl", "recorder"):
        print(f"  {name:<9} {mem[0][name]:7.1f} -> {mem[1][name]:7.1f}  (+{mem[1][name] - mem[0][name]:.1f} MB)")
    from rhcflight.common.scenario import ScenarioSpec
    from rhcflight.ground.sweep import run_sweep

    sc = example2()
    # rhc-sim --sweep 200 --seed 1's flights (40 s each), as make sweep flies them first, but one
    # worker: a vehicle's autopilot has a core of its own, and a worker per core on this 2-vCPU
    # machine measures their contention (each worker's slowest ticks 3-9 ms, 1-1.5 ms alone)
    sw = run_sweep(ScenarioSpec(dataclasses.replace(sc, duration_s=40.0)), 200, 1, jobs=1, progress=False)
    results["sweep_ticks"] = sw["compute_ms"]
    c = sw["compute_ms"]
    print(f"\nThe 200-flight sweep (rhc-sim --sweep 200 --seed 1 --jobs 1), controller time per tick: p50 "
          f"(median of flights) {c['p50_median']:.3f} ms, p99 (worst flight) {c['p99_max']:.2f} ms, max "
          f"{c['max']:.2f} ms (#{c['max_flight']}, {c['max_tick_cpu']:.2f} ms of it CPU time); max in CPU time "
          f"{c['cpu_max']:.2f} ms (#{c['cpu_max_flight']}; "
          f"warm ticks over 3 ms: {c['over_3ms']} in wall-clock time, {c['cpu_over_3ms']} in CPU time), "
          f"cold first tick up to {c['cold_max']:.2f} ms; "
          f"{sw['qp_failures']} QP fallbacks")
    h = results["hard_tick"] = solvers.hard_tick_max(ScenarioSpec(dataclasses.replace(sc, duration_s=40.0)), 200, 1,
                                                     c["cpu_max_by_flight"])
    if h["flights_over_limit"]:
        print(f"  the hardest tick with the machine's noise out: the {h['flights_over_limit']} flights with a tick over "
              f"{h['limit_ms']:g} ms of CPU, {len(h['flights_reflown'])} of them flown {h['repeats']} times more (each "
              f"tick's least CPU time): {h['hard_tick_cpu_ms']:.3f} ms (#{h['flight']} tick {h['tick']}); every other "
              f"flight's ticks under {h['others_max_ms']:.2f} ms")
    else:  # nothing to fly again
        print(f"  no flight had a tick over {h['limit_ms']:g} ms of CPU; every flight's ticks under "
              f"{h['others_max_ms']:.2f} ms")
    g = results["clock_gaps"] = bench_clock_gaps()
    print(f"  the machine's own gaps (a loop only reading the clock, {g['seconds']:g} s, after the sweep): "
          f"{g['over_1ms']} over 1 ms, {g['over_3ms']} over 3 ms, max {g['max_ms']:.2f} ms")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
