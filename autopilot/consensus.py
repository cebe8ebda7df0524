"""Attitude alignment of several vehicles by consensus (eqs. 12-16), pure.

Graphs as symmetric nonnegative adjacency matrices ``A = [a_ij]``; the Laplacian ``L = D - A``
(eq. 14). The linear law ``omega = -L theta`` (eqs. 12-13) is inverse optimal for (eq. 15)

.. math:: J = \\int_0^T \\theta' L^2 \\theta + \\omega'\\omega \\, dt + \\theta(T)' L \\theta(T),

whose optimal value is ``theta(0)' L theta(0)``. The bounded law ``omega = -grad V_b`` with
``V_b = sum_{i<j} a_ij psi(theta_j - theta_i)``, ``psi(z) = sqrt(1 + z^2) - 1`` (eq. 16) gives
``omega_i = sum_j a_ij psi'(theta_j - theta_i)``, ``|psi'| < 1``, hence ``|omega_i| <= deg(i)``.

References
----------
Murray, Dunbar, Olfati-Saber, Cremean, eqs. 12-16; R. Olfati-Saber, R. M. Murray, "Consensus
protocols for networks of dynamic agents", ACC 2003.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ring", "path", "complete", "star", "random_connected", "graph",
    "laplacian", "degrees", "is_connected", "neighbours",
    "linear_alignment", "bounded_alignment", "psi", "V_bounded", "alignment_cost",
    "GRAPHS", "phase_alignment_rate", "phase_spread",
]


def _check_n(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ValueError(f"a graph needs n >= 2 vertices, got n={n!r}")
    return int(n)


def ring(n: int) -> np.ndarray:
    n = _check_n(n)
    A = np.zeros((n, n))
    for i in range(n):
        A[i, (i + 1) % n] = A[(i + 1) % n, i] = 1.0
    return A


def path(n: int) -> np.ndarray:
    n = _check_n(n)
    A = np.zeros((n, n))
    for i in range(n - 1):
        A[i, i + 1] = A[i + 1, i] = 1.0
    return A


def complete(n: int) -> np.ndarray:
    n = _check_n(n)
    return np.ones((n, n)) - np.eye(n)


def star(n: int) -> np.ndarray:
    n = _check_n(n)
    A = np.zeros((n, n))
    A[0, 1:] = A[1:, 0] = 1.0
    return A


def random_connected(n: int, seed: int, p: float = 0.4) -> np.ndarray:
    """A connected Erdős–Rényi graph (a random spanning tree plus edges with probability p)."""
    n = _check_n(n)
    rng = np.random.default_rng(seed)
    A = np.zeros((n, n))
    order = rng.permutation(n)
    for k in range(1, n):  # random spanning tree: connect each vertex to an earlier one
        i, j = order[k], order[rng.integers(0, k)]
        A[i, j] = A[j, i] = 1.0
    extra = np.triu(rng.random((n, n)) < p, 1)
    A = np.maximum(A, extra + extra.T)
    np.fill_diagonal(A, 0.0)
    return A


GRAPHS = {"ring": ring, "path": path, "complete": complete, "star": star}


def graph(kind: str, n: int, seed: int = 0) -> np.ndarray:
    if kind == "random":
        return random_connected(n, seed)
    try:
        return GRAPHS[kind](n)
    except KeyError:
        raise ValueError(f"graph {kind!r} must be one of {sorted([*GRAPHS, 'random'])}") from None


def _check_adjacency(A) -> np.ndarray:
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"adjacency must be square, got shape {A.shape}")
    if not np.allclose(A, A.T) or np.any(A < 0) or np.any(np.diag(A) != 0):
        raise ValueError("adjacency must be symmetric, nonnegative, with a zero diagonal")
    return A


def degrees(A) -> np.ndarray:
    return _check_adjacency(A).sum(axis=1)


def laplacian(A) -> np.ndarray:
    """eq. 14: ``l_ii = sum_j a_ij``, ``l_ij = -a_ij``."""
    A = _check_adjacency(A)
    return np.diag(A.sum(axis=1)) - A


def is_connected(A) -> bool:
    ev = np.sort(np.linalg.eigvalsh(laplacian(A)))
    return bool(ev[1] > 1e-9)


def neighbours(A, i: int) -> list[int]:
    return [int(j) for j in np.nonzero(np.asarray(A)[i] > 0)[0]]


def linear_alignment(L, theta) -> np.ndarray:
    """eq. 13: ``omega = -L theta``."""
    return -np.asarray(L) @ np.asarray(theta, dtype=float)


def psi(z):
    """``psi(z) = sqrt(1 + z^2) - 1`` (eq. 16)."""
    z = np.asarray(z, dtype=float)
    return np.sqrt(1.0 + z * z) - 1.0


def V_bounded(A, theta) -> float:
    """eq. 16: ``sum_{i<j} a_ij psi(theta_j - theta_i)``."""
    A = np.asarray(A, dtype=float)
    th = np.asarray(theta, dtype=float)
    D = th[None, :] - th[:, None]
    return float(0.5 * np.sum(A * psi(D)))


def bounded_alignment(A, theta) -> np.ndarray:
    """``omega = -grad V_b``: ``omega_i = sum_j a_ij (theta_j - theta_i) / sqrt(1 + (theta_j - theta_i)^2)``."""
    A = np.asarray(A, dtype=float)
    th = np.asarray(theta, dtype=float)
    D = th[None, :] - th[:, None]  # D[i, j] = theta_j - theta_i
    return np.sum(A * D / np.sqrt(1.0 + D * D), axis=1)


def alignment_cost(L, t, theta, omega) -> float:
    """eq. 15 along a trajectory sampled at ``t``: trapezoid of the integrand plus the terminal term."""
    L = np.asarray(L, dtype=float)
    th = np.asarray(theta, dtype=float)
    om = np.asarray(omega, dtype=float)
    integrand = np.einsum("ki,ij,jl,kl->k", th, L, L, th) + np.einsum("ki,ki->k", om, om)
    return float(np.trapezoid(integrand, t) + th[-1] @ L @ th[-1])


def phase_alignment_rate(beta_i: float, neighbour_betas) -> float:
    """The bounded law for vehicle i from its neighbours' phases only (``a_ij = 1``).

    Phases live on the circle: each difference is wrapped to ``(-pi, pi]`` first, so vehicles
    align the short way round. ``|rate| <= len(neighbour_betas)`` (the degree bound of eq. 16).
    """
    d = np.asarray(list(neighbour_betas), dtype=float) - float(beta_i)
    if d.size == 0:
        return 0.0
    d = np.mod(d + np.pi, 2.0 * np.pi) - np.pi
    return float(np.sum(d / np.sqrt(1.0 + d * d)))


def phase_spread(betas) -> float:
    """Largest wrapped pairwise difference of phases, rad (0 when aligned)."""
    b = np.asarray(list(betas), dtype=float)
    if b.size < 2:
        return 0.0
    d = np.mod(b[None, :] - b[:, None] + np.pi, 2.0 * np.pi) - np.pi
    return float(np.abs(d).max())
