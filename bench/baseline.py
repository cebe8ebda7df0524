"""The tick against the tick of the commit before issue 31's work (``f9eaf68``), interleaved.

Issue 31 asks for the new tick at 0.4x (p50) and 0.5x (p99) of "today's compiled path in the same
run", the path its acados comparison was measured on. That path is the code of then: its OSQP
solve *and* its glue (this build's ``--qp-solver osqp`` shares the newer glue, so
``bench/solvers.py``'s in-build A/B understates the gain). This runs both builds side by side:

- the old tree is ``git archive f9eaf68`` unpacked under ``.bench-cache/`` (once), its package
  laid out as ``rhcflight.*`` by symbolic links and its kernels built ahead of time (~25 s, once);
- one worker process per build, each flying on request (stdin) and printing the figures (stdout);
- the driver asks them in turn, new, old, new, old, ..., one flight at a time, so that the two never
  run at once (two cores) and a slow phase of the machine falls on both alike; medians of the rounds.

Each request flies Example 2 (N = 30, LTV): ``default`` is the default controller with its filter,
``compute_ms`` as ``rhc-sim`` reports it (wall-clock, a tick's step and the next tick's
preparation); ``bare`` the bare RHC (``RecedingHorizonController``), the same tick figure.

Run: ``python bench/baseline.py [--rounds 8]`` (``make bench`` runs it from ``bench/run.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import io
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "f9eaf68"  # the last commit before issue 31's solver (3b3ea0d): its tick is "today's"
PACKAGES = ("common", "autopilot", "sitl", "ground")

#: What a worker runs: one flight per request line (``default`` or ``bare``), its figures as a JSON line.
WORKER = r"""
import json, sys, numpy as np
from rhcflight.common.scenario import ScenarioSpec, example2, ControllerSettings
from rhcflight.ground.harness import fly, run_spec
from rhcflight.autopilot.rhc import RecedingHorizonController
sc, st = example2(), ControllerSettings()
for line in sys.stdin:
    kind = line.strip()
    if kind == "default":
        s, _, _ = run_spec(ScenarioSpec(sc, st))
        out = {"p50": s["compute_ms"]["p50"], "p99": s["compute_ms"]["p99"], "cost": s["cost"]}
    else:
        log = fly(sc, st, controller=RecedingHorizonController(sc.circle, st))
        c = 1e3 * np.asarray(log.compute_s[1:])  # the first tick is the cold start
        out = {"p50": float(np.median(c)), "p99": float(np.percentile(c, 99))}
    print(json.dumps(out), flush=True)
"""


def baseline_tree(commit: str = BASELINE) -> Path:
    """The old build's import root (``.bench-cache/base-<commit>/pkg``), made once: the commit's
    files from ``git archive``, ``rhcflight.*`` as links to them, its kernels built."""
    base = ROOT / ".bench-cache" / f"base-{commit}"
    pkg, tree = base / "pkg", base / "tree"
    if not (pkg / "rhcflight" / "__init__.py").is_file():
        tree.mkdir(parents=True, exist_ok=True)
        data = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
        with tarfile.open(fileobj=io.BytesIO(data)) as tar:
            tar.extractall(tree, filter="data")
        (pkg / "rhcflight").mkdir(parents=True, exist_ok=True)
        for name in PACKAGES:
            link = pkg / "rhcflight" / name
            if not link.exists():
                link.symlink_to(tree / name)
        (pkg / "rhcflight" / "__init__.py").write_text("")  # a regular package: the editable install's finder is not asked
    env = _env(pkg)
    # the old kernels ahead of time (a no-op when built: the module is named by its source's hash)
    subprocess.run([sys.executable, "-m", "rhcflight.autopilot.kernel_build"], check=True, env=env, cwd=base,
                   stdout=subprocess.DEVNULL)
    return pkg


def _env(pythonpath: Path | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return env


class _Worker:
    def __init__(self, pythonpath: Path | None):
        # cwd outside the work tree, so that the old build cannot import this one by its path
        self.proc = subprocess.Popen([sys.executable, "-c", WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, env=_env(pythonpath), cwd=str(ROOT / ".bench-cache"))

    def fly(self, kind: str) -> dict:
        self.proc.stdin.write(kind + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the {kind} worker exited (code {self.proc.wait()})")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def compare(rounds: int = 8, commit: str = BASELINE) -> dict:
    """Both builds' ticks, interleaved: ``{kind: {"new": [...], "old": [...]}}`` of per-flight figures."""
    old_pkg = baseline_tree(commit)
    workers = {"new": _Worker(None), "old": _Worker(old_pkg)}
    out = {kind: {"new": [], "old": []} for kind in ("bare", "default")}
    try:
        for w in workers.values():  # warm: kernels loaded, caches filled
            w.fly("default")
            w.fly("bare")
        for _ in range(rounds):
            for kind in ("bare", "default"):
                for who in ("new", "old"):
                    out[kind][who].append(workers[who].fly(kind))
    finally:
        for w in workers.values():
            w.close()
    return out


def report(rounds: int = 8, commit: str = BASELINE) -> dict | None:
    try:
        r = compare(rounds, commit)
    except subprocess.CalledProcessError as e:  # no git history here (a tarball), or the commit unknown
        print(f"\nThe tick against {commit}'s: skipped ({' '.join(map(str, e.cmd))} failed: "
              f"{(e.stderr or b'').decode(errors='replace').strip()[:200]})")
        return None
    print(f"\nThe tick against {commit}'s{' (before issue 31)' if commit == BASELINE else ''}, Example 2, N = 30, LTV; {rounds} rounds, new and old "
          "in turn, ms (median of the rounds' p50 and p99):")
    ratios = {}
    for kind, label in (("bare", "bare RHC"), ("default", "default, with the filter (rhc-sim's)")):
        new, old = r[kind]["new"], r[kind]["old"]
        row = {}
        for q in ("p50", "p99"):
            # the ratio of each round's pair (one phase of the machine), then their median
            row[q] = float(np.median([a[q] / b[q] for a, b in zip(new, old)]))
        ratios[kind] = row
        print(f"  {label:<38} new p50 {np.median([a['p50'] for a in new]):.3f} p99 {np.median([a['p99'] for a in new]):.3f}"
              f" | old p50 {np.median([b['p50'] for b in old]):.3f} p99 {np.median([b['p99'] for b in old]):.3f}"
              f" | new / old: p50 {row['p50']:.2f}, p99 {row['p99']:.2f}")
    if r["default"]["new"]:
        print(f"  the default flight's cost: new {r['default']['new'][0]['cost']:.5f}, old {r['default']['old'][0]['cost']:.5f}")
    return {"rounds": r, "ratios": ratios, "baseline": commit}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--commit", default=BASELINE, help="the old build (default: %(default)s, before issue 31)")
    args = ap.parse_args()
    report(args.rounds, args.commit)
