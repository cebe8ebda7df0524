"""Two builds side by side, alternating: the autopilot's work per state, or the lockstep speed.

``per-state``: one process flies a :class:`~rhcflight.autopilot.app.AutopilotProcess`'s
:class:`~rhcflight.autopilot.tick.ControllerTick` against the SITL's
:class:`~rhcflight.sitl.simulator.Simulator`, with no sockets, and times the calls ``_admit`` makes
for one state: ``receive`` (the step with the filter), the answer's fields, ``prepare``, the
telemetry sample encoded, its pickling with the view, ``record``. It also reports the first
(cold) tick alone. Being in one process, it shows changes of a few percent that the lockstep's
noise hides.

``lockstep``: ``rhc-autopilot`` and ``rhc-sitl`` of each build fly Example 2 in lockstep. The
output is the SITL's speed and round trips, with the paired ratios of the rounds. The same build
varies by up to 1.5x from run to run on this VM: read the paired ratios over many rounds.

``controllers``: one build's lockstep Example 2 with the RHC and with the LQR alternating, and the
paired ratios RHC / LQR (issue 31's "the RHC at >= 0.8x the LQR's lockstep speed in the same run").

Each build is a commit (``git archive``d under ``.bench-cache/``, its kernels built:
:func:`bench.baseline.baseline_tree`) or ``work`` (this tree). The order alternates each round.

``--hogs N`` runs N busy loops through the comparison (issue 31's "with two CPU hogs").

Run: ``python bench/ab_builds.py per-state c1e7252 work --rounds 6 [--controller rhc|lqr]``,
``python bench/ab_builds.py lockstep c1e7252 work --rounds 10`` or
``python bench/ab_builds.py controllers work --rounds 10``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.baseline import ROOT, _env, baseline_tree  # noqa: E402 - the bench's own helpers
from bench.lockstep_parts import fly_lockstep  # noqa: E402
from bench.run import cpu_hogs  # noqa: E402

#: One flight's parts, in one process: a JSON line of the means per state (us) on stdout.
_PER_STATE = r"""
import json, pickle, sys, time
from rhcflight.autopilot import app
from rhcflight.autopilot.config import autopilot_config
from rhcflight.autopilot.telemetry import encode
from rhcflight.common import link
from rhcflight.common.options import check_process_options, resolve_spec
from rhcflight.sitl import app as sitl_app
from rhcflight.sitl.simulator import Simulator
a = app.build_parser().parse_args(["--scenario", "example2", "--controller", sys.argv[1], "--duration", "30",
                                   "--instance", sys.argv[2]])
check_process_options(a)
ap = app.AutopilotProcess(autopilot_config(a, resolve_spec(a), sysid=1, default_listen="tcp/127.0.0.1:7447"))
ap.open_sim()
tick = ap.tick
sim = Simulator(sitl_app.sitl_config(sitl_app.build_parser().parse_args(["--scenario", "example2"])))
names = ("receive", "actuator_fields", "prepare", "sample", "pickle", "record")
acc, n, first, pc = dict.fromkeys(names, 0.0), 0, None, time.perf_counter
while not sim.done:
    tu = round(sim.t * 1e6)
    t = [pc()]
    ans = tick.receive([(tu, sim.measurement())], None, now=t[0], read_at=t[0]).answer
    t.append(pc())
    link.actuator_fields(ans.time_usec, ans.forces, tick.f_max, ans.armed, lockstep=True)
    t.append(pc())
    tick.prepare()
    t.append(pc())
    sample = encode(tick.sample(ans, ap.link_counts(), seq=n))
    t.append(pc())
    pickle.dumps(("ticks", tick.view._replace(circle=None, settings=None), [sample]), protocol=5)
    t.append(pc())
    tick.record()
    t.append(pc())
    for k, name in enumerate(names):
        acc[name] += t[k + 1] - t[k]
    first = t[-1] - t[0] if first is None else first
    n += 1
    sim.step(ans.forces, fans_on=True)
