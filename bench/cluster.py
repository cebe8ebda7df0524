"""``make cluster``: a sweep on a Dask cluster across network namespaces (docs/scaling.md, issue 30).

A scheduler and the client (``rhc-sim --sweep ... --cluster``) in host 0, a worker (one thread)
in each of hosts 1 and 2, on 10.77.0.x only (rhcflight/ground/netns.py; root). The sweep is flown
with one worker, then with two, alternately (``--rounds`` each), and by the local pool
(``--jobs 2``): the wall time of each, the speed-up, and whether every flight's summary (less its
wall-clock fields) is the local pool's. The scheduler's traffic to the workers is counted on
host 0's interface (bytes per flight).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rhcflight.ground import netns
from rhcflight.ground.launch import Launcher

BIN = Path(sys.executable).parent
#: Summary fields that depend on the wall clock (tests/conftest.py's TIMING_FIELDS).
TIMING = {"compute_ms", "wall_s", "deadline_misses", "link", "gcs_link", "ground_service", "jitter_ms",
          "round_trip_ms", "max_rss_mb"}


def flights(path: Path) -> dict:
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    return {r["index"]: {k: v for k, v in r["summary"].items() if k not in TIMING} for r in rows}


def rx_tx(hosts, i: int) -> tuple[int, int]:
    out = subprocess.run([*hosts.run(i), "cat", "/sys/class/net/eth0/statistics/rx_bytes",
                          "/sys/class/net/eth0/statistics/tx_bytes"], capture_output=True, text=True, check=True)
    rx, tx = out.stdout.split()
    return int(rx), int(tx)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", type=int, default=24)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--fleet-duration", type=float, default=30.0, help="the real-time fleet's flight, s (0: none)")
    args = ap.parse_args(argv)
    why = netns.unavailable()
    if why is not None:
        print(f"make cluster: no network namespaces here: {why}", file=sys.stderr)
        return 2
    sweep = ["--sweep", str(args.sweep), "--seed", "2", "--duration", f"{args.duration:g}", "--json"]
    tmp = Path(tempfile.mkdtemp(prefix="rhc-cluster-"))
    ref = tmp / "pool.jsonl"
    subprocess.run([str(BIN / "rhc-sim"), *sweep, "--jobs", "2", "--per-flight", str(ref)], check=True,
                   capture_output=True)
    times: dict[int, list[float]] = {1: [], 2: []}
    same, traffic = True, []
    with netns.Hosts(3) as hosts, Launcher() as launch:
        sched = f"tcp://{hosts.addr(0)}:8786"
        launch.start_argv("scheduler", [*hosts.run(0), str(BIN / "dask"), "scheduler", "--host", hosts.addr(0),
                                        "--port", "8786", "--no-dashboard"]).wait_for("Scheduler at", timeout=60)

        def worker(i):
            return launch.start_argv(f"worker{i}", [*hosts.run(i), str(BIN / "dask"), "worker", sched, "--host",
                                                    hosts.addr(i), "--nthreads", "1", "--no-dashboard",
                                                    "--no-nanny"])

        w1 = worker(1)
        w1.wait_for("Registered to", timeout=60)
        w2 = None
        for k in range(args.rounds):
            for n in (1, 2):
                if n == 2 and w2 is None:
                    w2 = worker(2)
                    w2.wait_for("Registered to", timeout=60)
                elif n == 1 and w2 is not None:
                    w2.stop()
                    w2 = None
                    time.sleep(1.0)  # the scheduler removes it
                out = tmp / f"cluster{n}_{k}.jsonl"
                before = rx_tx(hosts, 0)
                t0 = time.monotonic()
                subprocess.run([*hosts.run(0), str(BIN / "rhc-sim"), *sweep, "--cluster", sched, "--per-flight",
                                str(out)], check=True, capture_output=True)
                times[n].append(time.monotonic() - t0)
                after = rx_tx(hosts, 0)
                traffic.append((after[0] - before[0] + after[1] - before[1]) / args.sweep)
                same = same and flights(out) == flights(ref)
    fleet = fleet_row(args.fleet_duration) if args.fleet_duration > 0 else None
    m1, m2 = statistics.median(times[1]), statistics.median(times[2])
    print(f"sweep {args.sweep} x {args.duration:g} s, scheduler + client in host 0, workers in hosts 1-2 (netns):")
    print(f"  1 worker: {', '.join(f'{t:.1f}' for t in times[1])} s; 2 workers: {', '.join(f'{t:.1f}' for t in times[2])} s "
          f"(alternated); speed-up {m1 / m2:.2f}x (medians)")
    print(f"  host 0's traffic per flight (in + out, every round): {min(traffic) / 1e3:.1f}-{max(traffic) / 1e3:.1f} kB")
    print(f"  every flight's summary that of the local pool (--jobs 2): {same}")
    if fleet is not None:
        print(fleet)
    return 0 if same else 1


def fleet_row(duration: float) -> str:
    """``rhc-ground fleet --hosts`` in real time: 3 vehicles in hosts 0-2, the router, the ground
    station and the recorder in host 3; the bytes through host 3's interface (vehicles <-> router:
    the ground sessions reach the router on that host's own loopback) per vehicle and second."""
    with tempfile.TemporaryDirectory() as d, netns.Hosts(4) as hosts:
        f = hosts.fleet_hosts(Path(d) / "hosts.toml", 3, range(3))
        before = rx_tx(hosts, 3)
        r = subprocess.run([*hosts.run(3), str(BIN / "rhc-ground"), "fleet", "--hosts", str(f), "--realtime",
                            "--duration", f"{duration:g}", "--out", str(Path(d) / "fleet.rrd"), "--json"],
                           capture_output=True, text=True, timeout=600)
        after = rx_tx(hosts, 3)
    if r.returncode != 0:
        return f"fleet: failed: {r.stderr[-500:]}"
    s = json.loads(r.stdout.strip().splitlines()[-1])
    rx, tx = after[0] - before[0], after[1] - before[1]
    below = next((t for t, v in s["phase_spread"] if v < 0.3), None)
    return (f"fleet of 3 in hosts 0-2, router in host 3, real time, {duration:g} s: through the router "
            f"{(rx + tx) / 3 / duration / 1e3:.1f} kB/s per vehicle (in {rx / 3 / duration / 1e3:.1f}, out "
            f"{tx / 3 / duration / 1e3:.1f}; the whole flight, start-up included); phase spread below 0.3 rad "
            f"from t = {below} s, final {s['phase_spread_final']:.4f} rad")


if __name__ == "__main__":
    sys.exit(main())
