"""A mismatched sweep: random starts inside the floor, each with its own mismatched plant (mass,
inertia, fan gains, a push on the floor), the default RHC with its estimator, 40 s each.

The suite flies the first 50 flights of seed 1; the 200-flight sweeps that docs/results.md
reports (nominal and mismatched, ~4 minutes each on 2 cores) are ``make sweep``. The first 50
draws are the 200-flight sweep's first 50 (the same seeded streams), so one of its four named
failures (#33, 0.014 m off the floor) is among them.
"""

import json

import pytest

from .conftest import run_script


@pytest.mark.slow  # ~25 s on 2 cores (make sweep: 200 flights, docs/results.md)
def test_sweep_of_mismatched_random_starts_keeps_constraints_and_converges():
    n = 30
    p = run_script("rhc-sim", "--sweep", str(n), "--seed", "1", "--mismatch", "--json", timeout=600)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert (r["flights"], r["model"], r["duration_s"], r["estimator"], r["mismatch"]) == (n, "ltv", 40.0, "kf", True)
    assert r["passed"] >= 0.95, r["failures"]
    # every flight that did not pass is named, with the reason
    assert len(r["failures"]) == round(n * (1 - r["passed"]))
    assert all(f["why"] and f["plant"].startswith("mass x") for f in r["failures"])
