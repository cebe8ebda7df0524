"""rhc-sim as a real process: the paper's Example 2, the LTI model's honest failure, figures."""

import json

import numpy as np
import pytest

from .conftest import run_script, summary_of


def test_example2_rhc_ltv_keeps_every_constraint_and_tracks(sim):
    s = sim("--scenario", "example2")  # defaults: rhc, ltv, T = 3 s, dt 0.1 s, 50 Hz, 30 s
    assert (s["controller"], s["model"], s["duration_s"], s["ticks"]) == ("rhc", "ltv", 30.0, 1500)
    assert s["radius_violation_m"] <= 1e-3
    assert s["force_violation_n"] <= 1e-6
    # within 5% of the whole-window optimum's 70.57 (rhc-optimum; tests/test_optimum.py)
    assert s["cost"] <= 74.1
    assert s["converged_s"] is not None and s["converged_s"] <= 15.5
    assert s["final_error"] < 0.02
    assert s["qp_failures"] == 0
    # and it beats the clipped LQR on the LQR's own cost
    lqr = sim("--scenario", "example2", "--controller", "lqr")
    assert s["cost"] < lqr["cost"]


def test_example2_lti_model_is_not_enough(sim):
    """The paper's LTI specification, as a plain linear MPC, does not hold the floor here:
    docs/results.md reports it; this test keeps that statement true."""
    s = sim("--scenario", "example2", "--model", "lti")
    assert s["model"] == "lti"
    assert s["radius_violation_m"] > 0.1


def test_plot_writes_the_papers_figures(tmp_path):
    p = run_script("rhc-sim", "--scenario", "example1", "--controller", "lqr", "--duration", "6",
                   "--plot", str(tmp_path), "--json")
    summary_of(p)
    for name in ("example1_lqr_state.png", "example1_lqr_floor.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_scenario_file_flies(tmp_path, sim):
    f = tmp_path / "wide.toml"
    f.write_text(
        'name = "wide"\nduration_s = 4.0\n[circle]\nrho = 2.5\nxi = 0.5\n'
        '[initial]\nz0 = [2.4, 0.0, 1.9, 0.0, 0.0, 0.0]\n[controller]\ncontroller = "lqr"\n'
        '[plant]\nmass_scale = 1.1\n'
    )
    s = sim("--scenario", str(f))
    assert (s["scenario"], s["controller"], s["ticks"]) == ("wide", "lqr", 200)
    assert 2.2 < s["r_min"] < 2.6
    # command-line options override the file
    s2 = sim("--scenario", str(f), "--controller", "rhc", "--duration", "2")
    assert (s2["controller"], s2["ticks"]) == ("rhc", 100)


def test_small_sweep_is_reproducible():
    args = ("rhc-sim", "--sweep", "4", "--seed", "3", "--duration", "6", "--jobs", "2", "--json")
    a = json.loads(run_script(*args).stdout.strip().splitlines()[-1])
    b = json.loads(run_script(*args).stdout.strip().splitlines()[-1])
    # everything but the wall-clock compute times is reproducible
    c = a["compute_ms"]
    assert set(c) == {"p50_median", "p99_max", "max", "max_flight", "max_tick_cpu", "cpu_max", "cpu_max_flight",
                      "cpu_max_by_flight", "cpu_over_3ms", "over_3ms", "cold_max"}
    # each flight's slowest tick in CPU time (where bench/solvers.hard_tick_max looks), the largest the sweep's
    assert len(c["cpu_max_by_flight"]) == 4 and max(c["cpu_max_by_flight"]) == c["cpu_max"]
    assert c["cpu_max_by_flight"][c["cpu_max_flight"]] == c["cpu_max"]
    # the slowest tick's CPU time is that tick's, within the clocks' resolution of its wall time
    assert 0.0 < c["max_tick_cpu"] <= min(c["max"], c["cpu_max"]) + 0.05
    a.pop("compute_ms"), b.pop("compute_ms")
    assert a["flights"] == 4 and a == b
    assert 0.0 <= a["passed"] <= a["kept_constraints"] <= 1.0
    assert len(a["failures"]) == round(4 * (1 - a["passed"]))


def test_a_sweep_where_no_flight_converges_still_reports():
    """6 s flights do not converge: the text report says so (it raised on the missing median)."""
    p = run_script("rhc-sim", "--sweep", "2", "--seed", "3", "--duration", "6", "--jobs", "1")
    assert p.returncode == 0, p.stderr
    assert "converged:             0.0%" in p.stdout and "converged_s p50 / max: none converged" in p.stdout


def test_trace_has_one_row_per_tick(tmp_path):
    f = tmp_path / "flight.csv"
    p = run_script("rhc-sim", "--scenario", "example2", "--duration", "4", "--trace", str(f), "--json")
    s = summary_of(p)
    lines = f.read_text().splitlines()
    assert lines[0] == "t,x,y,theta,r,beta,Fs,Fp,error"
    rows = np.loadtxt(f, delimiter=",", skiprows=1)
    assert rows.shape == (s["ticks"], 9)
    np.testing.assert_allclose(rows[:, 0], 0.02 * np.arange(200), atol=1e-9)
    np.testing.assert_allclose(rows[:, 4], np.hypot(rows[:, 1], rows[:, 2]), rtol=1e-8)
    assert rows[0, 4] == 1.0 and rows[0, 5] == pytest.approx(-3 * np.pi / 4)
    assert rows[-1, 8] == pytest.approx(s["final_error"], rel=1e-8)
    assert rows[:, 6:8].min() >= 0.0 and rows[:, 6:8].max() <= 5.0


def test_paper_scheme_from_the_command_line_and_a_file(tmp_path):
    """--paper = continuous angle errors + a plan every 1 s + force continuity, in rhc-sim and in a
    scenario file: Example 2 rides the inner boundary (the paper's Fig. 10) and tracks after
    roughly 15 s; the forces change only at plan steps and never jump at an update."""
    f = tmp_path / "trace.csv"
    s = summary_of(run_script("rhc-sim", "--scenario", "example2", "--paper", "--trace", str(f), "--json"))
    assert s["radius_violation_m"] <= 1e-3 and s["force_violation_n"] <= 1e-6 and s["qp_failures"] == 0
    assert s["converged_s"] is not None and s["converged_s"] <= 14.6
    rows = np.loadtxt(f, delimiter=",", skiprows=1)
    t, r = rows[:, 0], rows[:, 4]
    assert 0.02 * np.count_nonzero((t < 10.0) & (r < 0.85)) >= 2.5  # on the lower boundary
    F = rows[:, 6:8]
    jumps = np.abs(np.diff(F, axis=0)).max(axis=1)
    assert jumps[np.arange(49, len(jumps), 50)].max() <= 1e-6  # into ticks 50, 100, ...: the updates
    changed = np.nonzero(jumps > 1e-6)[0] + 1
    assert np.all(changed % 5 == 0)
    toml = tmp_path / "paper.toml"
    toml.write_text('[controller]\npaper = true\n')
    s_file = summary_of(run_script("rhc-sim", "--scenario", str(toml), "--json"))
    assert s_file["cost"] == s["cost"]
