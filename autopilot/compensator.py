r"""A dynamic compensator as the specification (issue 28): its checks and its realization as a
generalized observer followed by state feedback. Pure (no I/O but :func:`load_compensator`, which
reads the file it is given; no clock).

A compensator on the linearized plant (eq. 20, ``e' = A e + B u``, ``u`` the force about the trim,
the paper's sign convention ``u = K x``) measures ``y = C e`` and commands

.. math:: \dot x_k = A_k x_k + B_k y, \qquad u = C_k x_k + D_k y.

Notes
-----
The paper's closing section: "realize the controller as a generalized observer followed by state
feedback ... extend the observer to the constrained nonlinear system and use the state space
control gains to generate the cost function". :func:`observer_form` does that in two cases:

- **The state measured** (``C = I``, the autopilot's sensor: position, heading and rates). The
  observer is the identity, ``e_hat = y``, and the compensator's states are extra dynamics driven
  by it (a Youla-type parameter of order ``n_k``: integrators, a lead-lag filter), ``q' = A_k q +
  B_k e_hat``. The state feedback acts on the augmented state, ``u = [D_k, C_k] (e_hat, q)``.
- **An output measured** (``C`` with fewer rows, e.g. an LQG on the positions), ``n_k = n`` and
  ``D_k = 0``: the exact observer-based structure of Alazard & Apkarian (1999). In the
  coordinates ``x_hat = T x_k`` the compensator is ``x_hat' = A x_hat + B u + K_f (y - C x_hat)``,
  ``u = K_c x_hat`` with ``K_c = C_k T^{-1}``, ``K_f = T B_k``, where ``T`` solves the nonsymmetric
  Riccati equation

  .. math:: T A_k - A T + T B_k C T - B C_k = 0,

  i.e. ``[T; I]`` spans an ``n``-dimensional invariant subspace of the closed loop
  ``M = [[A, B C_k], [B_k C, A_k]]`` (``T = V_1 V_2^{-1}`` for a basis ``[V_1; V_2]``); its
  eigenvalues become those of ``A + B K_c``, the rest those of the estimator ``A - K_f C``. The
  rule here: the state feedback takes the ``n`` slowest closed-loop poles (largest real part,
  conjugate pairs together), as an LQG's regulator is slower than its filter. The conditions,
  each refused by name: such a subspace exists with ``V_2`` invertible and ``T`` invertible.

Either way the realization's transfer function from ``y`` to ``u`` is the compensator's
(:func:`realization_transfer`, checked on a frequency grid in ``tests/test_compensator.py``).
Not built: an output-measured compensator of order other than ``n`` or with ``D_k != 0`` (the
Youla parameter of the general structure), refused by name.

References
----------
D. Alazard, P. Apkarian, "Exact observer-based structures for arbitrary compensators", Int. J.
Robust Nonlinear Control 9(2), 1999. Murray, Dunbar, Olfati-Saber, Cremean, section 5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

__all__ = ["Compensator", "CompensatorError", "ObserverForm", "compensator_from_arrays", "load_compensator",
           "closed_loop", "check_stabilizing", "observer_form", "realization_transfer"]

N_STATE, N_INPUT = 6, 2  # eq. 17's error state and the fans


class CompensatorError(ValueError):
    """A compensator that cannot be the specification: the condition it fails is named."""


@dataclass(frozen=True)
class Compensator:
    """``x_k' = Ak x_k + Bk y``, ``u = Ck x_k + Dk y``, ``y = C e`` (module notes)."""

    Ak: np.ndarray
    Bk: np.ndarray
    Ck: np.ndarray
    Dk: np.ndarray
    C: np.ndarray

    @property
    def order(self) -> int:
        return self.Ak.shape[0]

    @property
    def measures_state(self) -> bool:
        """``y = e``: the whole error state measured."""
        return self.C.shape == (N_STATE, N_STATE) and np.array_equal(self.C, np.eye(N_STATE))

    def transfer(self, s: complex) -> np.ndarray:
        """``Dk + Ck (s I - Ak)^{-1} Bk``: from ``y`` to ``u``, shape ``(2, p)``."""
        n = self.order
        if n == 0:
            return self.Dk.astype(complex)
        return self.Dk + self.Ck @ np.linalg.solve(s * np.eye(n) - self.Ak, self.Bk)


