"""Discrete prediction models for the RHC: one RK4 step of eq. 17 and its exact Jacobians.

Both prediction models of the RHC use this one discretization, so that they agree exactly on the
reference circle:

- ``lti``: the step's Jacobians at the reference (eq. 20 discretized by RK4: ``Ad = I + hA +
  (hA)^2/2 + (hA)^3/6 + (hA)^4/24``, ``Bd = h (I + hA/2 + (hA)^2/6 + (hA)^3/24) B``);
- ``ltv``: the step and its Jacobians along a nominal trajectory, every node at once (batched
  numpy, no Python loop over the horizon).

On the circle the RK4 step is exact (the polar derivative is constant along it), so the LTV
model at zero error is the LTI model, and the RHC's first move differs from the discrete LQR move
only through the nonlinearity, at second order in the error.
"""

from __future__ import annotations

import numpy as np

from rhcflight.common.reference import ReferenceCircle
from rhcflight.common.vehicle import VehicleParams, polar_rates_and_jacobian

__all__ = ["rk4_step", "rk4_rollout", "lti_model", "linearize_nodes"]

_I6 = np.eye(6)


def rk4_step(Z, U, h: float, p: VehicleParams, bias=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One RK4 step of eq. 17 with the input held, and its exact Jacobians.

    Parameters
    ----------
    Z : array, shape (..., 6)
    U : array, shape (..., 2)
    h : float
        Step, s.
    bias : array, shape (3,), optional
        Constant accelerations added to eq. 17 (the estimated disturbance).

    Returns
    -------
    Z_next : array, shape (..., 6)
    Ad : array, shape (..., 6, 6)
        ``d Z_next / d Z``.
    Bd : array, shape (..., 6, 2)
        ``d Z_next / d U``.

    Notes
    -----
    The stage derivatives ``k_i = f(Z + c_i h k_{i-1}, U)`` are differentiated by the chain rule,
    ``dk_i = J_i (I + c_i h dk_{i-1})`` (and likewise for U), so ``Ad, Bd`` are the Jacobians of
    the very map the defects are computed with (a consistent discretization for SQP).
    """
    fj = polar_rates_and_jacobian
    k1, A1, B1 = fj(Z, U, p, bias=bias)
    k2, A2, B2 = fj(Z + 0.5 * h * k1, U, p, bias=bias)
    d2 = A2 + 0.5 * h * (A2 @ A1)
    e2 = B2 + 0.5 * h * (A2 @ B1)
    k3, A3, B3 = fj(Z + 0.5 * h * k2, U, p, bias=bias)
    d3 = A3 + 0.5 * h * (A3 @ d2)
    e3 = B3 + 0.5 * h * (A3 @ e2)
    k4, A4, B4 = fj(Z + h * k3, U, p, bias=bias)
    d4 = A4 + h * (A4 @ d3)
    e4 = B4 + h * (A4 @ e3)
    Z_next = Z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    Ad = _I6 + (h / 6.0) * (A1 + 2.0 * d2 + 2.0 * d3 + d4)
    Bd = (h / 6.0) * (B1 + 2.0 * e2 + 2.0 * e3 + e4)
    return Z_next, Ad, Bd


def linearize_nodes(Zbar, Ubar, Zr, Ur, h: float, p: VehicleParams, bias=None, r_floor: float = 0.0):
    """The LTV model ``(A_k, B_k, c_k)`` of the error along a nominal, every node at once.

    Parameters
    ----------
    Zbar : array, shape (N + 1, 6)
        The nominal states (only nodes ``0..N-1`` are linearized about).
    Ubar : array, shape (N, 2)
        The nominal forces.
    Zr : array, shape (N + 1, 6)
        The reference at the nodes.
    Ur : array, shape (2,)
        The trim forces.
    r_floor : float
        Nodes are linearized no closer to ``r = 0`` than this (eq. 17 is singular there).

    Returns
    -------
    Ad : (N, 6, 6), Bd : (N, 6, 2), c : (N, 6)

    Notes
    -----
    With ``(Z_k^+, A_k, B_k)`` the RK4 step and its Jacobians at ``(Zbar_k, Ubar_k)``
    (:func:`rk4_step`), the error ``d_k = Z_k - Zr_k`` and ``v_k = U_k - Ur`` follow
    ``d_{k+1} = A_k d_k + B_k v_k + c_k`` to first order, with the defect
    ``c_k = Z_k^+ - Zr_{k+1} - A_k (Zbar_k - Zr_k) - B_k (Ubar_k - Ur)``.
    ``rhcflight.autopilot.kernels.linearize_nodes`` is the compiled twin (tested equal).
    """
    N = len(Ubar)
    Zc = np.array(Zbar[:N], dtype=float)
    np.maximum(Zc[:, 0], r_floor, out=Zc[:, 0])
    Zn, Ad, Bd = rk4_step(Zc, Ubar, h, p, bias)
    c = (Zn - Zr[1:] - np.einsum("kij,kj->ki", Ad, Zc - Zr[:N])
         - np.einsum("kij,kj->ki", Bd, Ubar - Ur))
    return Ad, Bd, c


def lti_model(circle: ReferenceCircle, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)``: eq. 20 discretized by the RK4 step of :func:`rk4_step` at the reference."""
    _, Ad, Bd = rk4_step(circle.state(0.0), np.array(circle.trim_forces), h, circle.params,
                         np.asarray(circle.accel_bias) if circle.biased else None)
    return Ad, Bd


def rk4_rollout(Z0, U, h: float, p: VehicleParams, r_floor: float = 0.0, bias=None) -> np.ndarray:
    """Fly the forces ``U`` from ``Z0`` through the RK4 step of eq. 17 (no Jacobians).

    Parameters
    ----------
    Z0 : array, shape (..., 6)
    U : array, shape (..., N, 2)
        Piecewise-constant forces, one per step; leading dimensions batch several rollouts.
    r_floor : float
        ``r`` is kept at least this (eq. 17 is singular at ``r = 0``).

    Returns
    -------
    Z : array, shape (..., N + 1, 6)
        The states at the nodes, ``Z[..., 0, :] = Z0``.
    """
    U = np.asarray(U, dtype=float)
    N = U.shape[-2]
    Z = np.empty(U.shape[:-2] + (N + 1, 6))
    Z[..., 0, :] = Z0
    f = polar_rates_and_jacobian
    for k in range(N):
        z, u = Z[..., k, :], U[..., k, :]
        k1 = f(z, u, p, jacobian=False, bias=bias)[0]
        k2 = f(z + 0.5 * h * k1, u, p, jacobian=False, bias=bias)[0]
        k3 = f(z + 0.5 * h * k2, u, p, jacobian=False, bias=bias)[0]
        k4 = f(z + h * k3, u, p, jacobian=False, bias=bias)[0]
        nxt = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        np.maximum(nxt[..., 0], r_floor, out=nxt[..., 0])
        Z[..., k + 1, :] = nxt
    return Z
