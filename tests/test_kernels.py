"""The compiled linearization against its numpy reference, and the RHC flown on both paths."""

import dataclasses

import numpy as np
import pytest

from rhcflight.autopilot.kernels import linearize_nodes
from rhcflight.autopilot.prediction import rk4_rollout, rk4_step
from rhcflight.common.settings import RhcTuning
from rhcflight.common.scenario import ScenarioSpec, example2
from rhcflight.common.vehicle import MVWT
from rhcflight.ground.harness import run_spec


@pytest.mark.parametrize("bias", [None, np.array([0.03, -0.01, 0.2])])
def test_compiled_rk4_step_equals_the_numpy_reference(bias):
    rng = np.random.default_rng(3)
    N = 40
    Z = np.column_stack([rng.uniform(0.5, 3.0, N), rng.uniform(-4, 4, N), rng.uniform(-4, 4, N),
                         rng.normal(0, 1, N), rng.normal(0, 1, N), rng.normal(0, 2, N)])
    U = rng.uniform(0.0, 5.0, (N, 2))
    ref = rk4_step(Z, U, 0.1, MVWT, bias)
    # the compiled linearization about the nodes themselves (reference = nominal): its defects are
    # the step's Z_next less the next node, less B (U - Ur)
    Zbar, Ur = np.vstack([Z, Z[-1]]), np.array([2.0, 2.5])
    Ad, Bd, c = linearize_nodes(Zbar, U, Zbar, Ur, 0.1, MVWT, bias)
    got = (c + Zbar[1:] + np.einsum("kij,kj->ki", Bd, U - Ur), Ad, Bd)
    for a, b in zip(got, ref):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("bias", [None, np.array([0.03, -0.01, 0.2])])
def test_compiled_node_linearization_equals_the_numpy_reference(bias):
    """The RHC's LTV model with its defects, nodes below the floor radius included (clamped)."""
    from rhcflight.autopilot import kernels, prediction

    rng = np.random.default_rng(11)
    N = 30
    Zbar = np.column_stack([rng.uniform(0.1, 3.0, N + 1), rng.uniform(-4, 4, N + 1), rng.uniform(-4, 4, N + 1),
                            rng.normal(0, 1, N + 1), rng.normal(0, 1, N + 1), rng.normal(0, 2, N + 1)])
    Zr = Zbar + rng.normal(0, 0.2, (N + 1, 6))
    U, Ur = rng.uniform(0.0, 5.0, (N, 2)), rng.uniform(1.0, 3.0, 2)
    ref = prediction.linearize_nodes(Zbar, U, Zr, Ur, 0.1, MVWT, bias, r_floor=0.4)
    got = kernels.linearize_nodes(Zbar, U, Zr, Ur, 0.1, MVWT, bias, r_floor=0.4)
    for a, b in zip(got, ref):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match=r"\(30, 6\)"):
        kernels.linearize_nodes(Zbar[:N], U, Zr, Ur, 0.1, MVWT)