def _matrix(name: str, M, shape: tuple[int, int], what: str) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.size == 0 and 0 in shape:
        return np.zeros(shape)
    M = np.atleast_2d(M)
    if M.shape != shape:
        raise CompensatorError(f"compensator matrix {name} has shape {M.shape}, expected {shape} ({what})")
    if not np.all(np.isfinite(M)):
        raise CompensatorError(f"compensator matrix {name} has a non-finite entry")
    return M


def compensator_from_arrays(Ak, Bk, Ck, Dk, C=None) -> Compensator:
    """A :class:`Compensator` whose matrices fit and are finite (else :class:`CompensatorError`
    naming the matrix and its shape). ``C`` None: the whole state measured (``I``)."""
    C = np.eye(N_STATE) if C is None else np.atleast_2d(np.asarray(C, dtype=float))
    p = C.shape[0]
    if C.ndim != 2 or C.shape[1] != N_STATE or not 1 <= p <= N_STATE:
        raise CompensatorError(f"the measured output map has shape {C.shape}: it must be p x {N_STATE}, 1 <= p <= 6")
    Ak = np.asarray(Ak, dtype=float)
    nk = Ak.shape[0] if Ak.size else 0
    what = f"order {nk}, {p} measured outputs, {N_INPUT} fans"
    return Compensator(_matrix("A", Ak, (nk, nk), what), _matrix("B", Bk, (nk, p), what),
                       _matrix("C", Ck, (N_INPUT, nk), what), _matrix("D", Dk, (N_INPUT, p), what),
                       _matrix("output", C, (p, N_STATE), what))


def load_compensator(path) -> Compensator:
    """A compensator from an ``.npz`` file: keys ``A``, ``B``, ``C``, ``D`` (a python-control
    ``StateSpace`` saved as ``np.savez(f, A=sys.A, B=sys.B, C=sys.C, D=sys.D)``) and, optional,
    ``output`` (the measured output map, default the whole state)."""
    try:
        with np.load(path) as z:
            keys = set(z.files)
            missing = {"A", "B", "C", "D"} - keys
            if missing:
                raise CompensatorError(f"compensator file {path}: missing {', '.join(sorted(missing))} "
                                       f"(has {', '.join(sorted(keys)) or 'nothing'})")
            return compensator_from_arrays(z["A"], z["B"], z["C"], z["D"], z["output"] if "output" in keys else None)
    except (OSError, ValueError) as exc:
        if isinstance(exc, CompensatorError):
            raise
        raise CompensatorError(f"compensator file {path}: {exc}") from exc


def closed_loop(comp: Compensator, A, B) -> np.ndarray:
    """The closed loop with the linearized plant, state ``(e, x_k)``:
    ``[[A + B Dk C, B Ck], [Bk C, Ak]]``."""
    return np.block([[A + B @ comp.Dk @ comp.C, B @ comp.Ck], [comp.Bk @ comp.C, comp.Ak]])


def check_stabilizing(comp: Compensator, A, B) -> None:
    """:class:`CompensatorError` when the compensator does not stabilize the linearization,
    naming the closed-loop pole with the largest real part."""
    poles = np.linalg.eigvals(closed_loop(comp, A, B))
    worst = poles[np.argmax(poles.real)]
    if worst.real >= 0.0:
        raise CompensatorError(f"the compensator does not stabilize the linearization: closed-loop pole "
                               f"{worst:.4g} has a real part >= 0")


@dataclass(frozen=True)
class ObserverForm:
    """The realization of the module notes: state feedback ``u = Kc z`` on ``z = (e_hat, q)``,
    the extra dynamics ``q' = Aq q + Bq e_hat`` and, with an output measured, the observer gain
    ``Kf`` (``e_hat' = A e_hat + B u + Kf (y - C e_hat)``; None: ``e_hat`` is measured)."""

    Kc: np.ndarray
    Aq: np.ndarray
    Bq: np.ndarray
    Kf: np.ndarray | None
    C: np.ndarray
    T: np.ndarray | None = None  # the change of basis x_hat = T x_k (output measured)

    @property
    def n_extra(self) -> int:
        return self.Aq.shape[0]

    def augmented(self, A, B) -> tuple[np.ndarray, np.ndarray]:
        """``(A_z, B_z)`` of ``z = (e, q)`` with ``e`` the plant's error: what the RHC predicts."""
        nq = self.n_extra
        Az = np.block([[A, np.zeros((N_STATE, nq))], [self.Bq, self.Aq]])
        return Az, np.vstack([B, np.zeros((nq, N_INPUT))])


