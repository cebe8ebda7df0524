"""The compiled linearization against its numpy reference, and the RHC flown on both paths."""

import numpy as np
import pytest

from rhcflight.autopilot.factory import make_controller
from rhcflight.autopilot.kernels import rk4_linearize
from rhcflight.autopilot.prediction import rk4_step
from rhcflight.autopilot.rhc import RhcTuning
from rhcflight.autopilot.scenario import ScenarioSpec, example2
from rhcflight.autopilot.vehicle import MVWT
from rhcflight.ground.harness import run_spec


@pytest.mark.parametrize("bias", [None, np.array([0.03, -0.01, 0.2])])
def test_compiled_rk4_step_equals_the_numpy_reference(bias):
    rng = np.random.default_rng(3)
    N = 40
    Z = np.column_stack([rng.uniform(0.5, 3.0, N), rng.uniform(-4, 4, N), rng.uniform(-4, 4, N),
                         rng.normal(0, 1, N), rng.normal(0, 1, N), rng.normal(0, 2, N)])
    U = rng.uniform(0.0, 5.0, (N, 2))
    ref = rk4_step(Z, U, 0.1, MVWT, bias)
    got = rk4_linearize(Z, U, 0.1, MVWT, bias)
    for a, b in zip(got, ref):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_bad_shapes_are_refused_naming_them():
    with pytest.raises(ValueError, match=r"\(3, 5\)"):
        rk4_linearize(np.zeros((3, 5)), np.zeros((3, 2)), 0.1, MVWT)


def test_kernels_setting_is_checked():
    with pytest.raises(ValueError, match="kernels='fortran'"):
        RhcTuning(kernels="fortran")


def test_example2_flies_the_same_on_the_compiled_and_the_reference_path():
    spec = ScenarioSpec(example2())
    fast, _, _ = run_spec(spec)
    ref, _, _ = run_spec(spec, controller=make_controller(spec.scenario.circle, spec.settings,
                                                          RhcTuning(kernels="numpy")))
    assert fast["converged_s"] == ref["converged_s"]
    assert fast["cost"] == pytest.approx(ref["cost"], rel=1e-9)
    assert fast["r_min"] == pytest.approx(ref["r_min"], abs=1e-9)
