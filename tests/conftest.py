"""Shared helpers: run the project's console scripts as real processes."""

import json
import os
import subprocess
import sys
from pathlib import Path

import inspect

# MAVLink 2 for this process's own clients, as the processes speak it (common/contract.py): set
# before any test module imports pymavlink, which picks its dialect once, at import; a module run
# alone would otherwise get MAVLink 1 (no signing), the whole suite MAVLink 2
os.environ.setdefault("MAVLINK20", "1")

import pytest

from rhcflight.ground.launch import Launcher, Process

BIN = Path(sys.executable).parent


def run_script(name: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run a console script of this venv; the child is waited for (and killed on timeout)."""
    exe = BIN / name
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONHASHSEED": "0"})


def summary_of(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture
def sim():
    def _run(*args, timeout=300):
        return summary_of(run_script("rhc-sim", *args, "--json", timeout=timeout))
    return _run


class Procs:
    """Processes a test starts (``ground.launch``); every one is ended by its PID when the test ends."""

    def __init__(self):
        self.launcher = Launcher(env={**os.environ, "PYTHONHASHSEED": "0"})

    def start(self, name: str, *args: str) -> Process:
        return self.launcher.start(name, *args)

    def finish(self, p: Process, timeout: float = 120) -> tuple[int, str, str]:
        return p.finish(timeout)

    def close(self) -> None:
        self.launcher.close()


#: Vehicle instances handed out to the tests: each test's own, never reused in a run. Kept out:
#: 0-4 (instance 0 is the user's default; a fleet's launcher takes 0..N-1 by design) and 97
#: (tests/faults/test_isolation.py names it).
_FREE_INSTANCES = [i for i in range(5, 100) if i != 97]


def _claim_instance(shared: Path) -> int:
    """The next instance no test of this run has used: claimed by creating its file in the run's
    ``shared`` folder (``O_EXCL``: exactly one pytest-xdist worker creates it; ``make test`` runs two)."""
    folder = shared / "instances"
    folder.mkdir(exist_ok=True)
    for i in _FREE_INSTANCES:
        try:
            os.close(os.open(folder / str(i), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            continue
        return i
    raise RuntimeError(f"every test instance ({len(_FREE_INSTANCES)}) is taken in this run")


@pytest.fixture
def new_instance(tmp_path_factory):
    """``new_instance()`` -> a vehicle instance no other test of this run has used (5..99 but 97);
    its ports come from :mod:`rhcflight.common.link` (``sim_port``, ``gcs_port``)."""
    # the run's folder: a worker's base temp is its own folder in it (pytest keeps the last 3 runs)
    base = tmp_path_factory.getbasetemp()
    shared = base.parent if "PYTEST_XDIST_WORKER" in os.environ else base
    return lambda: _claim_instance(shared)


@pytest.fixture
def procs():
    ps = Procs()
    try:
        yield ps
    finally:
        ps.close()


def wait_until(predicate, timeout: float, what: str, every: float = 0.02):
    """Poll ``predicate()`` every ``every`` s until it returns something true (returned), or fail
    naming ``what`` after ``timeout`` s: a condition waited for, never a fixed sleep."""
    import time

    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout:g} s")
        time.sleep(every)


def wait_message(conn, pred, timeout: float = 10.0):
    """The first MAVLink message on ``conn`` (pymavlink) that satisfies ``pred``, or fail after
    ``timeout`` s."""
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.5)
        if m is not None and pred(m):
            return m
    pytest.fail("expected message never came")


def last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


#: Summary fields that depend on wall-clock timing (everything else is deterministic in lockstep):
#: the link counters include resends and the GCS telemetry, which runs on the wall clock.
TIMING_FIELDS = {"compute_ms", "wall_s", "deadline_misses", "link", "gcs_link", "ground_service", "jitter_ms", "round_trip_ms",
                 "max_rss_mb"}


def physical(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMING_FIELDS}


def start_pair(procs, instance, *common, ap=(), sitl=()):
    """An autopilot and its SITL of one instance flying the same ``common`` options: the autopilot
    first, up before the SITL starts; in real time, returned once the SITL's clock runs."""
    a = procs.start("rhc-autopilot", *common, "--instance", str(instance), *ap)
    a.wait_for("autopilot up", timeout=60)
    s = procs.start("rhc-sitl", *common, "--instance", str(instance), *sitl)
    if "--realtime" in common:
        s.wait_for("real time starts", timeout=60)
    return a, s


def collect(procs, ap, sitl) -> tuple[dict, dict]:
    """Both processes end by themselves (``--duration``), both exit 0: their summaries."""
    rc_s, out_s, err_s = procs.finish(sitl)
    rc_a, out_a, err_a = procs.finish(ap)
    assert rc_s == 0, err_s
    assert rc_a == 0, err_a
    return last_json(out_s), last_json(out_a)


def finish_pair(procs, ap, sitl, timeout: float = 300) -> tuple[dict, dict]:
    """The SITL ends at its own --duration; the autopilot is then stopped by SIGTERM."""
    import signal

    rc_s, out_s, err_s = procs.finish(sitl, timeout=timeout)
    assert rc_s == 0, err_s
    ap.send_signal(signal.SIGTERM)
    rc_a, out_a, err_a = procs.finish(ap)
    assert rc_a == 0, err_a
    return last_json(out_s), last_json(out_a)


#: Test modules whose tests hold fixed ports beside their instances' (a fleet's 0..N-1 and its one
#: GCS port 14550, a Dask scheduler's 8786, network namespaces): one pytest-xdist group, so that
#: no two of them run at once.
_FIXED_PORT_MODULES = {"test_fleet", "test_gcs_clients", "test_cluster"}


def pytest_collection_modifyitems(config, items):
    """Mark ``process`` every test that starts a real process (the process fixtures, run_script or
    subprocess in its body): ``make check`` leaves them out, ``make test`` runs everything.

    Each test is also put in its module's pytest-xdist group (``--dist loadgroup``: a module's
    tests run in order on one worker, as they were written to), the modules of fixed ports in one."""
    for item in items:
        fn = getattr(item, "function", None)
        src = inspect.getsource(fn) if fn is not None else ""
        if {"procs", "sim"} & set(item.fixturenames) or "run_script(" in src or "subprocess" in src:
            item.add_marker(pytest.mark.process)
        module = item.module.__name__.rsplit(".", 1)[-1] if item.module is not None else item.nodeid
        item.add_marker(pytest.mark.xdist_group("fixed-ports" if module in _FIXED_PORT_MODULES else module))
