"""Sweeps on a Dask cluster (issue 30): the same per-flight results as the local pool, on a
LocalCluster and on a scheduler and two workers in three network namespaces, one worker killed
mid-sweep."""

import json
import os
import signal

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


@pytest.fixture
def hosts():
    why = netns.unavailable()
    if why is not None:
        pytest.skip(f"no network namespaces here: {why}")
    with netns.Hosts(3) as h:
        yield h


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
