"""LQR ground truth: the ARE solution of the plant's linearization, mapped onto the basis.

For a linear plant and a quadratic basis the ideal critic weights are ``P`` of the
algebraic Riccati equation ``A'P + PA - P B R^-1 B' P + Q = 0`` expressed in the basis:
``W`` with ``sigma(x)' W = x' P x``, found by least squares over sample points; a residual
above :data:`EXACT` means the basis cannot represent the quadratic form.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EXACT = 1e-9


@dataclass(frozen=True)
class LQR:
    K: np.ndarray
    P: np.ndarray
    poles: np.ndarray


def lqr(A, B, Q, R) -> LQR:
    """``K, P, poles`` of :func:`control.lqr` (``u = -K x``). Without Slycot python-control
    solves the ARE with :func:`scipy.linalg.solve_continuous_are` and takes ``K = R^-1 B' P``
    and the eigenvalues of ``A - B K``; this does the same steps itself, bit for bit, without
    importing python-control (2 s of a command's start-up, most of it matplotlib). With
    Slycot installed python-control's own solver is used, as before."""
    A, B, Q, R = (np.array(a, ndmin=2, dtype=float) for a in (A, B, Q, R))
    if _slycot():
        import control
        K, S, E = control.lqr(A, B, Q, R)
        return LQR(np.asarray(K), np.asarray(S), np.asarray(E))
    from scipy.linalg import solve_continuous_are
    P = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    poles, _ = np.linalg.eig(A - B @ K)
    return LQR(K, P, poles)


def _slycot() -> bool:
    """Whether Slycot is installed (python-control then solves the ARE with it)."""
    from importlib.util import find_spec
    return find_spec("slycot") is not None


RELATIVE_RESIDUAL = 1e-6     # an ARE solution whose residual is above this, relative to its terms, is refused


def unstabilizable_modes(A, B, tol: float = 1e-9) -> list[complex]:
    """The eigenvalues ``lam`` of ``A`` with ``Re lam >= 0`` that ``B`` cannot move: the
    Popov-Belevitch-Hautus test, ``rank [A - lam I, B] < n`` (singular values below
    ``tol`` times the largest)."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    n = A.shape[0]
    out = []
    for lam in np.linalg.eigvals(A):
        if lam.real < -tol:
            continue
        s = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
        if s[-1] <= tol * max(float(s[0]), 1.0):
            out.append(complex(lam))
    return out


def refusal(A, B, Q, R, solution: LQR | None) -> str | None:
    """Why ``solution`` (None: python-control found none) is not the LQR ground truth of
    ``(A, B, Q, R)``, or None: B cannot stabilize a mode of A (PBH), no solution, P not
    positive semidefinite, a closed loop that is not stable, or an ARE residual above
    :data:`RELATIVE_RESIDUAL` relative to the equation's largest term."""
    modes = unstabilizable_modes(A, B)
    if modes:
        return (f"the linearization is not stabilizable: the input cannot move the mode(s) "
                f"{[complex(round(m.real, 6), round(m.imag, 6)) for m in modes]} of A (PBH test)")
    if solution is None:
        return "the Riccati equation has no stabilizing solution (is the pair (A, Q) detectable?)"
    P = np.asarray(solution.P, float)
    eig = np.linalg.eigvalsh((P + P.T) / 2)
    A, B, Q, R = (np.asarray(a, float) for a in (A, B, Q, R))
    terms = [A.T @ P, P @ B @ np.linalg.solve(R, B.T) @ P, Q]
    scale = max(float(np.linalg.norm(t)) for t in terms)
    rel = are_residual(A, B, Q, R, P) / max(scale, 1e-300)
    poles = np.asarray(solution.poles)
    why = []
    if eig[0] < -1e-9 * max(abs(eig[-1]), 1.0):
        why.append("P is indefinite")
    if not np.all(poles.real < 0):
        why.append("the closed loop A - B K is not stable")
    if not rel <= RELATIVE_RESIDUAL:
        why.append(f"the ARE residual is {rel:.3g} of its largest term (limit {RELATIVE_RESIDUAL:g})")
    if why:
        return (f"{', '.join(why)}: not a ground truth (P's eigenvalues {np.round(eig, 6).tolist()}, "
                f"closed-loop poles {np.round(poles, 6).tolist()})")
    return None


def are_residual(A, B, Q, R, P) -> float:
    """``||A'P + PA - P B R^-1 B' P + Q||_F``."""
    A, B, Q, R, P = (np.asarray(a, float) for a in (A, B, Q, R, P))
    return float(np.linalg.norm(A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T) @ P + Q))


def fit_points(n: int, box: float = 1.0, seed: int = 0, count: int | None = None) -> np.ndarray:
    """Seeded sample points in ``[-box, box]^n`` used to project functions onto the basis."""
    count = count or max(200, 40 * n * n)
    return np.random.default_rng(seed).uniform(-box, box, size=(count, n))


def project(sigma_values: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares weights ``W`` with ``sigma W ~= values``, and the relative residual."""
    W, *_ = np.linalg.lstsq(sigma_values, values, rcond=None)
    resid = float(np.linalg.norm(sigma_values @ W - values) / max(float(np.linalg.norm(values)), 1e-300))
    return W, resid
