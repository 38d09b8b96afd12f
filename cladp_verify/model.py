"""The controller's model of the plant and its value-function basis.

``xdot = f0(x) + Y(x) theta + g(x) u`` (`eq:dynamics` with the drift linearly
parametrized as in Section "System Identification", plus a known part ``f0``), and the
basis ``sigma(x)`` of `eq:V*NN` with its Jacobian ``sigma'(x)`` derived symbolically.
All terms are evaluated by one :class:`~cladp_verify.expressions.Program`, at the current
state (floats) or at many points at once (arrays).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import sympy as sp

from .expressions import Program


class Terms(NamedTuple):
    """Model terms at one point (shapes as given) or at N points (leading axis N)."""

    f0: np.ndarray       # (n,)
    Y: np.ndarray        # (n, p)
    g: np.ndarray        # (n, m)
    dsigma: np.ndarray   # (L, n)


@dataclass
class ControlAffineModel:
    """Symbolic model; build it with SymPy matrices over ``symbols``.

    Parameters
    ----------
    symbols : list of sympy.Symbol
        State symbols, in the controller's state order.
    f0 : sympy.Matrix, shape (n, 1)
    Y : sympy.Matrix, shape (n, p)
    g : sympy.Matrix, shape (n, m)
    basis : sympy.Matrix, shape (L, 1)
    """

    symbols: list
    f0: sp.Matrix
    Y: sp.Matrix
    g: sp.Matrix
    basis: sp.Matrix
    dsigma: sp.Matrix = field(init=False)

    def __post_init__(self):
        self.n, self.p = self.Y.shape
        self.m = self.g.shape[1]
        self.L = self.basis.shape[0]
        self.dsigma = self.basis.jacobian(self.symbols)
        flat = list(self.f0) + list(self.Y) + list(self.g) + list(self.dsigma)
        self._terms = Program(flat, self.symbols)
        self._sigma = Program(list(self.basis), self.symbols)
        n, p, m, L = self.n, self.p, self.m, self.L
        cuts = np.cumsum([0, n, n * p, n * m, L * n])
        self._slices = tuple(slice(a, b) for a, b in zip(cuts[:-1], cuts[1:]))
        self._shapes = ((n,), (n, p), (n, m), (L, n))

    def terms(self, x) -> Terms:
        """``f0, Y, g, sigma'`` at one state ``x``; an expression that cannot be evaluated
        there (a division by zero, a complex power) raises :class:`ArithmeticError` naming it."""
        try:
            v = self._terms.scalar(x)
        except (ArithmeticError, TypeError, ValueError) as e:
            raise ArithmeticError(self.culprit(x, e)) from None
        return Terms(*(v[sl].reshape(s) for sl, s in zip(self._slices, self._shapes)))

    def labels(self) -> list[str]:
        """What each flat output of the terms is: ``f0[i]``, ``Y[i][j]``, ``g[i][j]``,
        ``d basis[l] / d x_k``."""
        n, p, m, L = self.n, self.p, self.m, self.L
        names = [str(s) for s in self.symbols]
        return ([f"f0[{i}]" for i in range(n)] + [f"Y[{i}][{j}]" for i in range(n) for j in range(p)]
                + [f"g[{i}][{j}]" for i in range(n) for j in range(m)]
                + [f"d({self.basis[l]})/d{names[k]}" for l in range(L) for k in range(n)])

    def culprit(self, x, err: Exception) -> str:
        """The first expression of the terms that is not a finite real at ``x``, for messages."""
        flat = list(self.f0) + list(self.Y) + list(self.g) + list(self.dsigma)
        point = dict(zip(self.symbols, [float(v) for v in x]))
        for label, e in zip(self.labels(), flat):
            value = complex(e.evalf(subs=point)) if e.free_symbols else complex(e)
            if not (np.isfinite(value.real) and value.imag == 0):
                return f"{label} = {e} is {value if value.imag else value.real} at x = {np.round(x, 6).tolist()}"
        return f"the model's terms cannot be evaluated at x = {np.round(x, 6).tolist()} ({type(err).__name__}: {err})"

    def terms_at(self, X) -> Terms:
        """``f0, Y, g, sigma'`` at the rows of ``X`` (N, n), each with a leading axis N."""
        V = self._terms.vector(np.atleast_2d(X))
        N = V.shape[0]
        return Terms(*(V[:, sl].reshape((N,) + s) for sl, s in zip(self._slices, self._shapes)))

    def sigma_at(self, X) -> np.ndarray:
        """``sigma(x)`` at the rows of ``X``: shape (N, L)."""
        return self._sigma.vector(np.atleast_2d(X))



def sigma_g(t: Terms) -> np.ndarray:
    """``sigma'(x_i) g(x_i)`` at N points (N, L, m), from stacked :class:`Terms`."""
    return np.einsum("iln,inm->ilm", t.dsigma, t.g)


def g_sigma(Bg: np.ndarray, Rinv: np.ndarray) -> np.ndarray:
    """``G_sigma_i = sigma'_i g_i R^-1 g_i' sigma'_i'`` of `eq:actorupdate` (N, L, L), from
    ``Bg = sigma' g`` (N, L, m)."""
    return np.einsum("ilm,mk,ijk->ilj", Bg, Rinv, Bg)
