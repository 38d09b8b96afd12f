"""Certificates of the learned controller: a local exponential-stability certificate by an
LMI, a region-of-attraction estimate of the learned value function, and optimality gaps.

Every LMI solution is checked numerically with eigenvalues before it is reported.
"""
from __future__ import annotations

import functools

import numpy as np

from . import actor
from .arithmetic import positive_definite_exactly
from .model import sigma_g

BISECTION_STEPS = 40


def decay_lmi_feasible(A: np.ndarray, alpha: float, margin: float = 1e-7):
    """Find ``P`` with ``A'P + PA + 2 alpha P << 0`` and ``P >> I`` (cvxpy, Clarabel).

    Returns ``P`` when the solver finds one *and* the eigenvalue check confirms it, else None.
    """
    import cvxpy as cp
    n = A.shape[0]
    prob, A_par, alpha_par, margin_par, P = _decay_lmi(n)
    A_par.value, alpha_par.value, margin_par.value = np.asarray(A, float), float(alpha), float(margin)
    import warnings
    try:
        with warnings.catch_warnings():      # "solution may be inaccurate": the eigenvalue check below decides
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL, warm_start=False)     # from the previous solution: history-dependent bits
    except cp.error.SolverError:
        return None
    if prob.status not in ("optimal", "optimal_inaccurate") or P.value is None:
        return None
    Pv = (P.value + P.value.T) / 2
    Mv = A.T @ Pv + Pv @ A + 2 * alpha * Pv
    if np.linalg.eigvalsh(Pv)[0] < 1 - 1e-6 or np.linalg.eigvalsh((Mv + Mv.T) / 2)[-1] >= 0:
        return None
    return Pv


@functools.cache
def _decay_lmi(n: int) -> tuple:
    """The decay LMI of size ``n`` as a cvxpy problem of parameters ``A``, ``alpha`` and
    ``margin`` (disciplined parametrized programming: cvxpy reduces it to the solver's form
    once, and each solve after the first only fills in the numbers, where building the
    problem anew took most of a solve's time). Built once per size and process; returns
    ``(problem, A, alpha, margin, P)``. It is solved with ``warm_start=False``: cvxpy's
    default starts from the previous solve's solution, which would make a run's
    certificate depend on the runs before it in the process (a sweep's row would not be
    the run alone)."""
    import cvxpy as cp
    A, alpha, margin = cp.Parameter((n, n)), cp.Parameter(), cp.Parameter()
    P = cp.Variable((n, n), symmetric=True)
    M = A.T @ P + P @ A + 2 * alpha * P
    cons = [P >> np.eye(n), (M + M.T) / 2 << -margin * np.eye(n)]
    return cp.Problem(cp.Minimize(cp.trace(P)), cons), A, alpha, margin, P


def decay_rate(A: np.ndarray, tol: float = 1e-4) -> dict:
    """Largest ``alpha`` for which the decay LMI is feasible, within ``tol`` relative. The
    LMI is feasible exactly for ``alpha < -max Re eig(A)`` (``A + alpha I`` Hurwitz has a
    Lyapunov matrix), so the LMI is first solved at ``(1 - tol/2)`` times that bound; only
    when the solver or the eigenvalue check refuses it (a defective or ill-conditioned A)
    is the largest feasible alpha found by bisection. Returns ``alpha``, the certificate
    ``P`` and the eigenvalue bound for comparison."""
    eig_bound = float(-np.max(np.linalg.eigvals(A).real))
    if eig_bound > 0:
        alpha = eig_bound * (1 - tol / 2)
        P = decay_lmi_feasible(A, alpha)
        if P is not None:
            return {"alpha": alpha, "certified": True, "P": P.tolist(), "eigenvalue_bound": eig_bound}
    if eig_bound <= 0 or decay_lmi_feasible(A, 0.0) is None:
        return {"alpha": None, "certified": False, "eigenvalue_bound": eig_bound}
    lo, hi, P = 0.0, eig_bound, decay_lmi_feasible(A, 0.0)
    for _ in range(BISECTION_STEPS):
        if hi - lo <= tol * max(hi, 1e-12):
            break
        mid = (lo + hi) / 2
        Pm = decay_lmi_feasible(A, mid)
        if Pm is not None:
            lo, P = mid, Pm
        else:
            hi = mid
    return {"alpha": lo, "certified": True, "P": P.tolist(), "eigenvalue_bound": eig_bound}


def prove_decay(A_exact, P: np.ndarray, alpha: float) -> bool:
    """The decay LMI of :func:`decay_lmi_feasible` re-checked in exact rational arithmetic:
    with ``A_exact`` the closed loop's Jacobian at the origin as exact rationals and ``P``
    (symmetrized) and ``alpha`` taken as the exact rationals of their doubles, ``P > 0`` and
    ``-(A'P + PA + 2 alpha P) > 0`` (:func:`positive_definite_exactly`). Then ``V = x'Px``
    decays at least as ``exp(-2 alpha t)`` along ``x' = A x``: a proof for the linearization."""
    from fractions import Fraction
    n = len(A_exact)
    Pf = [[(Fraction(float(P[i, j])) + Fraction(float(P[j, i]))) / 2 for j in range(n)] for i in range(n)]
    A = [[Fraction(a) for a in row] for row in A_exact]
    a2 = 2 * Fraction(float(alpha))
    M = [[-(sum(A[k][i] * Pf[k][j] + Pf[i][k] * A[k][j] for k in range(n)) + a2 * Pf[i][j]) for j in range(n)]
         for i in range(n)]
    return positive_definite_exactly(Pf) and positive_definite_exactly(M)


def policy_gain(model, Rinv: np.ndarray, Wa: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """``K = du/dx`` at the origin of the policy `eq:Vu` with weights ``Wa`` (central
    differences), so that the closed loop's linearization is ``A + B K``."""
    E = np.eye(model.n) * h
    u = actor.policy_at(Rinv, sigma_g(model.terms_at(np.vstack([E, -E]))), np.asarray(Wa, float))
    return ((u[:model.n] - u[model.n:]) / (2 * h)).T


def region_of_attraction(V: np.ndarray, Vdot: np.ndarray, X: np.ndarray, V0: float,
                         boundary_level: float, r_min: float = 1e-3) -> dict:
    """Largest level ``c`` with ``{V_hat <= c}`` inside chi and ``dV_hat/dt < 0`` at every
    sample of it (except a small ball of radius ``r_min`` about the origin)."""
    nx = np.linalg.norm(X, axis=1)
    bad = (Vdot >= 0) & (nx > r_min)
    level = min(float(np.min(V[bad])) if bad.any() else np.inf, boundary_level)
    inside = V < level
    outside = ~inside
    radius = float(np.min(nx[outside])) if outside.any() else float(np.max(nx))
    return {"level": level, "radius": radius, "x0_inside": bool(V0 < level), "V_hat_x0": float(V0),
            "samples": int(len(X)), "violations": int(bad.sum())}
