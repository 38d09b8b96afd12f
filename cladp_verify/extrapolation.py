"""Bellman-error extrapolation points (Assumption `ass:ADPLearnCond`) and the terms at them
that stay fixed over a run.

Point sets: a grid, seeded uniform samples in a box or a ball, or an explicit list. At the
points, ``sigma'_i f0_i``, ``sigma'_i Y_i``, ``sigma'_i g_i``, ``G_sigma_i`` and
``x_i'Qx_i`` depend only on the points, so they are computed once (:class:`PointTerms`);
per step only products with ``theta_hat``, ``Wa``, ``Wc`` and ``Gamma`` remain.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .model import ControlAffineModel, g_sigma, sigma_g


def grid(lower, upper, per_axis) -> np.ndarray:
    """Tensor grid with ``per_axis`` points (an int or one per axis) from ``lower`` to ``upper``."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    counts = np.broadcast_to(np.asarray(per_axis, int), lower.shape)
    axes = [np.linspace(lo, hi, k) for lo, hi, k in zip(lower, upper, counts)]
    return np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)


def box(lower, upper, count: int, seed: int) -> np.ndarray:
    """``count`` points uniform in the box ``[lower, upper]`` (seeded)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    return np.random.default_rng(seed).uniform(lower, upper, size=(count, len(lower)))


def ball(center, radius: float, count: int, seed: int) -> np.ndarray:
    """``count`` points uniform in the Euclidean ball of ``radius`` about ``center`` (seeded)."""
    center = np.asarray(center, float)
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((count, len(center)))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = radius * rng.uniform(size=(count, 1)) ** (1.0 / len(center))
    return center + r * d


@dataclass(frozen=True)
class PointTerms:
    """Terms at the N extrapolation points that do not change over a run.

    Attributes: ``X`` (N, n); ``c = sigma'_i f0_i`` (N, L); ``A = sigma'_i Y_i`` (N, L, p);
    ``Bg = sigma'_i g_i`` (N, L, m); ``G = Bg_i R^-1 Bg_i'`` (N, L, L), the ``G_sigma_i`` of
    `eq:actorupdate`; ``xQx`` (N,).
    """

    X: np.ndarray
    c: np.ndarray
    A: np.ndarray
    Bg: np.ndarray
    G: np.ndarray
    xQx: np.ndarray
    # flat, contiguous views for the per-step products (BLAS matrix-vector products), set by
    # __post_init__: A (N L, p), the Bg_i' stacked (N m, L), and Bg by input (m, N, L)
    A_flat: np.ndarray = field(init=False, repr=False, compare=False)
    BgT_flat: np.ndarray = field(init=False, repr=False, compare=False)
    Bg_cols: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        N, L = self.c.shape
        m = self.Bg.shape[2]
        object.__setattr__(self, "A_flat", np.ascontiguousarray(self.A.reshape(N * L, self.A.shape[2])))
        object.__setattr__(self, "BgT_flat", np.ascontiguousarray(self.Bg.transpose(0, 2, 1).reshape(N * m, L)))
        object.__setattr__(self, "Bg_cols", np.ascontiguousarray(self.Bg.transpose(2, 0, 1)))

    @classmethod
    def build(cls, model: ControlAffineModel, X: np.ndarray, Q: np.ndarray, Rinv: np.ndarray) -> PointTerms:
        X = np.asarray(X, float).reshape(-1, model.n)
        with np.errstate(all="ignore"):
            t = model.terms_at(X) if len(X) else None
        if t is not None:
            flat = np.hstack([a.reshape(len(X), -1) for a in t])
            bad = ~np.isfinite(flat)
            if bad.any():
                i, k = np.argwhere(bad)[0]
                raise ArithmeticError(f"{model.labels()[k]} is not finite at the extrapolation point x = "
                                      f"{np.round(X[i], 6).tolist()}")
        if t is None:
            L, p, m = model.L, model.p, model.m
            z = np.zeros
            return cls(X, z((0, L)), z((0, L, p)), z((0, L, m)), z((0, L, L)), z(0))
        c = np.einsum("iln,in->il", t.dsigma, t.f0)
        A = np.einsum("iln,inp->ilp", t.dsigma, t.Y)
        Bg = sigma_g(t)
        G = g_sigma(Bg, Rinv)
        xQx = np.einsum("in,nk,ik->i", X, Q, X)
        return cls(X, c, A, Bg, G, xQx)

    def __len__(self) -> int:
        return len(self.X)
