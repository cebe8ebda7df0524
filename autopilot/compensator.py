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
- **An output measured** (``C`` with fewer rows, e.g. an LQG on the positions), ``n_k >= n``, any
  ``D_k``: the exact observer-based structure of Alazard & Apkarian (1999). In the coordinates
  ``x_hat = T x_k`` the compensator is ``x_hat' = A x_hat + B u + K_f nu``, ``u = K_c x_hat +
  D_k nu`` with the innovation ``nu = y - C x_hat``, ``K_c = C_k T^{-1} + D_k C``, ``K_f = T B_k -
  B D_k``, where ``T`` solves the nonsymmetric Riccati equation

  .. math:: T A_k - (A + B D_k C) T + T B_k C T - B C_k = 0,

  i.e. ``[T; I]`` spans an ``n_k``-dimensional invariant subspace of the closed loop ``M = [[A +
  B D_k C, B C_k], [B_k C, A_k]]`` (``T = V_1 V_2^{-1}`` for a basis ``[V_1; V_2]``); its
  eigenvalues become those of ``A + B K_c``, the rest those of the estimator. The rule here: the
  state feedback takes the ``n_k`` slowest closed-loop poles (largest real part, conjugate pairs
  together), as an LQG's regulator is slower than its filter. For ``n_k > n`` the plant is first
  augmented with ``n_k - n`` fictitious unmeasured states ``f' = A_f f + E_f e + B_f u`` (its
  transfer function unchanged): the realization's Youla-type parameter (:func:`_youla_plant`).
  The conditions, each refused by name: such a subspace exists with ``V_2`` and ``T`` invertible,
  ``n_k >= n``, and the extra states named (or no more of them than outputs).

Either way the realization's transfer function from ``y`` to ``u`` is the compensator's
(:func:`realization_transfer`, checked on a frequency grid in ``tests/test_compensator.py``).
Not built: an output-measured compensator of order below ``n`` (a reduced-order observer),
refused by name.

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
    #: An output-measured compensator of order above the plant's: what its ``n_k - n`` extra states
    #: realize on the plant's side, ``f' = A_f f + E_f e + B_f u`` (:func:`observer_form`); None:
    #: integrators of the first ``n_k - n`` measured outputs (integral action, the common case).
    youla: tuple | None = None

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


def compensator_from_arrays(Ak, Bk, Ck, Dk, C=None, youla=None) -> Compensator:
    """A :class:`Compensator` whose matrices fit and are finite (else :class:`CompensatorError`
    naming the matrix and its shape). ``C`` None: the whole state measured (``I``). ``youla``:
    ``(A_f, E_f, B_f)`` for an output-measured compensator of order above 6 (the class's field)."""
    C = np.eye(N_STATE) if C is None else np.atleast_2d(np.asarray(C, dtype=float))
    p = C.shape[0]
    if C.ndim != 2 or C.shape[1] != N_STATE or not 1 <= p <= N_STATE:
        raise CompensatorError(f"the measured output map has shape {C.shape}: it must be p x {N_STATE}, 1 <= p <= 6")
    Ak = np.asarray(Ak, dtype=float)
    nk = Ak.shape[0] if Ak.size else 0
    what = f"order {nk}, {p} measured outputs, {N_INPUT} fans"
    if youla is not None:
        nf = nk - N_STATE
        if p == N_STATE and np.array_equal(C, np.eye(N_STATE)) or nf < 1:
            raise CompensatorError(f"youla_A/E/B describe the extra states of an output-measured compensator of order "
                                   f"above {N_STATE} (this one: order {nk}, {p} measured outputs)")
        fw = f"{nf} extra states over the plant's {N_STATE}"
        youla = (_matrix("youla_A", youla[0], (nf, nf), fw), _matrix("youla_E", youla[1], (nf, N_STATE), fw),
                 _matrix("youla_B", youla[2], (nf, N_INPUT), fw))
    return Compensator(_matrix("A", Ak, (nk, nk), what), _matrix("B", Bk, (nk, p), what),
                       _matrix("C", Ck, (N_INPUT, nk), what), _matrix("D", Dk, (N_INPUT, p), what),
                       _matrix("output", C, (p, N_STATE), what), youla)