def _pole_order(ev: np.ndarray) -> np.ndarray:
    """Indices of ``ev`` slowest first (largest real part), a conjugate pair kept adjacent."""
    return np.lexsort((np.abs(ev.imag), -np.round(ev.real, 12)))


def observer_form(comp: Compensator, A, B) -> ObserverForm:
    """The compensator as a generalized observer followed by state feedback (module notes);
    :class:`CompensatorError` names a condition that fails."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    check_stabilizing(comp, A, B)
    if comp.measures_state:
        return ObserverForm(np.hstack([comp.Dk, comp.Ck]), comp.Ak, comp.Bk, None, comp.C)
    n, nk = N_STATE, comp.order
    if nk != n or np.any(comp.Dk != 0.0):
        raise CompensatorError(f"an output-measured compensator (C has {comp.C.shape[0]} rows) must have order "
                               f"{n} and D = 0 for the observer-based structure (order {nk}, max |D| "
                               f"{np.abs(comp.Dk).max() if comp.Dk.size else 0.0:.3g}): its Youla parameter is not built")
    M = closed_loop(comp, A, B)
    ev = np.linalg.eigvals(M)
    order = _pole_order(ev)
    chosen = ev[order[:n]]
    if n < len(ev) and abs(ev[order[n - 1]].imag) > 1e-9 and np.isclose(ev[order[n]], np.conj(ev[order[n - 1]])):
        raise CompensatorError("the observer-based structure needs the n slowest closed-loop poles without splitting "
                               f"a conjugate pair (pole {n} is {ev[order[n - 1]]:.4g}, pole {n + 1} its conjugate)")

    def select(x, y=None):  # the real Schur form's sort (scipy passes re, im or one complex): the chosen first
        lam = complex(x) if y is None else complex(x, y)
        return bool(np.min(np.abs(chosen - lam)) < 1e-8 * max(1.0, abs(lam)))

    _, Z, sdim = sla.schur(M, output="real", sort=select)
    if sdim != n:
        raise CompensatorError(f"the closed loop's {n} slowest poles do not span an invariant subspace of "
                               f"dimension {n} (found {sdim})")
    V1, V2 = Z[:n, :n], Z[n:, :n]
    if np.linalg.cond(V2) > 1e10:
        raise CompensatorError("the observer-based structure does not exist for this compensator: the invariant "
                               f"subspace of its slowest poles has a singular compensator block (cond {np.linalg.cond(V2):.3g})")
    T = V1 @ np.linalg.inv(V2)
    if np.linalg.cond(T) > 1e10:
        raise CompensatorError("the observer-based structure does not exist for this compensator: the change of "
                               f"basis T solving the Riccati equation is singular (cond {np.linalg.cond(T):.3g})")
    Kc, Kf = comp.Ck @ np.linalg.inv(T), T @ comp.Bk
    return ObserverForm(np.real_if_close(Kc).real, np.zeros((0, 0)), np.zeros((0, n)), np.real(Kf), comp.C, T)


def realization_transfer(real: ObserverForm, A, B, s: complex) -> np.ndarray:
    """The realization's transfer function from ``y`` to ``u`` at ``s``: what the observer and
    the state feedback make of the measurement (compare :meth:`Compensator.transfer`)."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n, nq = N_STATE, real.n_extra
    if real.Kf is None:  # e_hat = y; q' = Aq q + Bq y; u = Kc (y, q)
        Ke, Kq = real.Kc[:, :n], real.Kc[:, n:]
        if nq == 0:
            return Ke.astype(complex)
        return Ke + Kq @ np.linalg.solve(s * np.eye(nq) - real.Aq, real.Bq)
    Acl = A + B @ real.Kc - real.Kf @ real.C  # x_hat' = Acl x_hat + Kf y, u = Kc x_hat
    return real.Kc @ np.linalg.solve(s * np.eye(n) - Acl, real.Kf)