def test_compiled_condensing_and_costates_equal_the_numpy_reference():
    """The hard ticks' condensing (G, h) and the equality multipliers' backward recursion."""
    from rhcflight.autopilot import condensed, kernels

    rng = np.random.default_rng(13)
    N = 30
    Ad = np.eye(6) + 0.1 * rng.normal(size=(N, 6, 6))
    Bd, c, e0 = rng.normal(size=(N, 6, 2)), rng.normal(size=(N, 6)), rng.normal(size=6)
    for a, b in zip(kernels.condense(Ad, Bd, c, e0), condensed.condense(Ad, Bd, c, e0)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    d, phi = rng.normal(size=(N + 1, 6)), rng.normal(size=(N, 6))
    M = rng.normal(size=(6, 6))
    P_T = np.eye(6) + 0.1 * rng.normal(size=(6, 6))
    for Qd in (np.diag(rng.uniform(0, 2, 6)), M @ M.T):  # diagonal, and whole (a cost from a gain K)
        for a, b in zip(kernels.costates(Ad, d, Qd, P_T, phi), condensed.costates(Ad, d, Qd, P_T, phi)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("bias", [None, np.array([0.03, -0.01, 0.2])])
def test_compiled_rollout_is_the_numpy_reference_bit_for_bit(bias):
    """The scouting's rollouts (11 plans from one start, and one plan) and the cold start's, the
    floor kept: the same bits as :func:`~rhcflight.autopilot.prediction.rk4_rollout`."""
    from rhcflight.autopilot import kernels

    rng = np.random.default_rng(5)
    Z0 = np.column_stack([rng.uniform(0.5, 3.0, 11), rng.normal(0, 3, (11, 5))])
    Z0[0, 3] = -30.0  # into the floor: r held at r_floor from the first step
    U = rng.uniform(0.0, 5.0, (11, 30, 2))
    for z, u in ((Z0, U), (Z0[0], U), (Z0[3], U[3]), (Z0, U[:, :1])):
        want = rk4_rollout(z, u, 0.1, MVWT, 0.4, bias)
        got = kernels.rk4_rollout(z, u, 0.1, MVWT, 0.4, bias)
        assert got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    assert (kernels.rk4_rollout(Z0[0], U[0], 0.1, MVWT, 0.4)[1:, 0] == 0.4).any()
    with pytest.raises(ValueError, match=r"Z0 \(3, 6\)"):
        kernels.rk4_rollout(Z0[:3], U, 0.1, MVWT)


def test_bad_shapes_are_refused_naming_them():
    with pytest.raises(ValueError, match=r"\(4, 5\)"):
        linearize_nodes(np.zeros((4, 5)), np.zeros((3, 2)), np.zeros((4, 6)), np.zeros(2), 0.1, MVWT)


def test_kernels_setting_is_checked():
    with pytest.raises(ValueError, match="kernels='fortran'"):
        RhcTuning(kernels="fortran")


def test_example2_flies_the_same_on_the_compiled_and_the_reference_path():
    spec = ScenarioSpec(example2())
    fast, _, _ = run_spec(spec)
    numpy_path = dataclasses.replace(spec.settings, tuning=RhcTuning(kernels="numpy"))
    ref, _, _ = run_spec(dataclasses.replace(spec, settings=numpy_path))
    assert fast["converged_s"] == ref["converged_s"]
    assert fast["cost"] == pytest.approx(ref["cost"], rel=1e-9)
    assert fast["r_min"] == pytest.approx(ref["r_min"], abs=1e-9)


@pytest.mark.parametrize("joint", [False, True], ids=["additive", "fan-gains"])
def test_compiled_kalman_step_and_update_equal_the_numpy_reference(joint):
    """The estimator's covariance step on random states and covariances, and 300 updates of a
    filter run on both paths, agree to 1e-9: the additive filter (11 states) and the joint one
    with the fans' gains (13, autopilot/fan_kf.py)."""
    from rhcflight.autopilot.estimator import DisturbanceKF, ForceHistory
    from rhcflight.autopilot.fan_kf import FanGainKF
    from rhcflight.autopilot.kernels import kf_step
    from rhcflight.common.scenario import EstimatorSettings

    rng = np.random.default_rng(5)
    est = EstimatorSettings()
    cls = FanGainKF if joint else DisturbanceKF
    n = cls.N
    ref = cls(MVWT, est, compiled=False)
    got = cls(MVWT, est)
    for _ in range(100):
        x = np.concatenate([[rng.uniform(0.3, 3.0)], rng.uniform(-7, 7, 2), rng.normal(0, 1, 3), rng.normal(0, 0.3, 5),
                            rng.uniform(0.5, 1.2, n - 11)])
        M = rng.normal(0, 1, (n, n))
        P = M @ M.T + 0.1 * np.eye(n)
        u = rng.uniform(0, 5, 2)
        xa, Pa = ref.step(x, P, u, 0.02)
        xb, Pb = kf_step(x, P, u, 0.02, MVWT, est.accel_std, ref.bias_rate, est.force_rate, ref.theta_scale,
                         est.gain_rate)
        np.testing.assert_allclose(xb, xa, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(Pb, Pa, rtol=1e-9, atol=1e-9)
    z0 = np.array(example2().z0)
    ref.reset(0.0, z0)
    got.reset(0.0, z0)
    forces = ForceHistory()
    for k in range(1, 301):
        forces.add(0.02 * (k - 1), rng.uniform(0, 5, 2))
        Z = z0 + 0.01 * k + rng.normal(0, 0.01, 6)
        ref.update(0.02 * k, Z, forces)
        got.update(0.02 * k, Z, forces)
    np.testing.assert_allclose(got.x, ref.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got.P, ref.P, rtol=1e-9, atol=1e-9)
    assert np.any(ref.x[6:11] != 0.0)  # the filter did move its disturbance estimate
    if joint:
        assert np.any(ref.x[11:] != 1.0) and ref.x[8] == 0.0  # its gains moved; no heading bias


def test_the_compiled_plan_shift_is_the_matrix_product_to_rounding():
    """A stored plan shifted by the compiled interpolation and by numpy's matrix product (the
    reference): the same states to rounding, the same forces, for shifts within, past and far
    past the plan's end (extrapolated)."""
    from rhcflight.autopilot import kernels
    from rhcflight.autopilot.plan import Plan, StoredPlan

    rng = np.random.default_rng(31)
    N, h = 30, 0.1
    for offset_s in (0.02, 0.1, 0.37, 2.95, 3.4):
        ref, got = StoredPlan(N, h), StoredPlan(N, h, shift_fn=kernels.shift_states)
        plan = Plan(rng.normal(0, 2, (N + 1, 6)), rng.uniform(0, 5, (N, 2)), 0.0)
        ref.store(1.0, plan)
        got.store(1.0, plan)
        (Za, Ua), (Zb, Ub) = ref.shifted(1.0 + offset_s), got.shifted(1.0 + offset_s)
        np.testing.assert_allclose(Zb, Za, rtol=1e-13, atol=1e-12)  # rounding (the BLAS sums its own way)
        np.testing.assert_array_equal(Ub, Ua)


@pytest.mark.parametrize("joint", [False, True])
def test_the_retargets_compiled_numbers_are_its_python_ones_bit_for_bit(joint):
    """The filter's retarget in one call (issue 31) against the calls it replaces: the filter's
    whole bias, the gains the plans use and the cost target's offset, bit for bit; no bias, no
    offset; and a flight's target on both paths the same circle."""
    from rhcflight.autopilot import kernels
    from rhcflight.autopilot.estimator import total_bias
    from rhcflight.autopilot.fan_kf import GAIN_HI, GAIN_LO, FanGainKF
    from rhcflight.common.scenario import ControllerSettings

    rng = np.random.default_rng(29)
    Q, R = ControllerSettings().Q, ControllerSettings().R
    cst = kernels.target_constants(MVWT, Q, R)
    band = FanGainKF.GAIN_BAND if joint else (1.0, 1.0)
    for k in range(50):
        x = np.concatenate([[rng.uniform(0.3, 3.0)], rng.uniform(-7, 7, 2), rng.normal(0, 1, 3), rng.normal(0, 0.3, 5),
                            rng.uniform(0.0, 2.0, 2) if joint else []])
        if k == 0:
            x[6:11] = 0.0  # no disturbance: no offset
        gains = (1.0, 1.0) if not joint else (min(max(x[11], GAIN_LO), GAIN_HI), min(max(x[12], GAIN_LO), GAIN_HI))
        start, lo, hi = (0.01, -0.02), -0.4, 0.3
        got = kernels.retarget_numbers(x, cst, 0.7, 2.0, band, (1.0, 1.0), joint, True, start, lo, hi)
        want = list(total_bias(x)) + list(gains)
        want += [0.0, 0.0] if k == 0 else list(kernels.target_offset(cst, 0.7, 2.0, x[6:9], gains, start, lo, hi))
        assert got == want, (k, got, want)
        assert kernels.retarget_numbers(x, cst, 0.7, 2.0, band, (1.0, 1.0), joint, False, start, lo, hi)[5:] == [0.0, 0.0]


@pytest.mark.parametrize("estimated", [False, True])
def test_compiled_telemetry_numbers_are_the_numpy_reference_bit_for_bit(estimated):
    """A telemetry sample built both ways is the same sample (its numbers compiled: issue 31),
    with the estimator's state, bias and a plan, and without any of them."""
    from rhcflight.autopilot.control import ControlOutput, Mode
    from rhcflight.autopilot.telemetry import sample_numbers, telemetry_sample
    from rhcflight.common.reference import ReferenceCircle
    from rhcflight.common.vehicle import cartesian_to_polar

    rng = np.random.default_rng(23)
    circle = ReferenceCircle(rho=2.0, xi=0.7, beta0=0.3, params=MVWT)
    if estimated:
        circle = circle.offset(0.05, -0.02, np.array([0.03, -0.01, 0.2]))
    for _ in range(20):
        X = np.concatenate([rng.uniform(-2.5, 2.5, 2), rng.normal(0, 3, 4)])
        Z = cartesian_to_polar(X)
        est = dict(Z_est=Z + rng.normal(0, 0.01, 6), bias=rng.normal(0, 0.1, 3)) if estimated else {}
        plan = np.column_stack([rng.uniform(0.5, 3, 31), rng.normal(0, 4, (31, 5))]) if estimated else None
        t, forces = float(rng.uniform(0, 100)), rng.uniform(0, 4.5, 2)
        ref = sample_numbers(t, X, Z, circle, forces, plan, **est, compiled=False)
        got = sample_numbers(t, X, Z, circle, forces, plan, **est)
        assert got.shape == ref.shape == (37 + (62 if estimated else 0),)
        np.testing.assert_array_equal(got, ref)
        out = ControlOutput(forces=forces, mode=Mode.RHC, plan=plan)
        samples = [telemetry_sample(t, X, Z, circle, forces, out, 1e-3, True, "rhc", "ltv", **est, compiled=c)
                   for c in (False, True)]
        assert samples[0] == samples[1] and len(samples[0]["plan_xy"]) == (31 if estimated else 0)


def test_the_built_module_is_the_jit_compiled_source():
    """The ahead-of-time module the processes load (``make kernels``) computes what numba's JIT
    makes of the same source, bit for bit, on random inputs for every entry point; and it is the
    one loaded (a stale or missing build would leave the JIT serving: start-up +0.5 s)."""
    from rhcflight.autopilot import kernel_loops, kernels

    if not kernels.aot_path().is_file():
        pytest.skip("no ahead-of-time build of this source (make kernels builds it)")
    assert kernels.BACKEND == "aot"
    rng = np.random.default_rng(17)
    N = 30

    def args(name):
        Z = np.column_stack([rng.uniform(0.3, 3.0, N + 1), rng.normal(0, 3, (N + 1, 5))])
        if name == "_linearize_nodes":
            return (Z, rng.uniform(0, 5, (N, 2)), Z + rng.normal(0, 0.2, Z.shape), rng.uniform(1, 3, 2), 0.1,
                    *rng.uniform(0.5, 5, 5), rng.normal(0, 0.1, 3), 0.4, np.empty((N, 6)), np.empty((N, 6)),
                    np.empty((N, 6, 6)), np.empty((N, 6, 2)), np.empty((N, 6)))
        Ad = np.eye(6) + 0.1 * rng.normal(size=(N, 6, 6))
        if name == "_condense":
            return Ad, rng.normal(size=(N, 6, 2)), rng.normal(size=(N, 6)), rng.normal(size=6), np.zeros((N, 6, 2 * N)), np.empty((N, 6))
        if name == "_fence_rows":
            return (Z, Z + 0.1, np.array([[0.5, 0.5, 0.3, 1.0], [0.0, 0.0, 2.9, -1.0]]), 0.4, 0.1, 0.005, 0.3,
                    np.empty((2, N, 2)), np.empty((2, N)))
        if name == "_costates":
            return Ad, Z, np.diag(rng.uniform(0, 2, 6)) + 0.1, np.eye(6) + 0.1 * rng.normal(size=(6, 6)), rng.normal(size=(N, 6)), np.empty((N, 6)), np.empty(6)
        if name in ("_ipm_solve", "_lq_factor", "_lq_feedback"):
            return _structured_qp_args(name, rng, N)
        if name == "_rk4_rollout":  # three plans, one of them through the floor (r kept at 0.4)
            Z0 = np.column_stack([rng.uniform(0.3, 3.0, 3), rng.normal(0, 3, (3, 5))])
            Z0[0, 3] = -20.0
            return (Z0, rng.uniform(0, 5, (3, N, 2)), 0.1, *rng.uniform(0.5, 5, 5), rng.normal(0, 0.1, 3), 0.4,
                    np.empty((3, N + 1, 6)))
        if name == "_angle_gap":
            return Z, Z + rng.normal(0, 2.0, Z.shape)
        if name == "_retarget_numbers":  # x (13), the target's constants, xi, rho, the band, gains, joint, cost, start, bounds
            cst = np.concatenate([rng.uniform(0.5, 5, 5), np.eye(3).ravel() + 0.1, [0.5, 0.1, 0.1, 0.4]])
            x13 = np.concatenate([Z[0], rng.normal(0, 0.3, 5), rng.uniform(0.1, 1.6, 2)])
            return x13, cst, 0.7, 2.0, 0.2, 1.5, 1.0, 1.0, 1.0, 1.0, 0.05, -0.02, -0.5, 0.5, 2.0, np.empty(7)
        if name == "_shift_states":  # a plan's states at nodes 0.4 steps on, the last two extrapolated
            lo = np.minimum(np.arange(N + 1), N - 1).astype(float)
            return Z, lo, np.arange(N + 1) + 0.4 - lo, np.empty((N + 1, 6))
        if name == "_sample_numbers":  # X, Z, Z_est, forces, bias, the 11 scalars, the plan, the output
            return (*rng.normal(0, 2, (3, 6)), rng.uniform(0, 5, 2), rng.normal(0, 0.1, 3),
                    *rng.uniform(0.1, 5, 9), 1.0, 1.0, Z, np.empty(37 + 2 * (N + 1)))
        if name == "_plan_of":  # Zr, d, Z, Ur, v, f_hi, S, Zplan, Uplan (forces off both bounds)
            return (Z, Z * 0.1, Z[0], np.array([1.5, 1.4]), rng.normal(0, 2, (N, 2)), np.array([3.5, 3.0]),
                    rng.normal(0, 0.1, N), np.empty((N + 1, 6)), np.empty((N, 2)))
        if name == "_target_offset":  # (m, eta, psi, J, r_J, Q's 3x3, R), then xi, rho, bias, gains, start, lo, hi, steps
            cst = np.concatenate([rng.uniform(0.5, 5, 5), np.eye(3).ravel() + 0.1, [0.5, 0.1, 0.1, 0.4]])
            return cst, 0.7, 2.0, *rng.normal(0, 0.3, 3), 0.9, 1.1, 0.05, -0.02, -0.5, 0.5, 2.0, np.empty(2)
        M = rng.normal(0, 1, (11, 11))
        x, P = np.concatenate([Z[0], rng.normal(0, 0.3, 5)]), M @ M.T + 0.1 * np.eye(11)
        if name == "_kf_update":  # two steps, then the fusion of a measurement near the prediction
            return (x, P, rng.uniform(0.1, 5, (2, 2)), np.array([0.01, 0.01]), *rng.uniform(0.1, 5, 10),
                    Z[0] + rng.normal(0, 0.05, 6), 0.01, 0.02, 0.05, np.empty(11), np.empty((11, 11)))
        if name == "_kf_step":
            return x, P, *rng.uniform(0.1, 5, 13), np.empty(11), np.empty((11, 11))
        return x, P, rng.normal(0, 0.1, 6), rng.uniform(0.001, 0.01, 6), np.empty(11), np.empty((11, 11))

    for name in kernel_loops.SIGNATURES:
        a = args(name)
        b = tuple(v.copy() if isinstance(v, np.ndarray) else v for v in a)
        ra = getattr(kernel_loops, name)(*a)  # the JIT
        rb = getattr(kernels.loops, name)(*b)  # the built module
        assert ra == rb or (ra != ra and rb != rb), (name, ra, rb)  # what it returns (NaN: both)
        outputs = [i for i, v in enumerate(a) if isinstance(v, np.ndarray)]
        for i in outputs:
            np.testing.assert_array_equal(b[i], a[i], err_msg=f"{name} argument {i}")


def test_compiled_fence_rows_equal_the_numpy_reference():
    """The fences' QP rows (keep-outs and an inclusion circle, near and far, moving nodes)."""
    from rhcflight.autopilot import kernels
    from rhcflight.autopilot.rhc_qp import fence_rows

    rng = np.random.default_rng(21)
    N = 30
    Zbar = np.column_stack([rng.uniform(0.8, 3.0, N + 1), rng.uniform(-np.pi, np.pi, N + 1), rng.normal(0, 1, (N + 1, 4))])
    Zr = Zbar + rng.normal(0, 0.1, Zbar.shape)
    F = np.array([[-2.3, -0.5, 0.3, 1.0], [1.2, 2.2, 0.2, 1.0], [0.0, 0.1, 2.9, -1.0]])
    for a, b in zip(kernels.fence_rows(Zbar, Zr, F, 0.4, 0.1, 0.005, 0.3), fence_rows(Zbar, Zr, F, 0.4, 0.1, 0.005, 0.3)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    lo = fence_rows(Zbar, Zr, F, 0.4, 0.1, 0.005, 0.3)[1]
    assert np.isinf(lo).any() and np.isfinite(lo).any()  # both kinds of row in the case


def _structured_qp_args(name, rng, N):
    """A random QP of the structured solver's form (riccati_loops): a stable-ish model, the fans'
    box about a trim, the floor and one fence row at every node, a start that breaks some."""
    Ad = np.eye(6) + 0.05 * rng.normal(size=(N, 6, 6))
    Bd, c = 0.1 * rng.normal(size=(N, 6, 2)), 0.01 * rng.normal(size=(N, 6))
    e0, Q, R = rng.normal(0, 0.3, 6), np.diag(rng.uniform(0.1, 1.0, 6)), np.diag(rng.uniform(0.05, 0.2, 2))
    M = rng.normal(size=(6, 6))
    PT = M @ M.T + np.eye(6)
    NC = np.zeros((N, 4, 2))
    NC[:, 0, 0], NC[:, 1, 0], NC[:, 3] = 1.0, -1.0, rng.normal(size=(N, 2))
    NB = np.column_stack([np.full(N, -0.2), np.full(N, -0.2), np.zeros(N), rng.normal(-0.3, 0.1, N)])
    NA, UB = np.ones((N, 4)), np.tile([-2.0, -2.0, -2.5, -1.5], (N, 1))
    X, U, S = rng.normal(0, 0.1, (N + 1, 6)), rng.normal(0, 0.5, (N, 2)), np.zeros(N)
    if name == "_ipm_solve":
        return Ad, Bd, c, e0, Q, R, PT, 1.0, 100.0, NC, NB, NA, UB, np.ones((N, 4)), X, U, S, 1e-7, 40, 1.0
    FIX, UH = np.zeros((N, 2)), np.zeros((N, 2))
    P, PV, KG, KF = np.empty((N + 1, 6, 6)), np.empty((N + 1, 6)), np.empty((N, 2, 6)), np.empty((N, 2))
    if name == "_lq_factor":
        return Ad, Bd, c, Q, R, PT, UB, UH, FIX, P, PV, KG, KF
    from rhcflight.autopilot import kernels

    kernels.lq_factor(Ad, Bd, c, Q, R, PT, UB, UH, FIX, P, PV, KG, KF)  # what the feedback starts from
    WN = np.zeros((N, 4))
    WN[::3, 3] = 1.0  # a fence row guessed at every third node
    return Ad, Bd, c, e0, Q, R, PT, NC, NB, NA, UB, UH, FIX, WN, 100.0, P, PV, KG, KF, X, U, S, 8


def test_compiled_target_equals_the_reference():
    """The steady-state target's Gauss-Newton compiled (kernels.target_offset, what the filter's
    controller calls each tick) against autopilot/target.py's floats: random circles, both senses,
    disturbances, fan gains, starts and bounds (some binding)."""
    from rhcflight.autopilot import kernels
    from rhcflight.autopilot.target import cost_optimal_target
    from rhcflight.common.reference import ReferenceCircle

    rng = np.random.default_rng(11)
    Q, R = np.diag([4.0, 4.0, 1.0, 1.0, 1.0, 1.0]) + 0.05, np.array([[0.2, 0.01], [0.01, 0.3]])
    cst = kernels.target_constants(MVWT, Q, R)
    bound = 0
    for _ in range(300):
        c = ReferenceCircle(rho=rng.uniform(1.0, 3.0), xi=rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 1.5))
        bias, gains, start = rng.normal(0, 0.3, 3), rng.uniform(0.5, 1.3, 2), rng.normal(0, 0.1, 2)
        lo, hi, max_dr = 0.7, 3.3, rng.uniform(0.02, 0.5)
        want = cost_optimal_target(c, bias, Q, R, start=start, r_lo=lo, r_hi=hi, max_dr=max_dr, gains=gains)
        got = kernels.target_offset(cst, c.xi, c.rho, bias, gains, start, max(lo - c.rho, -max_dr), min(hi - c.rho, max_dr))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        bound += abs(abs(want[0]) - max_dr) < 1e-12
    assert 0 < bound < 300  # some targets held at the radius bound, most not


def test_compiled_tick_glue_equals_numpy():
    """The structured path's compiled glue against the numpy it replaces: the angle branches
    (the plan a turn off at some nodes, or on the first node's branch) and the plan of a solution
    (forces past both fan bounds projected, the slack's maximum, the measured node 0)."""
    from rhcflight.autopilot import kernels
    from rhcflight.autopilot.rhc_qp import angle_branches

    rng = np.random.default_rng(3)
    N = 30
    for turn in (0.0, 2.0 * np.pi):
        Zr0 = rng.normal(0, 1, (N + 1, 6))
        Zbar = Zr0 + rng.normal(0, 0.3, Zr0.shape)
        Zbar[N // 2:, 1] += turn
        want, got = angle_branches("wrapped", Zr0, Zbar), angle_branches("wrapped", Zr0, Zbar, kernels.angle_gap)
        np.testing.assert_array_equal(got[0], want[0])
        assert (got[1] is None) == (want[1] is None) == (turn == 0.0)
        assert kernels.angle_gap(Zbar, Zr0) == np.abs(Zbar[1:, 1:3] - Zr0[1:, 1:3]).max()
    Zr, d, Z = rng.normal(0, 1, (N + 1, 6)), rng.normal(0, 0.1, (N + 1, 6)), rng.normal(0, 1, 6)
    Ur, f_hi, v, S = np.array([1.5, 1.4]), np.array([3.5, 3.0]), rng.normal(0, 2, (N, 2)), rng.normal(0, 0.1, N)
    Zplan, Uplan, slack = kernels.plan_of(Zr, d, Z, Ur, v, f_hi, S)
    want = Zr + d
    want[0] = Z
    np.testing.assert_array_equal(Zplan, want)
    np.testing.assert_array_equal(Uplan, np.minimum(np.maximum(Ur + v, 0.0), f_hi))
    assert slack == max(0.0, float(S.max())) > 0.0 and (Uplan == 0.0).any() and (Uplan == f_hi).any()
    assert kernels.plan_of(Zr, d, Z, Ur, v, f_hi, -np.abs(S))[2] == 0.0  # no slack: 0, not the largest negative
