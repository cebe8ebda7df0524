"""The 200-flight sweep: random starts inside the floor, each with its own mismatched plant (mass,
inertia, fan gains, a push on the floor), the default RHC with its estimator, 40 s each. (The
nominal sweep, the same starts on the model's own plant, is measured in docs/results.md: one
200-flight sweep in the suite keeps it within its time.)"""

import json

import pytest

from .conftest import run_script


@pytest.mark.slow  # ~4 minutes on 2 cores: half of the suite's time
def test_sweep_200_mismatched_random_starts_keep_constraints_and_converge():
    p = run_script("rhc-sim", "--sweep", "200", "--seed", "1", "--mismatch", "--json", timeout=900)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert (r["flights"], r["model"], r["duration_s"], r["estimator"], r["mismatch"]) == (200, "ltv", 40.0, "kf", True)
    assert r["passed"] >= 0.95, r["failures"]
    # every flight that did not pass is named, with the reason
    assert len(r["failures"]) == round(200 * (1 - r["passed"]))
    assert all(f["why"] and f["plant"].startswith("mass x") for f in r["failures"])
