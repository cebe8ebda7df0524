"""The summary's streaming statistics: tick by tick they give what the whole flight at once gives."""

import math

import numpy as np
import pytest

from rhcflight.common.scenario import ControllerSettings, example2
from rhcflight.common.summary import PlantStats, QuantileSketch, TrackingStats, plant_fields, tracking_errors, tracking_fields
from rhcflight.ground.harness import fly


@pytest.fixture(scope="module")
def flight():
    st = ControllerSettings(controller="lqr")  # saturates and leaves the floor: every field moves
    return fly(example2(), st), st


def test_tick_by_tick_equals_the_whole_flight(flight):
    log, st = flight
    Q, R = st.Q, st.R
    whole = tracking_fields(log.t, log.Z, log.forces_raw, log.circles, Q, R, st.tick_s, log.compute_s)
    stats = TrackingStats(Q, R, st.tick_s, 5.0)
    for k in range(len(log.t)):  # the autopilot's path: one tick at a time, chunks of CHUNK inside
        stats.add_tick(log.t[k], log.Z[k], log.forces_raw[k], log.circles[k], log.compute_s[k])
    assert stats.ticks == len(log.t) > 2 * TrackingStats.CHUNK
    one = stats.fields()
    # and the chunk API fed one tick at a time
    single = TrackingStats(Q, R, st.tick_s, 5.0)
    E, trims = tracking_errors(log.Z, log.circles, log.t)
    for k in range(len(log.t)):
        single.add(log.t[k:k + 1], E[k], log.forces_raw[k], trims[k], log.compute_s[k])
    assert single.fields()["cost"] == pytest.approx(whole["cost"], rel=1e-12)
    for key in ("raw_saturation_s", "converged_s", "final_error"):
        assert one[key] == whole[key], key
    assert one["cost"] == pytest.approx(whole["cost"], rel=1e-12)
    assert whole["raw_saturation_s"] > 1.0 and whole["converged_s"] > 10.0
    plant = PlantStats(example2().params)
    n_sub = 20
    plant.add_states(log.X_steps[0])
    for k in range(len(log.t)):
        plant.add_forces(log.forces_applied[k])
        plant.add_states(log.X_steps[1 + k * n_sub: 1 + (k + 1) * n_sub])
    assert plant.fields() == plant_fields(log.X_steps, log.forces_applied, example2().params)
    assert plant.fields()["radius_violation_m"] > 0.4


@pytest.mark.parametrize("errors, expected", [
    ([0.5, 0.05, 0.05], 0.02), ([0.05, 0.05], 0.0), ([0.05, 0.5], None), ([], None), ([0.5, 0.05, 0.5, 0.05], 0.06),
])
def test_converged_is_the_start_of_the_last_stretch_below_the_tolerance(errors, expected):
    s = TrackingStats(np.eye(6), np.eye(2), 0.02, 5.0)
    for k, e in enumerate(errors):
        s.add([0.02 * k], [e, 0, 0, 0, 0, 0], [1.0, 1.0], [1.0, 1.0], 1e-4)
    got = s.fields()["converged_s"]
    assert got == (pytest.approx(expected) if expected is not None else None)


def test_quantile_sketch_is_within_its_stated_error():
    rng = np.random.default_rng(3)
    x = rng.lognormal(np.log(5e-4), 0.6, 100_000)
    q = QuantileSketch()
    for chunk in np.array_split(x, 100):
        q.add(chunk)
    for p in (50, 90, 99):
        exact = np.percentile(x, p)
        assert abs(q.percentile(p) - exact) <= 0.012 * exact, p
    assert q.max == x.max() and q.count == x.size
    assert math.isnan(QuantileSketch().percentile(50))
    assert QuantileSketch().stats_ms() == {"p50": 0.0, "p99": 0.0, "max": 0.0}


def test_a_process_reports_its_own_peak_memory_not_its_parents():
    """``max_rss_mb`` is the process's own peak (VmHWM): Linux carries ``ru_maxrss`` over execve, so
    children of a large parent (``make bench`` after its oracle runs) all printed the parent's."""
    import subprocess
    import sys

    import numpy as np

    big = np.ones(50_000_000)  # 400 MB touched in this (parent) process
    p = subprocess.run([sys.executable, "-c", "from rhcflight.common.options import peak_rss_mb; print(peak_rss_mb())"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert 5.0 < float(p.stdout) < 200.0 and big.sum() == 50_000_000
