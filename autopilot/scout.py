"""The way round: candidate plans that wind differently, compared where a plan commits (pure).

The RHC's problem is not convex in the angles: a plan that turns the heading (or goes round the
obstacle) one way and a plan that turns it the other way are two local optima, and the real-time
iteration keeps whichever its first plan found. Both angle conventions are local (issue 25: a
start pointing at the obstacle cost 2.9x the whole-window optimum by turning the heading the
costly way). So where a plan commits, the controller scouts:

1. the candidates' forces over the horizon: the warm start (the previous plan shifted, if any),
   the trim held, and the saturated discrete LQR law ``U = clip(U_r + K (e + 2 pi o))`` flown on
   the prediction model with the angle errors offset by ``o = (a, b)`` full turns in ``beta`` and
   ``theta``, ``a, b in {-1, 0, 1}`` (9): each way round the obstacle, each way of turning;
2. each candidate's nonlinear rollout scored by the RHC's own objective on it
   (:func:`~rhcflight.autopilot.sqp.plan_cost`: the summary's wrapped stage cost, the terminal
   CLF ``P_T`` and the floor's slack penalty) plus :data:`WALL_WEIGHT` per metre through the
   wall (:func:`scout_cost`);
3. every candidate refined by :data:`FIRST_ROUND` real-time iterations of the RHC's QP about its
   own nominal and scored again on its rollout, then the best :data:`REFINED` of them to
   ``cold_iterations`` in all; the best plan is the tick's. (A raw score says little of what the
   QP makes of a start that runs into the wall: from one start the trim held scored 9808 raw, a
   plan of 44.5 refined; refining only the best raw candidates left one flight at 1.31x.) A tail flown past the horizon
   by the LQR law and scored too (5-20 s) chose no better on the sweep's worst flights and made
   one worse (60.4 -> 66.6): the terminal CLF is the horizon's end here too.

Not with a time budget (the real-time autopilot's default): there a scouting tick would overrun
the deadline, and the controller plans as it did before scouting existed.

Up to 11 candidates, each given :data:`FIRST_ROUND` QP iterations, :data:`REFINED` of them the
rest: ~25 QPs, many of them hard (DAQP); Example 2's cold tick took 38-89 ms scouting against 7-14
ms without (``make bench``), ~10 ms scouting since the rollouts are compiled (``kernels.rk4_rollout``
through :attr:`PlanProblem.rollout_fn <rhcflight.autopilot.sqp.PlanProblem>`; they are batched, one
RK4 pass for all candidates; ``docs/results.md``). The RHC scouts at a cold plan (the first tick, a new
circle, the first plan after a fallback) and, with ``scout_ratio`` set (off by default), when a
warm plan's objective exceeds ``scout_ratio`` times what the terminal cost predicts for its
initial error (``e_0' P_T e_0``, the LQR's cost-to-go: far above it the plan is fighting its way
round, not converging), at most once every ``scout_period_s``. Off by default because a scouting
tick takes 10-100 ms of CPU where a warm tick takes under 3 (the 200-flight sweep with it: 16 warm
ticks over 3 ms of CPU, up to 100 ms) and, on the 40 flights of ``rhc-optimum --sweep 40 --seed
7``, it changed no flight's cost.
"""

from __future__ import annotations

import numpy as np

from .plan import NoPlan, Plan
from .sqp import PlanProblem, floor_excess, plan_cost
from rhcflight.common.vehicle import wrap_angle

__all__ = ["TURNS", "REFINED", "candidate_forces", "scout_cost", "scout", "far_from_the_clf"]

#: The full-turn offsets of the LQR candidates, each angle.
TURNS = (-1, 0, 1)
#: QP iterations every candidate gets in the first round, and how many finalists then get the rest.
FIRST_ROUND, REFINED = 2, 2

#: The scouting's extra price per metre of predicted floor violation per node: far above any
#: tracking cost a way round saves, so that no candidate through the wall is chosen (the QP's own
#: soft floor, ``slack_weight``, is exact only while the constraint's multiplier stays below it).
WALL_WEIGHT = 1e4

_OFFSETS = 2.0 * np.pi * np.array([(0.0, a, b, 0.0, 0.0, 0.0) for a in TURNS for b in TURNS])


