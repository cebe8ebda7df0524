"""LQR closed loop against the true (Cartesian) plant: the paper's Examples 1 and 2 via rhc-sim."""

from rhcflight.common.summary import SUMMARY_FIELDS


def test_example1_lqr_tracks_inside_the_floor(sim):
    s = sim("--controller", "lqr", "--scenario", "example1")
    assert list(s) == list(SUMMARY_FIELDS)
    assert s["ticks"] == 1500
    assert s["radius_violation_m"] == 0.0
    assert s["raw_saturation_s"] == 0.0
    assert s["force_violation_n"] == 0.0
    assert s["converged_s"] is not None and s["converged_s"] <= 20.0
    assert s["compute_ms"]["p50"] > 0.0
    assert s["qp_failures"] == 0


def test_example2_lqr_cuts_through_the_obstacle(sim):
    """The paper's failure: the clipped LQR violates r >= R_min and saturates for over 1 s."""
    s = sim("--controller", "lqr", "--scenario", "example2")
    assert s["r_min"] < 0.5
    assert s["radius_violation_m"] > 0.3
    assert s["raw_saturation_s"] > 1.0
    # the fans clip: applied forces never leave [0, Fmax]
    assert s["force_violation_n"] == 0.0
    assert s["force_min_n"] == 0.0 and s["force_max_n"] == 5.0


def test_lqr_flight_is_deterministic(sim):
    a = sim("--controller", "lqr", "--scenario", "example2", "--duration", "5")
    b = sim("--controller", "lqr", "--scenario", "example2", "--duration", "5")
    timing = {"compute_ms", "wall_s", "deadline_misses"}
    assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}


def test_options_change_the_flight(sim):
    s = sim("--controller", "lqr", "--scenario", "example1", "--rho", "1.5", "--xi", "-0.6", "--duration", "4",
            "--z0", "1.6,0.1,-1.0,0,0,0")
    assert s["ticks"] == 200
    # the flight starts at r = 1.6 m and stays near the 1.5 m circle (default: 3 m, circle 2 m)
    assert 1.3 < s["r_min"] < 1.6 and s["r_max"] < 1.8
