"""Three linear designs as :class:`~rhcflight.autopilot.compensator.Compensator` s, for the
linearization ``(A, B)`` of a circle: integral action (LQI), an LQG on measured positions, and a
static gain with a lead-lag filter on the radius (issue 28's worked examples, docs/compensators.md).
Pure.

Sign convention: the paper's, ``u = K x`` (python-control's ``lqr`` returns ``-K``).
"""

from __future__ import annotations

import numpy as np
import scipy.signal as ss

from .compensator import Compensator, compensator_from_arrays
from .synthesis import lqr

__all__ = ["lqi_compensator", "lqg_compensator", "lqg_integral_compensator", "lead_lag_compensator", "POSITIONS"]

#: The measured output of an LQG on the camera's positions only: ``(r, beta, theta)``.
POSITIONS = np.hstack([np.eye(3), np.zeros((3, 3))])


def lqi_compensator(A, B, Q, R, q_int=(0.5, 0.5)) -> Compensator:
    """Integral action on the radius and phase errors: the LQR of the plant augmented with
    ``q' = (e_r, e_beta)`` for ``diag(Q, q_int)`` and ``R``, as the compensator ``q' = [I 0] e``,
    ``u = K_e e + K_q q`` (order 2, the state measured)."""
    Ci = np.zeros((2, 6))
    Ci[0, 0] = Ci[1, 1] = 1.0
    Aa = np.block([[A, np.zeros((6, 2))], [Ci, np.zeros((2, 2))]])
    Ba = np.vstack([B, np.zeros((2, 2))])
    Ka, _ = lqr(Aa, Ba, np.diag([*np.diag(Q), *q_int]), R)
    return compensator_from_arrays(np.zeros((2, 2)), Ci, Ka[:, 6:], Ka[:, :6])


def _kalman_gain(A, C, W, V):
    """The filter's gain for process and measurement noise intensities ``W``, ``V`` (default: a
    fast filter, ``diag(1, 1, 1, 100, 100, 100)`` and ``1e-4 I``): the dual LQR, its sign flipped
    back from the paper's."""
    W = np.diag([1.0, 1.0, 1.0, 100.0, 100.0, 100.0]) if W is None else W
    V = 1e-4 * np.eye(C.shape[0]) if V is None else V
    return -lqr(A.T, C.T, W, V)[0].T


def _in_basis(Ak, Bk, Ck, Dk, C, basis, youla=None) -> Compensator:
    """The compensator given in the coordinates ``basis x`` (None: as is)."""
    S = np.eye(Ak.shape[0]) if basis is None else np.asarray(basis, dtype=float)
    Si = np.linalg.inv(S)
    return compensator_from_arrays(S @ Ak @ Si, S @ Bk, Ck @ Si, Dk, C, youla)


def lqg_compensator(A, B, Q, R, C=POSITIONS, W=None, V=None, basis=None, D=None) -> Compensator:
    """The LQG compensator measuring ``y = C e``: the LQR gain ``K`` of ``(Q, R)`` and the Kalman
    gain ``L`` (:func:`_kalman_gain`), ``x' = (A + B K - L C) x + L y``, ``u = K x + D y``
    (``D`` None: 0; a direct term makes it a compensator with feedthrough); given in the
    coordinates ``basis x`` (default: as is)."""
    C = np.asarray(C, dtype=float)
    K, _ = lqr(A, B, Q, R)
    L = _kalman_gain(A, C, W, V)
    Dk = np.zeros((2, C.shape[0])) if D is None else np.asarray(D, dtype=float)
    return _in_basis(A + B @ K - L @ C, L, K, Dk, C, basis)


def lqg_integral_compensator(A, B, Q, R, C=POSITIONS, q_int=(0.5, 0.5), W=None, V=None, basis=None) -> Compensator:
    """An LQG with integral action on the first two measured outputs (the radius and the phase):
    the Kalman filter of :func:`lqg_compensator` and the LQR gain ``[K_e, K_q]`` of the plant
    augmented with ``q' = (y_1, y_2)`` for ``diag(Q, q_int)`` and ``R``; order 8 with 3 outputs,
    above the plant's 6 (its two integrators the realization's Youla states)."""
    C = np.asarray(C, dtype=float)
    S = C[:2]
    Aa = np.block([[A, np.zeros((6, 2))], [S, np.zeros((2, 2))]])
    Ka, _ = lqr(Aa, np.vstack([B, np.zeros((2, 2))]), np.diag([*np.diag(Q), *q_int]), R)
    Ke, Kq = Ka[:, :6], Ka[:, 6:]
    L = _kalman_gain(A, C, W, V)
    Ak = np.block([[A + B @ Ke - L @ C, B @ Kq], [np.zeros((2, 8))]])
    Bk = np.vstack([L, np.eye(2, C.shape[0])])
    return _in_basis(Ak, Bk, Ka, np.zeros((2, C.shape[0])), C, basis)


def lead_lag_compensator(A, B, Q, R, gain=0.3, zeros=(-1.0, -1.0, -0.5), poles=(-3.0, -3.0, -5.0)) -> Compensator:
    """The LQR gain of ``(Q, R)`` with a third-order lead-lag filter ``gain prod(s - z) / prod(s
    - p)`` from the radius error to both fans (less thrust when outside): order 3, the state
    measured."""
    K, _ = lqr(A, B, Q, R)
    Al, Bl, Cl, Dl = ss.tf2ss(gain * np.poly(zeros), np.poly(poles))
    er = np.zeros((1, 6))
    er[0, 0] = 1.0
    both = -np.ones((2, 1))
    return compensator_from_arrays(Al, Bl @ er, both @ Cl, K + both @ Dl @ er)
