"""Sweeps on a Dask cluster (issue 30): the same per-flight results as the local pool, on a
LocalCluster and on a scheduler and two workers in three network namespaces, one worker killed
mid-sweep."""

import json
import os
import signal
import subprocess
import sys

import pytest

from .conftest import BIN, TIMING_FIELDS, run_script, wait_until
from rhcflight.ground import netns

#: A short sweep (the suite's time): Example 2's random starts, 8 s each.
SWEEP = ("--sweep", "12", "--seed", "3", "--duration", "8")


def _flights(path) -> list[dict]:
    """The per-flight lines of ``--per-flight``, without the wall-clock fields."""
    rows = [json.loads(line) for line in path.read_text().splitlines()]  # in the order they landed
    return sorted(({**r, "summary": {k: v for k, v in r["summary"].items() if k not in TIMING_FIELDS}} for r in rows),
                  key=lambda r: r["index"])


def _sweep(tmp_path, name: str, *args: str) -> tuple[dict, list[dict]]:
    out = tmp_path / f"{name}.jsonl"
    r = run_script("rhc-sim", *SWEEP, "--json", "--per-flight", str(out), *args, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1]), _flights(out)


def test_a_local_dask_cluster_flies_the_flights_of_the_local_pool(tmp_path):
    report_pool, pool = _sweep(tmp_path, "pool", "--jobs", "2")
    report_dask, dask = _sweep(tmp_path, "dask", "--cluster", "local", "--jobs", "2")
    assert [f["index"] for f in pool] == list(range(12)) and pool == dask
    assert {k: v for k, v in report_pool.items() if k != "compute_ms"} == \
        {k: v for k, v in report_dask.items() if k != "compute_ms"}


def test_cluster_options_are_checked_before_any_flight():
    r = run_script("rhc-sim", "--sweep", "4", "--cluster", "tcp://nowhere", timeout=60)
    assert r.returncode == 2 and "--cluster 'tcp://nowhere': expected 'local' or a scheduler's tcp://HOST:PORT" in r.stderr
    r = run_script("rhc-sim", "--sweep", "4", "--cluster", "tcp://127.0.0.1:8786", "--jobs", "2", timeout=60)
    assert r.returncode == 2 and "the cluster's workers are its own" in r.stderr
    r = run_script("rhc-sim", "--cluster", "local", timeout=60)
    assert r.returncode == 2 and "--cluster is a sweep option" in r.stderr


def _namespaces(n: int):
    """``n`` hosts (ground/netns.py), deleted after the test; a skip saying why where they cannot be made."""
    why = netns.unavailable()
    if why is not None:
        pytest.skip(f"no network namespaces here: {why}")
    with netns.Hosts(n) as h:
        yield h


@pytest.fixture
def hosts():
    yield from _namespaces(3)


def test_a_sweep_on_a_scheduler_and_two_workers_in_three_namespaces_survives_a_lost_worker(procs, hosts, tmp_path):
    """Host 0 the scheduler and the client (rhc-sim), hosts 1 and 2 a worker each, on 10.77.0.x
    only: the flights of the local pool; then again with host 2's worker killed (SIGKILL) once
    a few flights are done: every flight still flies, with the same results."""
    _, pool = _sweep(tmp_path, "pool", "--jobs", "2")
    sched = f"tcp://{hosts.addr(0)}:8786"
    scheduler = procs.launcher.start_argv("scheduler", [*hosts.run(0), str(BIN / "dask"), "scheduler", "--host",
                                                        hosts.addr(0), "--port", "8786", "--no-dashboard"])
    scheduler.wait_for("Scheduler at", timeout=60)
    workers = [procs.launcher.start_argv(f"worker{i}", [*hosts.run(i), str(BIN / "dask"), "worker", sched, "--host",
                                                        hosts.addr(i), "--nthreads", "1", "--no-dashboard",
                                                        "--no-nanny"]) for i in (1, 2)]
    for w in workers:
        w.wait_for("Registered to", timeout=60)
    for run in ("both", "one lost"):
        out = tmp_path / f"cluster-{run}.jsonl"
        client = procs.launcher.start_argv(f"client-{run}", [*hosts.run(0), str(BIN / "rhc-sim"), *SWEEP, "--json",
                                                             "--per-flight", str(out), "--cluster", sched])
        if run == "one lost":  # killed once the sweep is under way (its first flights back)
            wait_until(lambda: out.exists() and len(out.read_text().splitlines()) >= 2, 300, "the first flights")
            os.kill(workers[1].pid, signal.SIGKILL)
            landed = len(out.read_text().splitlines())
            assert landed < 12, landed  # killed mid-sweep
        rc, stdout, err = client.finish(timeout=600)
        assert rc == 0, err
        assert _flights(out) == pool, run
        if run == "one lost":
            assert workers[1].wait(timeout=10) == -signal.SIGKILL and workers[0].poll() is None
            scheduler.wait_for("Remove worker", timeout=30)  # the scheduler saw it go, and moved its flights