out = {k: 1e6 * v / n for k, v in acc.items()}
out.update(total=sum(out.values()), first_tick_ms=1e3 * first, cost=tick.summary()["cost"])
print(json.dumps(out))
"""

_AUTOPILOT = "import sys; from rhcflight.autopilot.app import main; sys.argv[0] = 'rhc-autopilot'; sys.exit(main())"
_SITL = "import sys; from rhcflight.sitl.app import main; sys.argv[0] = 'rhc-sitl'; sys.exit(main())"


def _envs(builds) -> dict:
    return {b: _env(None if b == "work" else baseline_tree(b)) for b in builds}


def per_state(env: dict, controller: str, instance: int) -> dict:
    """One in-process flight's means per state (us), its first tick (ms) and its cost."""
    p = subprocess.run([sys.executable, "-c", _PER_STATE, controller, str(instance)], capture_output=True, text=True,
                       env=env, cwd=str(ROOT / ".bench-cache"), timeout=600)
    if p.returncode != 0:
        raise RuntimeError(f"the per-state flight failed: {p.stderr[-800:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def lockstep(env: dict, controller: str, instance: int) -> dict:
    """One lockstep Example 2 flight of a build's two processes: the SITL's speed and round trips."""
    common = ["--scenario", "example2", "--instance", str(instance)]
    d, _ = fly_lockstep([sys.executable, "-c", _AUTOPILOT, *common, "--controller", controller, "--duration", "30"],
                        [sys.executable, "-c", _SITL, *common, "--json", "--peer-timeout", "10"],
                        env=env, cwd=str(ROOT / ".bench-cache"))
    return {"speed": d["ticks"] * d["tick_s"] / d["wall_s"], "round_trip_p50_us": 1e3 * d["round_trip_ms"]["p50"],
            "round_trip_max_ms": d["round_trip_ms"]["max"]}


def compare(mode: str, builds, rounds: int, controller: str, instance: int) -> dict:
    """Each build's figures per round (the order alternating), and their medians."""
    envs, fly = _envs(builds), (per_state if mode == "per-state" else lockstep)
    runs: dict = {b: [] for b in builds}
    for r in range(rounds):
        for b in (builds if r % 2 == 0 else builds[::-1]):
            runs[b].append(fly(envs[b], controller, instance))
            print(f"  round {r + 1}, {b}: {json.dumps({k: round(v, 3) for k, v in runs[b][-1].items()})}", flush=True)
    medians = {b: {k: statistics.median(x[k] for x in v) for k in v[0]} for b, v in runs.items()}
    return {"runs": runs, "medians": medians}


def controllers(build: str, rounds: int, instance: int) -> dict:
    """One build's lockstep RHC and LQR, alternating (the order too): their speeds per round and
    the paired ratios RHC / LQR."""
    env = _envs([build])[build]
    runs: dict = {"rhc": [], "lqr": []}
    for r in range(rounds):
        for c in (("rhc", "lqr") if r % 2 == 0 else ("lqr", "rhc")):
            runs[c].append(lockstep(env, c, instance)["speed"])
        print(f"  round {r + 1}: rhc {runs['rhc'][-1]:.1f}x, lqr {runs['lqr'][-1]:.1f}x", flush=True)
    return {"runs": runs, "ratios": sorted(a / b for a, b in zip(runs["rhc"], runs["lqr"]))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=("per-state", "lockstep", "controllers"))
    ap.add_argument("builds", nargs="+", metavar="BUILD",
                    help="a commit, or 'work' for this tree (two; one for controllers)")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--controller", choices=("rhc", "lqr"), default="rhc")
    ap.add_argument("--instance", type=int, default=49)
    ap.add_argument("--hogs", type=int, default=0, help="CPU hogs (busy loops) running through the comparison")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds {args.rounds} must be >= 1")
    if not 0 <= args.hogs <= 8:
        ap.error(f"--hogs {args.hogs} must lie in [0, 8]")
    with cpu_hogs(args.hogs):  # (each ended by its PID)
        return _run(ap, args)


def _run(ap, args) -> int:
    want = 1 if args.mode == "controllers" else 2
    if len(args.builds) != want:
        ap.error(f"{args.mode} takes {want} build(s), got {len(args.builds)}: {' '.join(args.builds)}")
    if args.mode == "controllers":
        res = controllers(args.builds[0], args.rounds, args.instance)
        med = {c: statistics.median(v) for c, v in res["runs"].items()}
        print(f"controllers, {args.builds[0]}, {args.rounds} rounds alternating: medians rhc {med['rhc']:.1f}x, "
              f"lqr {med['lqr']:.1f}x (ratio of medians {med['rhc'] / med['lqr']:.2f}); paired rhc / lqr: "
              + " ".join(f"{r:.2f}" for r in res["ratios"]) + f" (median {statistics.median(res['ratios']):.2f})")
        return 0
    res = compare(args.mode, args.builds, args.rounds, args.controller, args.instance)
    print(f"{args.mode}, {args.controller}, {args.rounds} rounds alternating; medians:")
    for b, m in res["medians"].items():
        print(f"  {b}: " + ", ".join(f"{k} {v:.3f}" for k, v in m.items()))
    if args.mode == "lockstep":
        a, b = (res["runs"][x] for x in args.builds)
        ratios = sorted(y["speed"] / x["speed"] for x, y in zip(a, b))
        print(f"  paired speed ratios {args.builds[1]} / {args.builds[0]}: " + " ".join(f"{r:.2f}" for r in ratios)
              + f" (median {statistics.median(ratios):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
