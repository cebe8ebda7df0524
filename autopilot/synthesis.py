"""Linear design and its cost: LQR (continuous and discrete) and inverse optimality (eq. 4).

Sign convention: every gain here is the paper's, ``u = K x`` (not python-control's
``u = -K x``).

References
----------
Murray, Dunbar, Olfati-Saber, Cremean, eqs. 1-4 and 21; R. E. Kalman, "When is a linear control
system optimal?", Trans. ASME J. Basic Eng. 86 (1964).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

__all__ = [
    "lqr",
    "dlqr",
    "zoh",
    "CostSynthesis",
    "NotOptimalError",
    "synthesize_cost",
    "synthesize_discrete_cost",
]


def _check_weights(A, B, Q, R):
    A, B, Q, R = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, Q, R))
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f"A has shape {A.shape}; with B of shape {B.shape} it must be ({n}, {n})")
    if Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"Q {Q.shape} and R {R.shape} must be ({n}, {n}) and ({m}, {m})")
    for name, M in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name} has non-finite entries")
    if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0.0:
        raise ValueError("R must be positive definite")
    if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12:
        raise ValueError("Q must be positive semidefinite")
    return A, B, Q, R


def lqr(A, B, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time LQR: minimize ``int x'Qx + u'Ru dt`` for ``xdot = A x + B u``.

    Returns
    -------
    K : ndarray, shape (m, n)
        Optimal gain, ``u = K x``, ``K = -R^{-1} B' P``.
    P : ndarray, shape (n, n)
        Stabilizing solution of ``A'P + PA - P B R^{-1} B' P + Q = 0`` (CARE).
    """
    A, B, Q, R = _check_weights(A, B, Q, R)
    P = sla.solve_continuous_are(A, B, Q, R)
    K = -np.linalg.solve(R, B.T @ P)
    return K, 0.5 * (P + P.T)