def load_compensator(path) -> Compensator:
    """A compensator from an ``.npz`` file: keys ``A``, ``B``, ``C``, ``D`` (a python-control
    ``StateSpace`` saved as ``np.savez(f, A=sys.A, B=sys.B, C=sys.C, D=sys.D)``) and, optional,
    ``output`` (the measured output map, default the whole state) and, for an output-measured
    compensator of order above 6, ``youla_A``, ``youla_E``, ``youla_B`` (:attr:`Compensator.youla`)."""
    try:
        with np.load(path) as z:
            keys = set(z.files)
            missing = {"A", "B", "C", "D"} - keys
            if missing:
                raise CompensatorError(f"compensator file {path}: missing {', '.join(sorted(missing))} "
                                       f"(has {', '.join(sorted(keys)) or 'nothing'})")
            youla = None
            if keys & {"youla_A", "youla_E", "youla_B"}:
                if not {"youla_A", "youla_E", "youla_B"} <= keys:
                    raise CompensatorError(f"compensator file {path}: youla_A, youla_E and youla_B go together "
                                           f"(has {', '.join(sorted(keys & {'youla_A', 'youla_E', 'youla_B'}))})")
                youla = (z["youla_A"], z["youla_E"], z["youla_B"])
            return compensator_from_arrays(z["A"], z["B"], z["C"], z["D"], z["output"] if "output" in keys else None,
                                           youla)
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
    """The realization of the module notes: state feedback ``u = Kc z + Dy nu`` on ``z = (e_hat,
    q)``, the extra dynamics ``q' = Aq q + Bq e_hat + Bqu u (+ Kf_q nu)`` and, with an output
    measured, the observer gain ``Kf`` on the innovation ``nu = y - C e_hat`` (``e_hat' = A e_hat +
    B u + Kf_e nu``; ``Kf`` None: ``e_hat`` is measured, ``nu = 0``)."""

    Kc: np.ndarray
    Aq: np.ndarray
    Bq: np.ndarray
    Kf: np.ndarray | None
    C: np.ndarray
    T: np.ndarray | None = None  # the change of basis x_hat = T x_k (output measured)
    Bqu: np.ndarray | None = None  # the Youla states' input from the forces (an order above n); None: 0
    Dy: np.ndarray | None = None  # the static term on the innovation (D_k != 0, output measured); None: 0

    @property
    def n_extra(self) -> int:
        return self.Aq.shape[0]

    def augmented(self, A, B) -> tuple[np.ndarray, np.ndarray]:
        """``(A_z, B_z)`` of ``z = (e, q)`` with ``e`` the plant's error: what the RHC predicts
        (the innovation, unknown ahead, taken as zero)."""
        nq = self.n_extra
        Az = np.block([[A, np.zeros((N_STATE, nq))], [self.Bq, self.Aq]])
        Bqu = np.zeros((nq, N_INPUT)) if self.Bqu is None else self.Bqu
        return Az, np.vstack([B, Bqu])


def _pole_order(ev: np.ndarray) -> np.ndarray:
    """Indices of ``ev`` slowest first (largest real part), a conjugate pair kept adjacent."""
    return np.lexsort((np.abs(ev.imag), -np.round(ev.real, 12)))


def _slowest_closed(ev: np.ndarray, nk: int, exclude=()) -> np.ndarray:
    """The ``nk`` slowest of the poles ``ev`` closed under conjugation: slowest first, a pair taken
    whole or passed over for a slower-ranked real pole when only one place is left;
    :class:`CompensatorError` when no such choice exists."""
    keep = [i for i, lam in enumerate(ev) if not any(abs(lam - x) < 1e-9 * max(1.0, abs(x)) for x in exclude)]
    ev = ev[keep]
    order, taken, i = _pole_order(ev), [], 0
    while len(taken) < nk and i < len(order):
        lam = ev[order[i]]
        pair = abs(lam.imag) > 1e-9
        if not pair or len(taken) + 2 <= nk:
            taken += [lam] + ([ev[order[i + 1]]] if pair else [])
        i += 2 if pair else 1
    if len(taken) != nk:
        raise CompensatorError(f"the observer-based structure needs {nk} closed-loop poles closed under conjugation "
                               f"for the state feedback: the loop's {len(ev)} poles leave no such choice")
    return np.array(taken)


def _youla_plant(comp: Compensator, A, B):
    """The plant augmented with the compensator's ``n_k - n`` extra states as fictitious,
    unmeasured states ``f' = A_f f + E_f e + B_f u`` (``C_a = [C, 0]``): nothing of the plant
    depends on them, so its transfer function from ``u`` to ``y`` is unchanged and its order is the
    compensator's (Alazard & Apkarian's augmented plant for a compensator of higher order). Default
    (``comp.youla`` None): integrators of the first ``n_k - n`` measured outputs, ``A_f = 0``,
    ``E_f`` those rows of ``C``, ``B_f = 0``; then an LQG with integral action on those outputs is
    realized with its own augmented LQR gain as the state feedback."""
    nf, p = comp.order - N_STATE, comp.C.shape[0]
    if comp.youla is not None:
        Af, Ef, Bf = comp.youla
    elif nf <= p:
        Af, Ef, Bf = np.zeros((nf, nf)), comp.C[:nf], np.zeros((nf, N_INPUT))
    else:
        raise CompensatorError(f"an output-measured compensator of order {comp.order} has {nf} states over the "
                               f"plant's {N_STATE} but measures only {p} outputs: give what its extra states realize "
                               "(youla_A, youla_E, youla_B; docs/compensators.md)")
    Aa = np.block([[A, np.zeros((N_STATE, nf))], [Ef, Af]])
    return Aa, np.vstack([B, Bf]), np.hstack([comp.C, np.zeros((p, nf))]), Af, Ef, Bf


