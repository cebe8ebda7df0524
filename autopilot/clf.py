"""Sontag's CLF controller and its finite-horizon inverse optimality (Theorem 1, eqs. 8-11).

For a control-affine system ``xdot = f(x) + g(x) u`` with a control Lyapunov function ``V``,
write ``a(x) = L_f V(x) = grad V . f``, ``b(x) = L_g V(x) = g' grad V`` (a vector in R^m) and

.. math::
    s(x) = 1 + \\frac{a + \\sqrt{a^2 + (b'b)^2}}{b'b} \\;(b \\neq 0), \\qquad s(x) = 1 \\;(b = 0)
    \\qquad (8)

    u = k_\\gamma(x) = -\\gamma\\, s(x)\\, L_g V(x) \\qquad (9)

For ``gamma >= 1/2``, V decreases along the closed loop; for ``gamma >= 1``, ``k_gamma`` is optimal
for the finite-horizon cost (eq. 11)

.. math:: J = \\int_0^T W(x, \\gamma/2) + \\frac{1}{\\gamma} u' R(x) u \\, dt + V(x(T)),
    \\qquad R(x) = \\frac{I}{2 s(x)}, \\qquad W(x, \\gamma) = -\\dot V \\text{ under } k_\\gamma,

with optimal value ``V(x(0))``.

References
----------
Murray, Dunbar, Olfati-Saber, Cremean, Theorem 1; E. D. Sontag, "A universal construction of
Artstein's theorem on nonlinear stabilization", Systems & Control Letters 13 (1989).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["SontagController"]


@dataclass(frozen=True)
class SontagController:
    """``u = k_gamma(x)`` for ``xdot = f(x) + g(x) u`` and a CLF ``V`` (eqs. 8-9).

    Parameters
    ----------
    f : callable ``x -> (n,)``
    g : callable ``x -> (n, m)``
    V : callable ``x -> float``
    grad_V : callable ``x -> (n,)``
    gamma : float
        Gain; ``>= 1/2`` for stability, ``>= 1`` for the inverse-optimality of Theorem 1.
    """

    f: Callable
    g: Callable
    V: Callable
    grad_V: Callable
    gamma: float = 1.0

    def __post_init__(self):
        if not (np.isfinite(self.gamma) and self.gamma > 0.0):
            raise ValueError(f"gamma={self.gamma!r} must be finite and > 0")

    def lie(self, x) -> tuple[float, np.ndarray]:
        """``(a, b) = (L_f V(x), L_g V(x))``."""
        x = np.asarray(x, dtype=float)
        dV = np.asarray(self.grad_V(x), dtype=float)
        a = float(dV @ np.asarray(self.f(x), dtype=float))
        b = np.atleast_2d(np.asarray(self.g(x), dtype=float).reshape(x.size, -1)).T @ dV
        return a, b

    def s(self, x) -> float:
        """eq. 8."""
        a, b = self.lie(x)
        bb = float(b @ b)
        if bb == 0.0:
            return 1.0
        return 1.0 + (a + np.hypot(a, bb)) / bb

    def control(self, x, gamma: float | None = None) -> np.ndarray:
        """eq. 9: ``-gamma s(x) L_g V(x)``."""
        g_ = self.gamma if gamma is None else gamma
        _, b = self.lie(x)
        return -g_ * self.s(x) * b

    def V_dot(self, x, u) -> float:
        a, b = self.lie(x)
        return a + float(np.asarray(u) @ b)

    def W(self, x, gamma: float) -> float:
        """``W(x, gamma) = -Vdot`` under ``k_gamma`` (the loss of Theorem 1)."""
        return -self.V_dot(x, self.control(x, gamma))

    def R(self, x) -> np.ndarray:
        """``R(x) = I / (2 s(x))``."""
        _, b = self.lie(x)
        return np.eye(b.size) / (2.0 * self.s(x))

    def running_cost(self, x, u) -> float:
        """The integrand of eq. 11: ``W(x, gamma/2) + (1/gamma) u'R(x)u``."""
        u = np.asarray(u, dtype=float)
        return self.W(x, 0.5 * self.gamma) + float(u @ self.R(x) @ u) / self.gamma

    def closed_loop(self, x) -> np.ndarray:
        """``f(x) + g(x) k_gamma(x)``."""
        x = np.asarray(x, dtype=float)
        G = np.asarray(self.g(x), dtype=float).reshape(x.size, -1)
        return np.asarray(self.f(x), dtype=float) + G @ self.control(x)
