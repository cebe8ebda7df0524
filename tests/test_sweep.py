"""The 200-flight sweep of the RHC issue: random starts inside the floor, LTV, 40 s each."""

import json

import pytest

from .conftest import run_script


@pytest.mark.slow  # ~3 minutes on 2 cores: half of the suite's time
def test_sweep_200_random_starts_keep_constraints_and_converge():
    p = run_script("rhc-sim", "--sweep", "200", "--seed", "1", "--json", timeout=900)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert (r["flights"], r["model"], r["duration_s"]) == (200, "ltv", 40.0)
    assert r["passed"] >= 0.95, r["failures"]
    # every flight that did not pass is named, with the reason
    assert len(r["failures"]) == round(200 * (1 - r["passed"]))
    assert all(f["why"] for f in r["failures"])
