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
    """``K, P, poles`` from :func:`control.lqr` (``u = -K x``)."""
    import control
    K, S, E = control.lqr(np.asarray(A, float), np.asarray(B, float), np.asarray(Q, float),
                          np.asarray(R, float))
    return LQR(np.asarray(K), np.asarray(S), np.asarray(E))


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