@pytest.fixture
def five_hosts():
    yield from _namespaces(5)


#: A stranger's Zenoh client in another namespace: no password. Prints OPEN and what it could read
#: and command, or REFUSED and why.
STRANGER = """
import sys, zenoh
from rhcflight.autopilot.bus import session_config
try:
    s = zenoh.open(session_config(mode="client", connect=[sys.argv[1]]))
except Exception as exc:
    print("REFUSED", str(exc)[:200]); sys.exit(0)
status = list(s.get("rhc/0/status", timeout=3.0))
disarm = list(s.get("rhc/0/cmd/disarm", timeout=3.0))
print("OPEN", len(status), len(disarm)); s.close()
"""


def _router_reachable(hosts, frm: int, to: int) -> bool:
    """A TCP connection from host ``frm`` to the router's port in host ``to`` (the network path)."""
    r = subprocess.run([*hosts.run(frm), sys.executable, "-c",
                        f"import socket; socket.create_connection(('{hosts.addr(to)}', 7446), timeout=2).close()"],
                       capture_output=True, timeout=30)
    return r.returncode == 0


def test_a_secure_fleet_in_three_namespaces_aligns_through_a_router_in_a_fourth_survives_its_restart_and_refuses_a_stranger(
        five_hosts, tmp_path):
    """Vehicles 0-2 (each its SITL and autopilot) in hosts 0-2; the router, the fleet's ground
    station and its recorder in host 3; on 10.77.0.x only, every session with a password and the
    router enforcing the roles (``--secure``). The phases line up as on one host (below 0.3 rad
    by t = 30 s); the router is killed once every vehicle is past t = 22 s and started again, and
    alignment resumes; a client in host 4 (the fifth) without a password, which reaches the
    router's port, is not let in."""
    hosts = five_hosts
    f = hosts.fleet_hosts(tmp_path / "hosts.toml", 3, [0, 1, 2])
    fleet = subprocess.Popen([*hosts.run(3), str(BIN / "rhc-ground"), "fleet", "--hosts", str(f), "--graph", "ring",
                              "--duration", "70", "--restart-router", "22", "--secure", "--out",
                              str(tmp_path / "fleet.rrd"), "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        wait_until(lambda: _router_reachable(hosts, 4, 3), 120, "the router's port from host 4")
        probe = subprocess.run([*hosts.run(4), sys.executable, "-c", STRANGER, f"tcp/{hosts.addr(3)}:7446"],
                               capture_output=True, text=True, timeout=120)
        out, err = fleet.communicate(timeout=600)
    finally:
        if fleet.poll() is None:
            fleet.kill()
            fleet.wait(timeout=30)
    assert probe.stdout.startswith("REFUSED"), (probe.stdout, probe.stderr[-500:])
    assert fleet.returncode == 0, err[-2000:]
    s = json.loads(out.strip().splitlines()[-1])
    assert s["zenoh"] == "secure router" and s["hosts"] == 4 and s["kept_constraints"]
    assert set(s["vehicles"]) == {"0", "1", "2"}
    spread = dict((t, v) for t, v in s["phase_spread"])
    assert spread[0.0] > 2.0
    assert min(v for t, v in spread.items() if t <= 30.0) < 0.3, spread  # the bar: below 0.3 rad in 30 s
    killed = [k for k, e in enumerate(s["events"]) if e.startswith("router killed")]
    back = [k for k, e in enumerate(s["events"]) if e.startswith("telemetry through the router again")]
    # (by the events' order: in lockstep the vehicles' clocks differ, the kill's t is the fastest's)
    assert len(killed) == 1 and len(back) == 1 and back[0] > killed[0], s["events"]
    killed = [float(s["events"][killed[0]].split("t=")[1].split(" s")[0])]
    at_kill = spread[float(int(killed[0]))]
    assert s["phase_spread_final"] < min(0.05, 0.5 * at_kill), (at_kill, s["phase_spread_final"])  # it resumed
    for v in s["vehicles"].values():
        assert v["qp_failures"] == 0


def test_a_hosts_file_is_checked_before_anything_starts(tmp_path):
    f = tmp_path / "hosts.toml"
    cases = [
        ('[[vehicle]]\nrun = ["ssh", "a"]\n', '[router] needs listen = "tcp/ADDRESS:PORT"'),
        ('[router]\nlisten = "tcp/10.0.0.9"\n[[vehicle]]\n', "router.listen = 'tcp/10.0.0.9': expected tcp/ADDRESS:PORT"),
        ('[router]\nlisten = "tcp/127.0.0.1:7446"\n[[vehicle]]\nrun = ["ssh", "a"]\n', "is loopback: the other hosts cannot dial it"),
        ('[router]\nlisten = "tcp/10.0.0.9:7446"\n[[vehicle]]\nrun = "ssh a"\n', "vehicle 0.run = 'ssh a': a list of non-empty strings"),
        ('[router]\nlisten = "tcp/10.0.0.9:7446"\n[[vehicle]]\nrun = ["ssh", "a"]\nhost = "a"\n', "vehicle 0: only run = [...] is read"),
        ('[router]\nlisten = "tcp/10.0.0.9:7446"\n', "no [[vehicle]] table"),
        ('[routers]\n', "unknown table routers"),
    ]
    for text, why in cases:
        f.write_text(text)
        r = run_script("rhc-ground", "fleet", "--hosts", str(f), timeout=60)
        assert r.returncode == 2 and why in r.stderr, (text, r.stderr[-300:])
    f.write_text('[router]\nlisten = "tcp/10.0.0.9:7446"\n[[vehicle]]\n[[vehicle]]\n')
    r = run_script("rhc-ground", "fleet", "--hosts", str(f), "--n", "3", timeout=60)
    assert r.returncode == 2 and "--n 3 but --hosts" in r.stderr and "places 2 vehicles" in r.stderr
    r = run_script("rhc-ground", "fleet", "--restart-router", "5", timeout=60)
    assert r.returncode == 2 and "--restart-router needs a router: --router or --hosts" in r.stderr


def test_a_sitl_and_its_autopilot_on_two_hosts_fly_the_flight_of_rhc_sim(procs, hosts, tmp_path, sim):
    """The SITL in host 0, the autopilot in host 1 (``--autopilot-host``, ``--sitl-host``), the sim
    link signed: the lockstep flight of one host, which is rhc-sim's."""
    key = tmp_path / "sim.key"
    key.write_text("ab" * 32)
    key.chmod(0o600)
    common = ("--scenario", "example2", "--duration", "20", "--json", "--signing-key", str(key))
    ap = procs.launcher.start_argv("autopilot", [*hosts.run(1), str(BIN / "rhc-autopilot"), *common, "--no-zenoh",
                                                 "--sitl-host", hosts.addr(0)])
    ap.wait_for("autopilot up", timeout=60)
    sitl = procs.launcher.start_argv("sitl", [*hosts.run(0), str(BIN / "rhc-sitl"), *common,
                                              "--autopilot-host", hosts.addr(1)])
    rc_s, out_s, err_s = sitl.finish(timeout=300)
    rc_a, out_a, err_a = ap.finish(timeout=60)
    assert rc_s == 0 and rc_a == 0, (err_s[-500:], err_a[-500:])
    plant, track = json.loads(out_s.strip().splitlines()[-1]), json.loads(out_a.strip().splitlines()[-1])
    ref = sim("--scenario", "example2", "--duration", "20")
    assert plant["ticks"] == track["ticks"] == ref["ticks"] == 1000
    assert abs(track["cost"] - ref["cost"]) <= 1e-4 and abs(plant["r_min"] - ref["r_min"]) <= 1e-4
    assert track["link"]["foreign"] == 0 and track["qp_failures"] == 0