def candidate_forces(pb: PlanProblem, K: np.ndarray, Z: np.ndarray, Zr0: np.ndarray, warm_U=None) -> np.ndarray:
    """The candidates' forces, shape ``(C, N, 2)``: the warm start (if given), the trim held, then
    the 9 LQR closed loops (module docstring), flown together in one batched rollout.

    ``Zr0`` are the reference nodes on the initial error's branch (``Z - Zr0[0]`` is the wrapped
    initial error); along each closed loop the error is continuous, so the turns stay taken."""
    N, f_max = pb.N, pb.force_limits
    C = len(_OFFSETS)
    U = np.empty((C, N, 2))
    z = np.tile(Z, (C, 1))
    for k in range(N):
        d = z - Zr0[k] + _OFFSETS
        U[:, k] = np.clip(pb.Ur + d @ K.T, 0.0, f_max)
        z = pb.rollout(z, U[:, k:k + 1])[:, 1]
    head = [np.tile(pb.Ur, (N, 1))]
    if warm_U is not None:
        head.insert(0, np.asarray(warm_U, dtype=float))
    return np.concatenate([np.stack(head), U])


def scout_cost(pb: PlanProblem, Zs: np.ndarray, Us: np.ndarray, Zr0: np.ndarray) -> np.ndarray:
    """Plans ``(Zs, Us)`` (batched) scored by the RHC's objective on their rollouts plus
    :data:`WALL_WEIGHT` per metre of floor (or fence) violation per node."""
    return plan_cost(pb, Zs, Us, Zr0) + WALL_WEIGHT * floor_excess(pb, Zs[..., 1:, :]).sum(axis=-1)


def _iterate(pb: PlanProblem, Z, e0, Zr0, u_fixed, Zbar, Ubar, iterations: int):
    """``iterations`` real-time iterations of the QP from the nominal ``(Zbar, Ubar)``: the last
    plan and its :func:`scout_cost` (``(NoPlan, inf)`` when a QP failed)."""
    planned: Plan | NoPlan = NoPlan("no iteration")
    for _ in range(iterations):
        planned = pb.solve_qp(Z, e0, Zr0, Zbar, Ubar, u_fixed)
        if not planned.ok:
            return planned, np.inf
        Zbar, Ubar = planned.Z, planned.U
    return planned, float(scout_cost(pb, pb.rollout(Z, planned.U), planned.U, Zr0))


def scout(pb: PlanProblem, K: np.ndarray, Z, e0, Zr0, u_fixed, warm_U, iterations: int) -> tuple[Plan | NoPlan, dict]:
    """The best refined candidate's plan (module docstring) and what the scouting saw: the
    candidates' scores before refining, after the first round, the finalists' and which won."""
    U = candidate_forces(pb, K, Z, Zr0, warm_U)
    if u_fixed is not None:
        U[:, 0] = u_fixed
    Zs = pb.rollout(Z, U)
    J0 = scout_cost(pb, Zs, U, Zr0)
    # round 1: every candidate, FIRST_ROUND iterations (a raw score says little of what the QP
    # makes of a start that runs into the wall); round 2: the finalists, to ``iterations`` in all
    first = {c: _iterate(pb, Z, e0, Zr0, u_fixed, Zs[c].copy(), U[c].copy(), FIRST_ROUND) for c in range(len(U))}
    finalists = sorted(first, key=lambda c: first[c][1])[:REFINED]
    final = {}
    for c in finalists:
        planned, J = first[c]
        if planned.ok and iterations > FIRST_ROUND:
            planned, J = _iterate(pb, Z, e0, Zr0, u_fixed, planned.Z, planned.U, iterations - FIRST_ROUND)
        final[c] = (planned, J)
    best = min(final, key=lambda c: final[c][1])
    seen = {"candidates": len(U), "scores": J0.tolist(), "first_round": {c: v[1] for c, v in first.items()},
            "refined": {c: v[1] for c, v in final.items()}, "chosen": best}
    return final[best][0], seen


#: A plan's objective below this never sends it scouting (near the circle the ratio is noise).
SCOUT_FLOOR = 1.0


def far_from_the_clf(planned: Plan, Zr: np.ndarray, Qd, Rd, P_T, Ur, ratio: float) -> bool:
    """A plan's objective (its own predictions, wrapped errors) above ``ratio`` times what the
    terminal cost predicts for its initial error, ``e_0' P_T e_0`` (the LQR's cost-to-go, the CLF),
    and above :data:`SCOUT_FLOOR`: the plan is fighting its way round, not converging (on
    Example 2's flight the two agree within 10% from 2 s on; a flight stuck at the wall ran 2-4x)."""
    d = planned.Z - Zr
    d[:, 1:3] = wrap_angle(d[:, 1:3])
    v = planned.U - Ur
    J = (np.einsum("ki,ij,kj->", d[:-1], Qd, d[:-1]) + np.einsum("ki,ij,kj->", v, Rd, v) + float(d[-1] @ P_T @ d[-1]))
    V = float(d[0] @ P_T @ d[0])
    return bool(J > ratio * V and J > SCOUT_FLOOR)
