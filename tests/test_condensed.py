"""The condensed QP of the hard ticks: the prediction eliminated exactly."""

import numpy as np

from rhcflight.autopilot.condensed import condense


def test_condensed_prediction_is_the_recursion():
    rng = np.random.default_rng(7)
    N = 12
    Ad = rng.normal(0, 0.4, (N, 6, 6)) + np.eye(6)
    Bd = rng.normal(0, 1.0, (N, 6, 2))
    c = rng.normal(0, 0.1, (N, 6))
    e0 = rng.normal(0, 1.0, 6)
    v = rng.normal(0, 1.0, (N, 2))
    G, h = condense(Ad, Bd, c, e0)
    d = e0
    for k in range(N):
        d = Ad[k] @ d + Bd[k] @ v[k] + c[k]
        np.testing.assert_allclose(G[k].reshape(6, 2 * N) @ v.ravel() + h[k], d, rtol=1e-12, atol=1e-12)
    # causal: node k does not depend on the forces from step k on
    assert not np.any(G[3, :, 4:])
    np.testing.assert_allclose(G[3, :, 3], Bd[3])