def observer_form(comp: Compensator, A, B) -> ObserverForm:
    """The compensator as a generalized observer followed by state feedback (module notes);
    :class:`CompensatorError` names a condition that fails."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    check_stabilizing(comp, A, B)
    if comp.measures_state:
        return ObserverForm(np.hstack([comp.Dk, comp.Ck]), comp.Ak, comp.Bk, None, comp.C)
    n, nk = N_STATE, comp.order
    if nk < n:
        raise CompensatorError(f"an output-measured compensator (C has {comp.C.shape[0]} rows) of order {nk} below "
                               f"the plant's {n}: the observer-based structure needs order >= {n} (a reduced-order "
                               "observer is not built)")
    if nk > n:
        Aa, Ba, Ca, Af, Ef, Bf = _youla_plant(comp, A, B)
    else:
        Aa, Ba, Ca, Af, Ef, Bf = A, B, comp.C, None, None, None
    D = comp.Dk
    M = np.block([[Aa + Ba @ D @ Ca, Ba @ comp.Ck], [comp.Bk @ Ca, comp.Ak]])
    T = _riccati_basis(M, nk, () if Af is None else np.linalg.eigvals(Af))
    # x_hat = T x_k: u = Ck x_k + D y = Kc x_hat + D (y - C_a x_hat), x_hat' = A_a x_hat + B_a u + Kf nu
    Kc = comp.Ck @ np.linalg.inv(T) + D @ Ca
    Kf = T @ comp.Bk - Ba @ D
    Dy = D.copy() if np.any(D != 0.0) else None
    if nk == n:
        return ObserverForm(Kc, np.zeros((0, 0)), np.zeros((0, n)), Kf, comp.C, T, Dy=Dy)
    nf = nk - n
    return ObserverForm(Kc, Af, Ef, Kf, comp.C, T, Bqu=Bf, Dy=Dy)


def _riccati_basis(M: np.ndarray, nk: int, fictitious=()) -> np.ndarray:
    """``T`` of the nonsymmetric Riccati equation: ``[T; I]`` spans the invariant subspace of the
    closed loop ``M`` (plant first, then the compensator's ``nk`` states) of its ``nk`` slowest
    poles (module notes); :class:`CompensatorError` names the condition that fails."""
    ev = np.linalg.eigvals(M)
    chosen = _slowest_closed(ev, nk, fictitious)  # the Youla states' own poles stay the estimator's
    def select(x, y=None):  # the real Schur form's sort (scipy passes re, im or one complex): the chosen first
        lam = complex(x) if y is None else complex(x, y)
        return bool(np.min(np.abs(chosen - lam)) < 1e-8 * max(1.0, abs(lam)))

    _, Z, sdim = sla.schur(M, output="real", sort=select)
    if sdim != nk:
        raise CompensatorError(f"the closed loop's {nk} slowest poles do not span an invariant subspace of "
                               f"dimension {nk} (found {sdim})")
    npl = M.shape[0] - nk
    V1, V2 = Z[:npl, :nk], Z[npl:, :nk]
    if np.linalg.cond(V2) > 1e10:
        raise CompensatorError("the observer-based structure does not exist for this compensator: the invariant "
                               f"subspace of its slowest poles has a singular compensator block (cond {np.linalg.cond(V2):.3g})")
    T = V1 @ np.linalg.inv(V2)
    if np.linalg.cond(T) > 1e10:
        raise CompensatorError("the observer-based structure does not exist for this compensator: the change of "
                               f"basis T solving the Riccati equation is singular (cond {np.linalg.cond(T):.3g})")
    return T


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
    Az, Bz = real.augmented(A, B)  # x_hat' = A_z x_hat + B_z u + Kf nu, u = Kc x_hat + Dy nu, nu = y - C_a x_hat
    Ca = np.hstack([real.C, np.zeros((real.C.shape[0], nq))])
    Dy = np.zeros((N_INPUT, Ca.shape[0])) if real.Dy is None else real.Dy
    Ku = real.Kc - Dy @ Ca
    Acl = Az + Bz @ Ku - real.Kf @ Ca
    return Dy + Ku @ np.linalg.solve(s * np.eye(n + nq) - Acl, Bz @ Dy + real.Kf)