def dlqr(Ad, Bd, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """Discrete-time LQR: minimize ``sum x_k'Qx_k + u_k'Ru_k`` for ``x_{k+1} = Ad x_k + Bd u_k``.

    Returns
    -------
    K : ndarray, shape (m, n)
        Optimal gain, ``u_k = K x_k``, ``K = -(R + Bd'P Bd)^{-1} Bd' P Ad``.
    P : ndarray, shape (n, n)
        Stabilizing solution of the DARE.
    """
    Ad, Bd, Q, R = _check_weights(Ad, Bd, Q, R)
    P = sla.solve_discrete_are(Ad, Bd, Q, R)
    K = -np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    return K, 0.5 * (P + P.T)


def zoh(A, B, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization: ``Ad = e^{A dt}``, ``Bd = int_0^dt e^{A s} ds B``.

    Works on batches of matrices (``A`` of shape ``(..., n, n)``). A reference for the tests: the
    RHC's own discretization is the RK4 step of :mod:`rhcflight.autopilot.prediction`.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt={dt!r} s must be finite and > 0")
    n, m = A.shape[-1], B.shape[-1]
    M = np.zeros(A.shape[:-2] + (n + m, n + m))
    M[..., :n, :n] = A * dt
    M[..., :n, n:] = B * dt
    E = sla.expm(M)
    return E[..., :n, :n], E[..., :n, n:]


@dataclass(frozen=True)
class CostSynthesis:
    """A quadratic cost for which a given gain is optimal (eq. 4).

    ``Q``, ``R`` and ``P_T`` are positive definite; ``margin`` is the smallest eigenvalue among
    the three after normalizing ``R`` to unit largest eigenvalue (larger is better conditioned).
    """

    Q: np.ndarray
    R: np.ndarray
    P_T: np.ndarray
    margin: float


class NotOptimalError(ValueError):
    """The gain is not optimal for any quadratic cost with ``Q > 0, R > 0, P_T > 0``."""


def _sym_basis(n: int) -> np.ndarray:
    """Basis of symmetric n x n matrices, shape (n(n+1)/2, n, n)."""
    basis = []
    for i in range(n):
        for j in range(i, n):
            E = np.zeros((n, n))
            E[i, j] = E[j, i] = 1.0
            basis.append(E)
    return np.array(basis)


def _polish(A, B, K, R, P):
    """Project P onto ``{P = P': B'P = -R K}`` (least change) and recompute Q exactly.

    The SDP solver meets the equality only to its tolerance; the projection brings ``B'P + RK``
    to rounding level so that the LQR gain of ``(Q, R)`` reproduces K to ~1e-12, not ~1e-8.
    """
    n = A.shape[0]
    basis = _sym_basis(n)
    # Linear map from symmetric coordinates to vec(B' E_k).
    M = np.stack([(B.T @ E).ravel() for E in basis], axis=1)
    residual = (B.T @ P + R @ K).ravel()
    coef, *_ = np.linalg.lstsq(M, -residual, rcond=None)
    P = P + np.tensordot(coef, basis, axes=1)
    P = 0.5 * (P + P.T)
    Q = K.T @ R @ K - A.T @ P - P @ A
    return 0.5 * (Q + Q.T), P


def synthesize_cost(A, B, K, *, eps: float = 1e-7) -> CostSynthesis:
    """Find ``Q > 0, R > 0, P_T > 0`` for which ``u = K x`` is the optimal (LQR) control.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    K : ndarray, shape (m, n)
        A stabilizing gain in the paper's convention ``u = K x``.
    eps : float
        Smallest eigenvalue margin accepted as positive definite (after normalization).

    Returns
    -------
    CostSynthesis

    Raises
    ------
    NotOptimalError
        When no such cost exists: K does not stabilize ``A + B K``, or the SDP is infeasible.

    Notes
    -----
    Eq. 4 with ``K = -R^{-1} B' P_T`` substituted is linear in the unknowns:

    .. math:: B' P_T = -R K, \\qquad Q = K' R K - A' P_T - P_T A.

    It is solved as an SDP (cvxpy + Clarabel) that maximizes ``t`` subject to
    ``P_T, Q, R >= t I`` and ``R <= I`` (the problem is homogeneous; this fixes its scale). A
    positive optimum ``t`` proves K optimal for ``(Q, R)`` with ``P_T`` the CARE solution; then
    the finite-horizon problem with terminal cost ``P_T`` has the constant gain K for every
    horizon T (the Riccati ODE stays at ``P_T``).
    """
    A, B, K = _checked_gain(A, B, K)
    P, R, t = _solve_inverse_optimality(A, B, K, eps)
    Rv = 0.5 * (R + R.T)
    Qv, Pv = _polish(A, B, K, Rv, P)
    margin = min(np.linalg.eigvalsh(M).min() for M in (Qv, Rv, Pv))
    if margin <= 0.0:
        raise NotOptimalError(
            f"K is not optimal for any quadratic cost: the SDP margin {t:.3g} did not "
            f"survive polishing (smallest eigenvalue {margin:.3g})"
        )
    return CostSynthesis(Q=Qv, R=Rv, P_T=Pv, margin=float(margin))


def _checked_gain(A, B, K):
    """``(A, B, K)`` as float matrices that fit and are finite, ``A + B K`` stable (else the
    reason: every LQR gain is stabilizing)."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.atleast_2d(np.asarray(B, dtype=float))
    K = np.atleast_2d(np.asarray(K, dtype=float))
    n, m = B.shape
    if A.shape != (n, n) or K.shape != (m, n):
        raise ValueError(f"shapes A {A.shape}, B {B.shape}, K {K.shape} do not fit (n={n}, m={m})")
    if not all(np.all(np.isfinite(M)) for M in (A, B, K)):
        raise ValueError("A, B and K must be finite")
    poles = np.linalg.eigvals(A + B @ K)
    if np.max(poles.real) >= 0.0:
        raise NotOptimalError(
            "K is not optimal for any quadratic cost: A + B K is not stable "
            f"(closed-loop pole {poles[np.argmax(poles.real)]:.4g}), and every LQR gain is stabilizing"
        )
    return A, B, K


def _solve_inverse_optimality(A, B, K, eps: float):
    """The SDP of :func:`synthesize_cost`'s Notes: ``(P_T, R, t)``, or :class:`NotOptimalError`."""
    import cvxpy as cp  # heavy import (~1 s): only when a cost is synthesized

    n, m = B.shape
    P = cp.Variable((n, n), symmetric=True)
    R = cp.Variable((m, m), symmetric=True)
    t = cp.Variable()
    Q = K.T @ R @ K - A.T @ P - P @ A
    Q = 0.5 * (Q + Q.T)  # symmetric by construction; cvxpy wants it spelled out
    cons = [
        B.T @ P == -R @ K,
        P >> t * np.eye(n),
        Q >> t * np.eye(n),
        R >> t * np.eye(m),
        R << np.eye(m),
    ]
    prob = cp.Problem(cp.Maximize(t), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:  # the solver itself broke: not a statement about K
        raise RuntimeError(f"inverse-optimality SDP could not be solved: {exc}") from exc
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or t.value is None or t.value <= eps:
        best = "none" if t.value is None else f"{float(t.value):.3g}"
        raise NotOptimalError(
            "K is not optimal for any quadratic cost: no Q > 0, R > 0, P_T > 0 satisfy "
            "B'P_T = -R K and Q = K'RK - A'P_T - P_T A "
            f"(SDP status {prob.status}, best eigenvalue margin {best} <= {eps:g})"
        )
    return P.value, R.value, float(t.value)


def synthesize_discrete_cost(Ad, Bd, K, *, eps: float = 1e-7) -> CostSynthesis:
    r"""Find ``Q > 0, R > 0, P_T > 0`` for which ``u_k = K x_k`` is the discrete LQR law of
    ``x_{k+1} = Ad x_k + Bd u_k``: the discrete counterpart of :func:`synthesize_cost`.

    A finite-horizon problem with stage cost ``(Q, R)`` and terminal cost ``P_T`` then has the
    first move ``K x_0`` for every horizon (the Riccati recursion stays at ``P_T``), so an MPC on
    this model reproduces the sampled law exactly while no constraint is active
    (:mod:`rhcflight.autopilot.compensated_rhc`).

    Raises
    ------
    NotOptimalError
        ``Ad + Bd K`` is not Schur stable, or no such cost exists (the SDP's margin).

    Notes
    -----
    The DARE with the gain substituted, ``K = -(R + Bd' P Bd)^{-1} Bd' P Ad``, is linear in
    ``(P, R)``:

    .. math:: (R + B_d' P B_d) K + B_d' P A_d = 0, \qquad
              Q = P - A_d' P A_d + K' (R + B_d' P B_d) K,

    solved as the SDP of :func:`synthesize_cost` (``P, Q, R >= t I``, ``R <= I``, maximize ``t``),
    then ``P`` projected onto the equality for the ``R`` found (least change) and ``Q``
    recomputed, so that the DARE's gain reproduces ``K`` to rounding.
    """
    Ad, Bd, K = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (Ad, Bd, K))
    n, m = Bd.shape
    if Ad.shape != (n, n) or K.shape != (m, n):
        raise ValueError(f"shapes Ad {Ad.shape}, Bd {Bd.shape}, K {K.shape} do not fit (n={n}, m={m})")
    if not all(np.all(np.isfinite(M)) for M in (Ad, Bd, K)):
        raise ValueError("Ad, Bd and K must be finite")
    rho = np.abs(np.linalg.eigvals(Ad + Bd @ K)).max()
    if rho >= 1.0:
        raise NotOptimalError(f"K is not optimal for any quadratic cost: Ad + Bd K is not Schur stable "
                              f"(spectral radius {rho:.4g} >= 1)")
    import cvxpy as cp  # heavy import (~1 s): only when a cost is synthesized

    P, R, t = cp.Variable((n, n), symmetric=True), cp.Variable((m, m), symmetric=True), cp.Variable()
    G = R + Bd.T @ P @ Bd
    Q = P - Ad.T @ P @ Ad + K.T @ G @ K
    Q = 0.5 * (Q + Q.T)
    cons = [G @ K + Bd.T @ P @ Ad == 0, P >> t * np.eye(n), Q >> t * np.eye(n), R >> t * np.eye(m), R << np.eye(m)]
    prob = cp.Problem(cp.Maximize(t), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise RuntimeError(f"discrete inverse-optimality SDP could not be solved: {exc}") from exc
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or t.value is None or t.value <= eps:
        best = "none" if t.value is None else f"{float(t.value):.3g}"
        raise NotOptimalError("K is not optimal for any quadratic cost of the sampled system: no Q > 0, R > 0, "
                              "P_T > 0 satisfy the DARE with this gain "
                              f"(SDP status {prob.status}, best eigenvalue margin {best} <= {eps:g})")
    Qv, Rv, Pv = _polish_discrete(Ad, Bd, K, 0.5 * (R.value + R.value.T), P.value)
    margin = min(np.linalg.eigvalsh(X).min() for X in (Qv, Rv, Pv))
    if margin <= 0.0:
        raise NotOptimalError(f"K is not optimal for any quadratic cost of the sampled system: the SDP margin "
                              f"{float(t.value):.3g} did not survive polishing (smallest eigenvalue {margin:.3g})")
    return CostSynthesis(Q=Qv, R=Rv, P_T=Pv, margin=float(margin))


def _polish_discrete(Ad, Bd, K, Rv, Pv):
    """``(Q, R, P)`` with the DARE's gain equality met to rounding: ``P`` moved least onto
    ``{(R + B'PB) K + B'PA = 0}`` for this ``R``, ``Q`` recomputed."""
    n = Ad.shape[0]
    basis = _sym_basis(n)
    M = np.stack([(Bd.T @ E @ Bd @ K + Bd.T @ E @ Ad).ravel() for E in basis], axis=1)
    residual = ((Rv + Bd.T @ Pv @ Bd) @ K + Bd.T @ Pv @ Ad).ravel()
    coef, *_ = np.linalg.lstsq(M, -residual, rcond=None)
    Pv = Pv + np.tensordot(coef, basis, axes=1)
    Pv = 0.5 * (Pv + Pv.T)
    Qv = Pv - Ad.T @ Pv @ Ad + K.T @ (Rv + Bd.T @ Pv @ Bd) @ K
    return 0.5 * (Qv + Qv.T), Rv, Pv
