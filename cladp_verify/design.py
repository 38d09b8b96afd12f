"""Extrapolation points by design: E-optimal selection from a candidate cloud.

Choose N of the candidates to maximize ``lambda_min(sum_i w_i w_i' / rho_i)`` (the quantity
of `eq:PEFreeCond`) at the initial estimates ``theta_hat(0)``, ``Wa(0)``, ``Gamma(0)``:
the convex relaxation ``max lambda_min(sum_i l_i M_i)`` over ``0 <= l_i <= 1``,
``sum l_i = N`` (an SDP, cvxpy with Clarabel), rounded to the N largest weights and then
improved by single swaps while any swap raises the objective.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from . import actor, critic
from .extrapolation import PointTerms


def information(points: PointTerms, Rinv, theta, Wa, Gamma, nu) -> np.ndarray:
    """``M_i = w_i w_i' / rho_i`` at each candidate (N, L, L)."""
    u = actor.policy_at(Rinv, points.Bg, Wa, points.BgT_flat)
    w = points.c + np.einsum("ilp,p->il", points.A, theta) + np.einsum("ilm,im->il", points.Bg, u)
    rho = critic.normalization_at(w, Gamma, nu)
    return np.einsum("il,ik->ilk", w, w) / rho[:, None, None]


def _lmin(M: np.ndarray, idx) -> float:
    return float(np.linalg.eigvalsh(M[list(idx)].sum(axis=0))[0])


def e_optimal(M: np.ndarray, count: int, max_swaps: int = 200) -> dict:
    """Select ``count`` of the candidate information matrices ``M`` (C, L, L)."""
    import cvxpy as cp
    C, L, _ = M.shape
    if count > C:
        raise ValueError("more points requested than candidates")
    lam = cp.Variable(C)
    S: Any = sum(lam[i] * M[i] for i in range(C)) if C <= 400 else cp.reshape(M.reshape(C, L * L).T @ lam, (L, L), order="C")
    prob = cp.Problem(cp.Maximize(cp.lambda_min((S + S.T) / 2)), [lam >= 0, lam <= 1, cp.sum(lam) == count])
    prob.solve(solver=cp.CLARABEL)
    bound = float(prob.value)
    assert lam.value is not None          # feasible (l_i = N/C) and solved: cvxpy set the weights
    chosen = list(np.argsort(-lam.value)[:count])
    best = _lmin(M, chosen)
    rest = [i for i in range(C) if i not in chosen]
    for _ in range(max_swaps):            # single-swap local search after rounding
        improved = False
        for a in range(count):
            for b in range(len(rest)):
                trial = chosen.copy()
                trial[a] = rest[b]
                v = _lmin(M, trial)
                if v > best * (1 + 1e-12) + 1e-15:
                    chosen[a], rest[b] = rest[b], chosen[a]
                    best, improved = v, True
        if not improved:
            break
    return {"chosen": sorted(int(i) for i in chosen), "lambda_min": best, "relaxation_bound": bound,
            "status": prob.status}
