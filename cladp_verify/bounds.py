"""Proven bounds on the compact set chi: interval arithmetic with branch and bound.

The scenario's SymPy trees are evaluated on boxes in ball arithmetic (python-flint's
``arb``, rigorous: every result encloses the true range), and a bound over chi is the
largest bound over boxes that cover chi, refined by splitting the box with the largest
bound until the bound is within ``rel_tol`` of the largest value seen at box centres or the
box budget is spent. The centres' values are a lower bound, so every figure comes with its
gap: ``upper`` is proven (the supremum over chi is at most this), ``lower`` is attained.

chi is a ball (the boxes are those of its bounding box that meet it) or a box.
"""
from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from .arithmetic import exact, jacobian, rational
from .expressions import expanded_terms
from .intervals import BoxProgram, Iv, down, power_int, up

BUDGET = 40000         # boxes split at most, per bound
MAX_EXPANDED_TERMS = 5000   # a term of the model is expanded (to find its state factors) up to this size
REL_TOL = 2e-3
_MEMO: dict = {}       # bounds that depend on the model and chi only (ChiConstants._memo)


@dataclass(frozen=True)
class Bound:
    """A proven upper bound ``upper`` of a supremum over chi, the largest value ``lower``
    found at box centres (a lower bound), and how the search ended."""

    upper: float
    lower: float
    boxes: int
    converged: bool

    def as_dict(self) -> dict:
        return {"upper": self.upper, "lower": self.lower, "boxes": self.boxes, "converged": self.converged,
                "gap": (self.upper / self.lower if self.lower > 0 else math.inf)}


# ---- norms of interval matrices, rigorous upper bounds ---------------------------------------

def magnitudes(values: Sequence[Iv], shape: tuple[int, ...]) -> np.ndarray:
    """``max |v|`` of each enclosure (exact: no arithmetic), as an array ``(boxes, *shape)``
    from the row-major list of enclosures of a matrix (inf where one is not finite)."""
    out = np.stack([v.magnitude() for v in values], axis=1)
    return np.where(np.isfinite(out), out, math.inf).reshape((-1, *shape))


def spectral_norms(A: np.ndarray) -> np.ndarray:
    """``||A_b||_2`` of each matrix of the stack ``A`` ``(boxes, rows, cols)``, in floats (the
    values at points, not bounds): the largest eigenvalue of the smaller Gram matrix, in
    closed form for two columns or rows (a stack of SVDs costs ten times more)."""
    if A.shape[1] == 1 or A.shape[2] == 1:
        return np.sqrt(np.einsum("bij,bij->b", A, A))
    G = np.einsum("bki,bkj->bij", A, A) if A.shape[2] <= A.shape[1] else np.einsum("bik,bjk->bij", A, A)
    if G.shape[1] == 2:
        a, d, b = G[:, 0, 0], G[:, 1, 1], G[:, 0, 1]
        return np.sqrt((a + d) / 2 + np.sqrt(((a - d) / 2) ** 2 + b * b))
    return np.sqrt(np.maximum(np.linalg.eigvalsh(G)[:, -1], 0.0))


_U = 2.0 ** -53          # the unit roundoff


def _sum_bound(count: int) -> float:
    """``1 + gamma`` with ``gamma >= count u / (1 - count u)``: a floating-point sum of
    ``count`` nonnegative products (each rounded) is at most its exact value times this."""
    return 1 + 2.0 * (count + 1) * _U


def norm_upper(A: np.ndarray) -> np.ndarray:
    """A rigorous upper bound of the spectral norm of every ``M`` with ``|M_ij| <= A_ij``,
    for each nonnegative matrix ``A`` of the stack ``(boxes, rows, cols)``: ``||M|| <= || |M| ||
    <= ||A||`` (the spectral norm is monotone on nonnegative matrices), and ``||A||^2 =
    rho(A'A)`` is at most ``max_i (A'A v)_i / v_i`` for any positive ``v`` (Collatz and
    Wielandt's bound for a nonnegative matrix), with ``v`` the floating-point Perron vector
    of ``A'A`` (its rounding changes how tight the bound is, never whether it holds).
    ``A'A`` and ``A'A v`` are sums of nonnegative products, enlarged by the bound of their
    rounding error (:func:`_sum_bound`); every further step is rounded up. The Frobenius
    norm, bounded alike, caps it."""
    out = np.full(len(A), math.inf)
    ok = np.all(np.isfinite(A), axis=(1, 2))
    if not np.any(ok):
        return out
    A = A[ok]
    rows, cols = A.shape[1], A.shape[2]
    fro = up(np.sqrt(up(np.einsum("bij,bij->b", A, A) * _sum_bound(rows * cols))))
    if rows == 1 or cols == 1:
        out[ok] = fro
        return out
    G = up(np.einsum("bki,bkj->bij", A, A) * _sum_bound(rows))          # >= A'A entrywise
    v = np.abs(np.linalg.eigh((G + np.transpose(G, (0, 2, 1))) / 2)[1][:, :, -1])
    v = np.maximum(v, 1e-8 * np.max(v, axis=1, keepdims=True) + 1e-300)    # positive
    Gv = up(np.einsum("bij,bj->bi", G, v) * _sum_bound(cols))
    rho = np.max(up(Gv / v), axis=1)
    out[ok] = np.minimum(fro, up(np.sqrt(rho)))
    return out


def times_upper(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """``a b`` rounded up, for nonnegative ``a`` and ``b``."""
    return up(np.multiply(a, b))


# ---- the set chi and branch and bound ------------------------------------------------------------

_FSUM_SLACK = 1e-14     # far above the relative error of a sum of rounded squares of a few floats


def within(point, radius: float) -> bool:
    """``|point| <= radius``, exactly: decided in floats when the sum of squares is clear
    of ``radius^2`` by far more than its rounding, else in exact rationals (the floats are
    binary fractions), so that no box is misjudged at the boundary."""
    s, r2 = math.fsum(v * v for v in point), radius * radius
    if s * (1 + _FSUM_SLACK) < r2 * (1 - _FSUM_SLACK):
        return True
    if s * (1 - _FSUM_SLACK) > r2 * (1 + _FSUM_SLACK):
        return False
    return sum((Fraction(v) ** 2 for v in point), Fraction(0)) <= Fraction(radius) ** 2


def within_many(P: np.ndarray, radius: float) -> np.ndarray:
    """:func:`within` for each row of ``P``: decided in floats where the sum of squares is
    clear of ``radius^2``, in exact rationals where it is not."""
    s, r2 = np.einsum("ij,ij->i", P, P), radius * radius
    out = s * (1 + _FSUM_SLACK) < r2 * (1 - _FSUM_SLACK)
    unclear = ~out & ~(s * (1 - _FSUM_SLACK) > r2 * (1 + _FSUM_SLACK))
    for i in np.flatnonzero(unclear):
        out[i] = within(P[i].tolist(), radius)
    return out


@dataclass(frozen=True)
class Chi:
    """A ball of ``radius`` about the origin, or the box ``[lower, upper]``."""

    lower: np.ndarray
    upper: np.ndarray
    radius: float | None = None

    @classmethod
    def ball(cls, n: int, radius: float) -> Chi:
        return cls(-radius * np.ones(n), radius * np.ones(n), float(radius))

    @classmethod
    def box(cls, lower, upper) -> Chi:
        return cls(np.asarray(lower, float), np.asarray(upper, float), None)

    def meets(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Whether each box ``[lo, hi]`` (rows) meets chi."""
        if self.radius is None:
            return np.ones(len(lo), dtype=bool)
        return within_many(np.clip(0.0, lo, hi), self.radius)

    def contains(self, X: np.ndarray) -> np.ndarray:
        """Whether each row of ``X`` lies in chi."""
        if self.radius is None:
            return np.all((X >= self.lower) & (X <= self.upper), axis=1)
        return within_many(X, self.radius)


def sup(chi: Chi, upper_on: Callable, value_at: Callable, budget: int = BUDGET, rel_tol: float = REL_TOL,
        batch: int = 64, floor: float = 0.0, depends: Sequence[bool] | None = None) -> Bound:
    """A proven upper bound of ``sup_{x in chi} q(x)`` for a quantity ``q >= 0``.

    ``upper_on(lo, hi)`` bounds ``q`` from above on each box ``[lo, hi]`` (rows of two
    arrays ``(boxes, n)``, rigorously); ``value_at(X)`` is ``q`` at the rows of ``X``. Boxes
    that miss chi are dropped; the ``batch`` boxes with the largest bounds (the first made
    among equal bounds) are split along their widest sides, their halves bounded in one
    call, until the largest bound is within ``rel_tol`` of the best value at a centre
    inside chi (a centre outside a ball chi is pulled onto its sphere, where suprema often
    lie), or ``budget`` splits are done. ``floor`` is a value of ``q`` known otherwise (a
    limit the supremum is at least), the search's first lower bound. ``depends`` marks the
    variables ``q`` depends on: boxes are split only along those (splitting along the others
    cannot tighten a bound; on a ball chi they still shape the boxes that meet it).
    """
    R = chi.radius
    LO, HI, U = np.empty((0, len(chi.lower))), np.empty((0, len(chi.lower))), np.empty(0)
    best = float(floor)

    def add(lo: np.ndarray, hi: np.ndarray) -> None:
        nonlocal LO, HI, U, best
        keep = chi.meets(lo, hi)
        lo, hi = lo[keep], hi[keep]
        if not len(lo):
            return
        c = (lo + hi) / 2
        if R is not None:                                    # centres pulled onto the ball
            r = np.sqrt(np.einsum("ij,ij->i", c, c))
            c = np.where((r > R)[:, None], c * (R * (1 - 1e-12) / np.maximum(r, 1e-300))[:, None], c)
        inside = chi.contains(c)
        if np.any(inside):
            best = max(best, float(np.max(value_at(c[inside]))))
        u = np.asarray(upper_on(lo, hi), float)
        LO, HI, U = np.vstack([LO, lo]), np.vstack([HI, hi]), np.concatenate([U, np.where(np.isnan(u), math.inf, u)])

    axes = np.ones(len(chi.lower), dtype=bool)
    if depends is not None and any(depends) and R is None:
        axes = np.asarray(depends, dtype=bool)
    add(chi.lower[None].astype(float), chi.upper[None].astype(float))
    splits = 0
    while len(U) and splits < budget:
        open_ = np.flatnonzero(U > best * (1 + rel_tol) + 1e-300)
        if not len(open_):
            break
        take = min(batch, len(open_), budget - splits)
        pick = open_[np.argsort(-U[open_], kind="stable")[:take]]
        lo, hi = LO[pick], HI[pick]
        rest = np.ones(len(U), dtype=bool)
        rest[pick] = False
        LO, HI, U = LO[rest], HI[rest], U[rest]
        rows = np.arange(len(lo))
        k = np.argmax(np.where(axes, hi - lo, -1.0), axis=1)
        mid = (lo[rows, k] + hi[rows, k]) / 2
        lower_hi, upper_lo = hi.copy(), lo.copy()
        lower_hi[rows, k] = mid
        upper_lo[rows, k] = mid
        add(np.vstack([lo, upper_lo]), np.vstack([lower_hi, hi]))
        splits += take
    upper = float(np.max(U)) if len(U) else 0.0
    return Bound(upper=upper, lower=best, boxes=len(U), converged=upper <= best * (1 + rel_tol) + 1e-300)


def min_norm(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The smallest ``||x||`` over each box (a lower bound, rounded down)."""
    near = np.clip(0.0, lo, hi)
    return np.maximum(down(np.sqrt(np.einsum("ij,ij->i", near, near)) * (1 - 1e-12)), 0.0)


def factor_states(exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol]) -> list | None:
    """Exact factors ``e = sum_k x_k h_k(x)`` of each expression, as the flat list
    ``[h_k of e_0 for k..., h_k of e_1 ...]`` (row-major, the state index last), or None when
    a term has no state as a factor (``sin(x1)``, a constant) or would expand to more than
    :data:`MAX_EXPANDED_TERMS` terms. Each term of the sum is assigned to the first state
    that divides it (after expanding that term if it must)."""
    out = []
    for e in exprs:
        h = [sp.Integer(0)] * len(symbols)
        for term in sp.Add.make_args(e):
            if not _divides_any(term, symbols) and expanded_terms(term, MAX_EXPANDED_TERMS) > MAX_EXPANDED_TERMS:
                return None                    # expanding it would take SymPy minutes: no factors, as above
            for t in (sp.Add.make_args(sp.expand(term)) if not _divides_any(term, symbols) else (term,)):
                if t == 0:
                    continue
                k = _divides_any(t, symbols)
                if k is None:
                    return None
                h[k] += t / symbols[k]
        out += h
    return out


def _divides_any(term: sp.Expr, symbols) -> int | None:
    """The index of the first state that is a factor (``s`` or ``s**k``, k >= 1) of ``term``."""
    factors = sp.Mul.make_args(term)
    for k, s in enumerate(symbols):
        for f in factors:
            if f == s or (f.is_Pow and f.base == s and f.exp.is_Integer and f.exp >= 1):
                return k
    return None


def _factored(exprs, symbols):
    """The interval program of :func:`factor_states`, or None."""
    h = factor_states(exprs, symbols)
    return BoxProgram(h, symbols) if h is not None else None


# ---- the constants of the analysis on chi -----------------------------------------------------

def _vec(M: sp.Matrix) -> list:
    return list(M)


class ChiConstants:
    """Proven bounds of the suprema over chi that the stability analysis uses, for one
    scenario: ``L_f``, ``L_Y`` (`eq:Lipschitz`), ``sup ||sigma'||``, ``sup ||G_sigma||``
    and, against an analytic ``V*``, ``eps_bar`` and ``eps'`` (the reconstruction error of
    `eq:V*NN` and its gradient)."""

    def __init__(self, model, Rinv: np.ndarray, theta: np.ndarray, v_star: sp.Expr | None = None,
                 W_star: np.ndarray | None = None):
        self.model, self.syms = model, list(model.symbols)
        self.n = model.n
        self.Rinv = np.asarray(Rinv, float)
        self.R_norm = float(np.nextafter(np.linalg.norm(Rinv, 2) * (1 + 1e-9), math.inf))
        # the values at points come from the trees in floats, as the run folds them; the
        # enclosures from the same trees with exact constants (arithmetic.exact), combined
        # with the exact rationals of theta and the weights, so that SymPy rounds nothing.
        # The programs are compiled when a bound is computed, not when it is memoized (the
        # later runs of a sweep read every bound that depends on the model and chi only)
        th = sp.Matrix([sp.Float(float(t)) for t in theta])
        self.f = model.f0 + model.Y * th
        self.Y_exact = exact(model.Y)
        self.f_exact = exact(model.f0) + self.Y_exact * sp.Matrix([rational(t) for t in theta])
        self.Bg = model.dsigma * model.g                                   # L x m
        self.theta = np.asarray(theta, float)
        self._cuts = np.cumsum([len(model.dsigma), len(self.Bg), len(model.Y)])
        self.v_star, self.W_star = v_star, W_star
        self.eps = v_star is not None and W_star is not None

    @staticmethod
    def _vanishes(exprs) -> bool:
        """Whether every expression is 0 at the origin."""
        return all((v if v == 0 else sp.simplify(v)) == 0 for v in exprs)

    @functools.cached_property
    def f_zero(self) -> bool:
        return self._vanishes([e.subs({s: 0 for s in self.syms}) for e in self.f_exact])

    @functools.cached_property
    def Y_zero(self) -> bool:
        return self._vanishes([e.subs({s: 0 for s in self.syms}) for e in self.Y_exact])

    @functools.cached_property
    def _dsigma(self) -> BoxProgram:
        return BoxProgram(_vec(self.model.dsigma), self.syms)

    @functools.cached_property
    def _Bg(self) -> BoxProgram:
        return BoxProgram(_vec(exact(self.model.dsigma) * exact(self.model.g)), self.syms)

    @functools.cached_property
    def _Y(self) -> BoxProgram:
        return BoxProgram(_vec(self.Y_exact), self.syms)

    @functools.cached_property
    def _dY(self) -> BoxProgram:
        return BoxProgram([d for row in jacobian(_vec(self.Y_exact), self.syms) for d in row], self.syms)

    @functools.cached_property
    def _points(self):
        from .expressions import Program
        m = self.model
        return Program(_vec(m.dsigma) + _vec(self.Bg) + _vec(m.Y) + _vec(self.f), self.syms)

    @functools.cached_property
    def _eps_parts(self):
        """``e = V* - W*' sigma`` (exact) and its gradient, their programs, and the float
        program of ``e`` and its gradient at points."""
        from .expressions import Program
        m, W_star = self.model, self.W_star
        assert W_star is not None and self.v_star is not None           # self.eps
        W = sp.Matrix([sp.Float(float(w)) for w in W_star])
        e = self.v_star - (W.T * m.basis)[0]
        e_exact = exact(self.v_star) - (sp.Matrix([rational(w) for w in W_star]).T * exact(m.basis))[0]
        grad_exact = jacobian([e_exact], self.syms)[0]
        return ([e_exact], grad_exact, BoxProgram([e_exact], self.syms), BoxProgram(grad_exact, self.syms),
                Program([e] + [sp.diff(e, s) for s in self.syms], self.syms))

    def _depends(self, exprs) -> list[bool]:
        """Which states the expressions hold (the search splits along those only)."""
        free = set().union(*(sp.sympify(e).free_symbols for e in exprs)) if len(exprs) else set()
        return [s in free for s in self.syms]

    def _at(self, X: np.ndarray):
        """``sigma'``, ``sigma' g``, ``Y`` and ``f`` at the rows of ``X``, as stacks of matrices."""
        v = np.asarray(self._points.vector(X)).reshape(len(X), -1)
        m, (a, b, c) = self.model, self._cuts
        N = len(X)
        return (v[:, :a].reshape(N, m.L, m.n), v[:, a:b].reshape(N, m.L, m.m), v[:, b:c].reshape(N, m.n, m.p),
                v[:, c:])

    def sup_dsigma(self, chi: Chi) -> Bound:
        L, n = self.model.L, self.n
        return self._memo("sup_dsigma", (self.model.dsigma,), chi, lambda: sup(
            chi, lambda lo, hi: norm_upper(magnitudes(self._dsigma(lo, hi), (L, n))),
            lambda X: spectral_norms(self._at(X)[0]), depends=self._depends(self.model.dsigma)))

    def sup_G_sigma(self, chi: Chi) -> Bound:
        """``||G_sigma|| <= ||R^-1|| ||sigma' g||^2`` (equal for one input), rounded upward."""
        L, m = self.model.L, self.model.m

        def value(X):
            Bg = self._at(X)[1]
            return spectral_norms(Bg @ self.Rinv @ np.transpose(Bg, (0, 2, 1)))

        def upper(lo, hi):
            norm = norm_upper(magnitudes(self._Bg(lo, hi), (L, m)))
            return times_upper(self.R_norm, times_upper(norm, norm))
        return self._memo("sup_G_sigma", (self.Bg, self.Rinv.tobytes()), chi,
                          lambda: sup(chi, upper, value, depends=self._depends(self.Bg)))

    def sup_G(self, chi: Chi) -> Bound:
        """``||g R^-1 g'|| <= ||R^-1|| ||g||^2`` (equal for one input), rounded upward. The
        programs are compiled only when the bound is not memoized (a sweep's later runs)."""
        def compute() -> Bound:
            from .expressions import Program
            n, m = self.n, self.model.m
            g_box = BoxProgram(_vec(exact(self.model.g)), self.syms)
            g_at = Program(_vec(self.model.g), self.syms)

            def value(X):
                g = np.asarray(g_at.vector(X)).reshape(len(X), n, m)
                return spectral_norms(g @ self.Rinv @ np.transpose(g, (0, 2, 1)))

            def upper(lo, hi):
                norm = norm_upper(magnitudes(g_box(lo, hi), (n, m)))
                return times_upper(self.R_norm, times_upper(norm, norm))
            return sup(chi, upper, value, depends=self._depends(self.model.g))
        return self._memo("sup_G", (self.model.g, self.Rinv.tobytes()), chi, compute)

    def _lipschitz(self, chi: Chi, prog, dprog, rows: int, cols: int, zero: bool, at, fprog=None) -> Bound:
        """``sup ||F(x)|| / ||x||`` for ``F(0) = 0``. The mean-value bound holds on any box
        ``H`` that contains the origin (a convex set, so it holds the segment from 0 to
        each of its points): ``F(x) = sum_k x_k A_k`` with ``A_k = int_0^1 dF/dx_k(s x) ds``,
        whose entries lie in the enclosures of ``dF/dx_k`` on H, and ``||sum_k x_k A_k|| <=
        min(||[A_1 ... A_n]||, ||[A_1; ...; A_n]||) ||x||``. A box that contains the origin
        takes it on itself; any other box takes the smaller of it on the hull of the box and
        the origin and of ``sup ||F|| / min ||x||`` on the box (the first is what is tight
        near the origin, where the second grows without bound). With ``fprog``, the
        enclosures of exact factors ``F(x) = sum_k x_k A_k(x)`` (:func:`factor_states`), the
        same norm of the ``A_k`` on the box itself is a third bound; its overestimate shrinks
        with the square of the box's width where ``A_k`` is extremal, so the search converges
        along a ridge of suprema where the others only creep."""
        if not zero:
            return Bound(math.inf, math.inf, 0, False)
        n = self.n

        def mean_value(lo, hi, program=dprog):
            # sum_k x_k A_k = [A_1 ... A_n] (x (x) I) = (x' (x) I) [A_1; ...; A_n] with |A_k| <= d_k
            d = magnitudes(program(lo, hi), (rows, cols, n))
            wide = np.concatenate([d[:, :, :, k] for k in range(n)], axis=2)     # [A_1 ... A_n]
            tall = np.concatenate([d[:, :, :, k] for k in range(n)], axis=1)     # [A_1; ...; A_n]
            return np.minimum(norm_upper(wide), norm_upper(tall))

        def upper(lo, hi):
            r = min_norm(lo, hi)
            out = mean_value(np.minimum(lo, 0.0), np.maximum(hi, 0.0))         # on the hull with the origin
            if fprog is not None:
                out = np.minimum(out, mean_value(lo, hi, fprog))
            far = r > 0
            if np.any(far):
                direct = up(norm_upper(magnitudes(prog(lo[far], hi[far]), (rows, cols))) / r[far])
                out[far] = np.minimum(out[far], direct)
            return out

        def value(X):
            nx = np.sqrt(np.einsum("ij,ij->i", X, X))
            return np.where(nx > 1e-12, spectral_norms(at(X)) / np.maximum(nx, 1e-300), 0.0)

        # the limit at the origin along unit directions d, ||sum_k d_k dF/dx_k(0)|| (the
        # supremum is at least this; near the origin the centres only approach it)
        # (for a column F, the spectral norm of its Jacobian at 0; else the largest over
        # 4096 seeded directions)
        origin = np.zeros((1, n))
        A = np.array([(v.lo + v.hi) / 2 for v in dprog(origin, origin)]).reshape(rows, cols, n)
        if cols == 1:
            limit = spectral_norms(A.reshape(1, rows, n))
        else:
            d = np.vstack([np.eye(n), np.random.default_rng(0).normal(size=(4096, n))])
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            limit = spectral_norms(np.einsum("rck,bk->brc", A, d))
        floor = float(np.max(limit)) if np.all(np.isfinite(limit)) else 0.0
        # chi is convex and holds the origin, so the mean-value bound on chi's boxes
        # themselves bounds every ||F(x)|| / ||x|| (the segment from 0 to x lies in chi):
        # its supremum is the first bound, and where it is within rel_tol of the limit at
        # the origin, that is the answer (a Lipschitz constant attained at the origin)
        def derivative_norm(X):
            d = np.stack([(v.lo + v.hi) / 2 for v in dprog(X, X)], axis=1).reshape(len(X), rows, cols, n)
            return np.minimum(spectral_norms(np.concatenate([d[:, :, :, k] for k in range(n)], axis=2)),
                              spectral_norms(np.concatenate([d[:, :, :, k] for k in range(n)], axis=1)))
        first = sup(chi, upper, value, floor=floor, budget=0)          # often closed on chi's box itself
        if first.converged:
            return first
        whole = sup(chi, mean_value, derivative_norm)
        if math.isfinite(whole.upper) and whole.upper <= floor * (1 + REL_TOL) + 1e-300:
            return Bound(upper=whole.upper, lower=floor, boxes=whole.boxes, converged=True)
        cap = whole.upper if math.isfinite(whole.upper) else math.inf
        return sup(chi, lambda lo, hi: np.minimum(upper(lo, hi), cap), value, floor=floor)

    def L_Y(self, chi: Chi) -> Bound:
        m = self.model
        return self._memo("L_Y", (m.Y,), chi, lambda: self._lipschitz(
            chi, self._Y, self._dY, m.n, m.p, self.Y_zero, lambda X: self._at(X)[2],
            _factored(list(self.Y_exact), self.syms)))

    def _memo(self, name: str, parts: tuple, chi: Chi, compute: Callable[[], Bound]) -> Bound:
        """A bound that depends only on the expressions in ``parts`` and on chi is computed
        once per process: the runs of a sweep share it (the key is the expressions' exact
        SymPy form, the symbols and chi, so a different model or chi computes anew)."""
        key = (name, sp.srepr([list(self.syms), *[p if isinstance(p, bytes) else list(p) for p in parts]]),
               chi.lower.tobytes(), chi.upper.tobytes(), chi.radius)
        if key not in _MEMO:
            if len(_MEMO) > 256:
                _MEMO.clear()
            _MEMO[key] = compute()
        return _MEMO[key]

    def L_f(self, chi: Chi) -> Bound:
        """``L_f`` for the true parameters theta*. When the known part f0 is zero, ``f = Y
        theta`` is homogeneous in theta, so ``L_f(theta) <= ||theta|| (L_f(d) + L_Y ||theta /
        ||theta|| - d||)`` for the direction d (theta / ||theta|| rounded to 12 digits):
        runs whose theta differ only in scale (a sweep over plant.theta_scale) share one
        branch and bound. Otherwise a branch and bound of its own."""
        if not self.f_zero:
            return Bound(math.inf, math.inf, 0, False)
        m, th = self.model, self.theta
        norm = float(np.linalg.norm(th))
        if all(e == 0 for e in m.f0) and norm > 0:
            d = np.round(th / norm, 12)
            off = float(np.linalg.norm(th / norm - d))
            along = self._memo("L_f_direction", (m.Y, d.tobytes()), chi, lambda: self._lipschitz_of(
                m.Y * sp.Matrix([sp.Float(float(v)) for v in d]), self.Y_exact * sp.Matrix([rational(v) for v in d]),
                chi))
            ly = self.L_Y(chi).upper if off > 0 else 0.0
            scale = lambda v, sign: float(np.nextafter(norm * v * (1 + sign * 1e-15), sign * math.inf))
            return Bound(upper=scale(along.upper + ly * off, 1) if math.isfinite(along.upper) else math.inf,
                         lower=max(0.0, scale(along.lower - ly * off, -1)), boxes=along.boxes, converged=along.converged)
        return self._lipschitz_of(self.f, self.f_exact, chi)

    def _lipschitz_of(self, F: sp.Matrix, F_exact: sp.Matrix, chi: Chi) -> Bound:
        """The branch and bound of :meth:`_lipschitz` for the column ``F(x)``, ``F(0) = 0``:
        values at points of ``F`` (floats), enclosures of ``F_exact`` (the same column with
        exact constants)."""
        from .expressions import Program
        prog = BoxProgram(_vec(F_exact), self.syms)
        dprog = BoxProgram([d for row in jacobian(_vec(F_exact), self.syms) for d in row], self.syms)
        at = Program(_vec(F), self.syms)
        return self._lipschitz(chi, prog, dprog, self.n, 1, True,
                               lambda X: np.asarray(at.vector(X)).reshape(len(X), -1, 1),
                               _factored(_vec(F_exact), self.syms))

    def eps_bar(self, chi: Chi) -> Bound | None:
        if not self.eps:
            return None

        def compute() -> Bound:
            exprs, _, prog, _, at = self._eps_parts
            return sup(chi, lambda lo, hi: magnitudes(prog(lo, hi), (1,))[:, 0],
                       lambda X: np.abs(np.asarray(at.vector(X)).reshape(len(X), -1)[:, 0]),
                       depends=self._depends(exprs))
        return self._memo("eps_bar", (self.model.basis, [self.v_star], np.asarray(self.W_star).tobytes()), chi,
                          compute)

    def eps_prime(self, chi: Chi) -> Bound | None:
        if not self.eps:
            return None

        def compute() -> Bound:
            _, grad, _, prog, at = self._eps_parts
            return sup(chi, lambda lo, hi: norm_upper(magnitudes(prog(lo, hi), (self.n, 1))),
                       lambda X: np.linalg.norm(np.asarray(at.vector(X)).reshape(len(X), -1)[:, 1:], axis=1),
                       depends=self._depends(grad))
        return self._memo("eps_prime", (self.model.basis, [self.v_star], np.asarray(self.W_star).tobytes()), chi,
                          compute)


# ---- the region of attraction as a certificate -------------------------------------------------

@dataclass(frozen=True)
class LevelCertificate:
    """``dV/dt < 0`` proven on ``{V <= level}`` inside chi except the ball of radius
    ``r_min`` about the origin, and ``V > level`` on chi's boundary (so that sublevel set
    lies in chi); ``certified`` is False when the search could not discharge every box."""

    level: float
    r_min: float
    certified: bool
    boxes: int
    timed_out: bool = False
    cover: list = field(default_factory=list, compare=False, repr=False)   # the tokens, when recorded
    reason: str = field(default="", compare=False)                         # why the search stopped short
    core: Core | None = field(default=None, compare=False, repr=False)     # the Hessian core, if any




class ClosedLoop:
    """``V``, the field ``F`` and the derivatives the forms need, each differentiated once:
    ``grad V``, ``hess V``, the Jacobian of ``F``, ``dV/dt = grad V . F`` and its gradient
    ``sum_i V_ij F_i + V_i dF_i/dx_j`` (by the product rule, not by differentiating
    ``dV/dt``: SymPy's derivatives are the costliest step of a small proof)."""

    def __init__(self, V: sp.Expr, F: Sequence[sp.Expr], symbols: Sequence[sp.Symbol]):
        xs = self.symbols = list(symbols)
        n = len(xs)
        self.V, self.F = V, list(F)
        self.gV = jacobian([V], xs)[0]
        full = jacobian(self.gV, xs)
        self.HV = [[full[min(i, j)][max(i, j)] for j in range(n)] for i in range(n)]     # symmetric by construction
        self.dF = jacobian(self.F, xs)
        self.Vdot = sp.Add(*[g * f for g, f in zip(self.gV, self.F)])
        self.grad_Vdot = [sp.Add(*[self.HV[i][j] * self.F[i] + self.gV[i] * self.dF[i][j] for i in range(n)])
                          for j in range(n)]


class LevelForms:
    """``[V, dV/dt]`` enclosed on many boxes at once (:class:`cladp_verify.intervals.BoxProgram`)
    for :func:`certify_level`: each the intersection of the natural interval extension,
    the mean-value (centred) form ``q(c) + grad q(box) . (box - c)`` about the box's centre
    ``c``, whose overestimate shrinks with the square of the width (the natural form's only
    with the width), and, with ``hessian`` (a :class:`HessianCore` of ``dV/dt``), the
    second-order Taylor form ``q(c) + grad q(c) . d + d' H(box) d / 2``, ``d = box - c``,
    whose linear part is the exact gradient at the centre: near the origin, where ``dV/dt``
    is close to a negative definite quadratic form, it keeps its sign on boxes whose width
    is a fair fraction of their distance to the origin, where the first-order form needs
    boxes ever smaller than that. ``V``'s second-order form is exact for a quadratic ``V``.
    The enclosures at the centres are returned too: the search uses them to refute a level."""

    def __init__(self, V: sp.Expr, Vdot: sp.Expr, symbols: Sequence[sp.Symbol], hessian: HessianCore | None = None,
                 loop: ClosedLoop | None = None):
        syms = self._syms = list(symbols)
        self.n = len(syms)
        gV = loop.gV if loop is not None else [sp.diff(V, x) for x in syms]
        gVdot = loop.grad_Vdot if loop is not None else [sp.diff(Vdot, x) for x in syms]
        # one program per order, each called once per generation on the boxes and their
        # centres stacked (a generation's cost is the calls', not the boxes')
        self.first = BoxProgram([V, Vdot] + gV + gVdot, syms)          # values, then gradients
        self.hessian = hessian
        self._V_exprs = [V] + gV                                           # for a box chi's faces (:meth:`V`)

    @functools.cached_property
    def value(self) -> BoxProgram:
        return BoxProgram(self._V_exprs, self._syms)

    @functools.cached_property
    def value_hessian(self) -> BoxProgram | None:
        return BoxProgram(self.hessian.value_entries, self._syms) if self.hessian is not None else None

    def _deviations(self, lo, hi, c) -> list[Iv]:
        return [Iv(down(lo[:, i] - c[:, i]), up(hi[:, i] - c[:, i])) for i in range(self.n)]

    def _first_order(self, at_centre: Iv, gradient: Sequence[Iv], dev: Sequence[Iv]) -> Iv:
        form = at_centre
        for g, d in zip(gradient, dev):
            form = form + g * d
        return form

    def _second_order(self, at_centre: Iv, gradient: Sequence[Iv], Hlo, Hhi, dev: Sequence[Iv]) -> Iv:
        """``q(c) + g . d + d' H d / 2`` with ``g`` the enclosure at the centre, ``H`` on the box."""
        form = self._first_order(at_centre, gradient, dev)
        n = self.n
        for j in range(n):
            form = form + Iv(Hlo[:, j, j], Hhi[:, j, j]).scale(0.5) * power_int(dev[j], 2)
            for k in range(j + 1, n):
                form = form + Iv(Hlo[:, j, k], Hhi[:, j, k]) * (dev[j] * dev[k])
        return form

    @staticmethod
    def _stacked(prog: BoxProgram, lo: np.ndarray, hi: np.ndarray, c: np.ndarray) -> tuple[list[Iv], list[Iv]]:
        """``prog`` on the boxes and at their centres, in one call."""
        k = len(lo)
        out = prog(np.concatenate([lo, c]), np.concatenate([hi, c]))
        return [v[:k] for v in out], [v[k:] for v in out]

    def __call__(self, lo: np.ndarray, hi: np.ndarray, level: float | None = None) -> tuple[list, list]:
        """The enclosures ``[V, dV/dt]`` on the boxes and at their centres. With ``level``,
        the second-order forms are computed only for the boxes the first-order ones leave
        undecided (neither ``V > level`` nor ``dV/dt < 0`` shown)."""
        c = (lo + hi) / 2
        n = self.n
        on_box, on_centre = self._stacked(self.first, lo, hi, c)
        natural, at_centre, gradient = on_box[:2], on_centre[:2], on_box[2:]
        dev = self._deviations(lo, hi, c)
        out = [nat.meet(self._first_order(at, gradient[j * n:(j + 1) * n], dev))
               for j, (nat, at) in enumerate(zip(natural, at_centre))]
        if self.hessian is None:
            return out, at_centre
        todo = np.ones(len(lo), dtype=bool) if level is None else ~((out[0].lo > level) | (out[1].hi < 0))
        if not np.any(todo):
            return out, at_centre
        L, H = lo[todo], hi[todo]
        grad_c, d = [g[todo] for g in on_centre[2:]], [v[todo] for v in dev]
        for j, (Hl, Hh) in enumerate(self.hessian.both(L, H)):
            form = out[j][todo].meet(self._second_order(at_centre[j][todo], grad_c[j * n:(j + 1) * n], Hl, Hh, d))
            lo_, hi_ = np.array(out[j].lo, copy=True), np.array(out[j].hi, copy=True)
            lo_[todo], hi_[todo] = form.lo, form.hi
            out[j] = Iv(lo_, hi_)
        return out, at_centre

    def V(self, lo: np.ndarray, hi: np.ndarray):
        """The enclosure of ``V`` on the boxes (natural and centred forms), and at their centres."""
        c = (lo + hi) / 2
        on_box, on_centre = self._stacked(self.value, lo, hi, c)
        dev = self._deviations(lo, hi, c)
        at_centre = on_centre[0]
        out = on_box[0].meet(self._first_order(at_centre, on_box[1:], dev))
        if self.value_hessian is not None:
            HVlo, HVhi = _symmetric(self.value_hessian(lo, hi), self.n, len(lo))
            out = out.meet(self._second_order(at_centre, on_centre[1:], HVlo, HVhi, dev))
        return out, at_centre


def _symmetric(entries: Sequence[Iv], n: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The upper triangle's enclosures (row by row) as full symmetric arrays ``(boxes, n, n)``."""
    lo, hi = np.empty((count, n, n)), np.empty((count, n, n))
    e = 0
    for j in range(n):
        for k in range(j, n):
            lo[:, j, k] = lo[:, k, j] = entries[e].lo
            hi[:, j, k] = hi[:, k, j] = entries[e].hi
            e += 1
    return lo, hi


class HessianCore:
    """A box ``K`` about the origin on which ``dV/dt < 0`` except at the origin, proven from
    the Hessian of ``dV/dt`` (second-order Taylor form with integral remainder): when
    ``F(0) = 0`` and ``grad V(0) = 0``, ``dV/dt`` and its gradient vanish at the origin, so
    ``dV/dt(x) = int_0^1 (1 - t) x' H(t x) x dt`` with ``H`` the Hessian of ``dV/dt``; ``K``
    is convex and holds 0, so ``t x`` lies in ``K`` and a negative definite ``H`` on every box
    of a cover of ``K`` makes ``dV/dt(x) < 0`` for every ``x != 0`` in ``K``. Near the origin,
    where ``dV/dt`` vanishes to second order and no first-order form can show its sign, this
    replaces the excluded ball of the plain search by a proof.

    ``V`` must be a polynomial (the independent checker differentiates it exactly) and ``F``
    twice differentiable (no ``abs`` or ``sign``); :meth:`unavailable` says why not."""

    def __init__(self, V: sp.Expr, F: Sequence[sp.Expr], symbols: Sequence[sp.Symbol], loop: ClosedLoop | None = None):
        xs, n = list(symbols), len(symbols)
        loop = loop if loop is not None else ClosedLoop(V, F, xs)
        gV, HV, dF = loop.gV, loop.HV, loop.dF
        d3V = jacobian([HV[i][j] for i in range(n) for j in range(n)], xs)       # d/dx_k V_ij, row i n + j
        d2F = jacobian([dF[i][j] for i in range(n) for j in range(n)], xs)       # d/dx_k dF_i/dx_j, row i n + j
        entries = []
        for j in range(n):                                  # H_jk = d2/dx_j dx_k sum_i V_i F_i, j <= k
            for k in range(j, n):
                entries.append(sum((d3V[i * n + j][k] * F[i] + HV[i][j] * dF[i][k] + HV[i][k] * dF[i][j]
                                    + gV[i] * d2F[i * n + j][k] for i in range(n)), sp.Integer(0)))
        self.n = n
        self.value_entries = [HV[j][k] for j in range(n) for k in range(j, n)]    # V's Hessian, beside
        self.program = BoxProgram(self.value_entries + entries, xs)          # one program for both

    @staticmethod
    def unavailable(V: sp.Expr, F: Sequence[sp.Expr], symbols: Sequence[sp.Symbol]) -> str | None:
        """Why the Hessian form does not apply to this ``V`` and ``F`` (None when it does)."""
        xs = list(symbols)
        origin = {x: 0 for x in xs}
        if not V.is_polynomial(*xs):
            return "V_hat is not a polynomial"
        if any(f.has(sp.Abs, sp.sign) for f in F):
            return "the closed loop is not twice differentiable (abs or sign)"
        if any(sp.diff(V, x).subs(origin) != 0 for x in xs):
            return "grad V_hat(0) is not 0"
        if any(sp.simplify(exact(f).subs(origin)) != 0 for f in F):
            return "the origin is not an equilibrium of the closed loop"
        return None

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Enclosures of the Hessian on the boxes, as arrays ``(boxes, n, n)`` of lower and upper bounds."""
        return self.both(lo, hi)[1]

    def both(self, lo: np.ndarray, hi: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """The Hessians of ``V`` and of ``dV/dt`` on the boxes (:meth:`__call__`'s arrays each)."""
        out, m = self.program(lo, hi), len(self.value_entries)
        return _symmetric(out[:m], self.n, lo.shape[0]), _symmetric(out[m:], self.n, lo.shape[0])


def negative_definite(Hlo: np.ndarray, Hhi: np.ndarray) -> np.ndarray:
    """Whether every symmetric matrix between ``Hlo`` and ``Hhi`` (arrays ``(boxes, n, n)``) is
    negative definite, by Rohn's condition ``lambda_max(M) + rho(D) < 0`` (``M`` the midpoint,
    ``D`` the radius matrix, ``rho(D)`` at most its largest row sum): screened in floats,
    then every box the screen passes proven in exact rationals (``-(M + s I)`` positive
    definite by exact LDL' pivots, ``s`` the largest row sum of ``D``)."""
    from fractions import Fraction

    from .arithmetic import positive_definite_exactly
    finite = np.all(np.isfinite(Hlo) & np.isfinite(Hhi), axis=(1, 2))
    out = np.zeros(len(Hlo), dtype=bool)
    if not np.any(finite):
        return out
    M, D = (Hlo + Hhi) / 2, (Hhi - Hlo) / 2
    lam = np.full(len(Hlo), np.inf)
    lam[finite] = np.linalg.eigvalsh(M[finite])[:, -1]
    s = np.where(finite, D.sum(axis=2).max(axis=1), np.inf)
    scale = np.where(finite, np.abs(M).max(axis=(1, 2)), 1.0)
    for b in np.flatnonzero(lam + s < -1e-9 * (1 + scale)):
        lo = [[Fraction(v) for v in row] for row in Hlo[b].tolist()]
        hi = [[Fraction(v) for v in row] for row in Hhi[b].tolist()]
        n = len(lo)
        mid = [[(lo[i][j] + hi[i][j]) / 2 for j in range(n)] for i in range(n)]
        row = max(sum((hi[i][j] - lo[i][j]) / 2 for j in range(n)) for i in range(n))
        out[b] = positive_definite_exactly([[-mid[i][j] - (row if i == j else 0) for j in range(n)] for i in range(n)])
    return out


def core_box(chi: Chi, depth: int) -> tuple[np.ndarray, np.ndarray]:
    """The box about the origin whose faces are split points of chi's bisection at ``depth``
    (halving from chi's own bounds, as :func:`certify_level` splits), with 0 inside it: the
    level search's boxes then fall inside it exactly."""
    lower, upper = [], []
    for a, b in zip(chi.lower.tolist(), chi.upper.tolist()):
        for _ in range(depth):
            m = (a + b) / 2
            if m > 0:
                b = m
            elif m < 0:
                a = m
            else:                                   # 0 is a split point: the cells on both sides
                a, b = a / 2, b / 2
        lower.append(a)
        upper.append(b)
    return np.array(lower), np.array(upper)


def certify_core(hessian: HessianCore, lower: np.ndarray, upper: np.ndarray, budget: int = 200_000,
                 deadline: float = math.inf) -> list | None:
    """The cover of the box ``[lower, upper]`` by boxes on which the Hessian of ``dV/dt`` is
    negative definite (:func:`negative_definite`), as the certificate file's tokens (the
    leaf ``"hessian"``), or None when the search fails: a box centre where the Hessian is
    not negative definite, a box narrower than 1e-4 of the core's width, the budget or the
    deadline."""
    lo, hi = lower[None].astype(float), upper[None].astype(float)
    min_width = 1e-4 * float(np.max(upper - lower))
    cover, nodes, seen = _Cover(), np.zeros(1, dtype=np.int64), 0
    while len(lo):
        seen += len(lo)
        if seen > budget or time.monotonic() > deadline:
            return None
        k = len(lo)
        c = (lo + hi) / 2
        Hlo, Hhi = hessian(np.concatenate([lo, c]), np.concatenate([hi, c]))     # the boxes, then their centres
        if np.any(np.linalg.eigvalsh((Hlo[k:] + Hhi[k:]) / 2)[:, -1] >= 0):
            return None                                  # not negative definite at a point of the box
        nd = negative_definite(Hlo[:k], Hhi[:k])
        _leaves(cover, nodes[nd], "hessian")
        lo, hi, nodes = lo[~nd], hi[~nd], nodes[~nd]
        if not len(lo):
            break
        lo, hi, nodes = _bisect_widest(cover, lo, hi, nodes, np.ones(lo.shape, dtype=bool), min_width)
        if lo is None:
            return None
    return cover.tokens()


def _bisect_widest(cover: _Cover, L: np.ndarray, H: np.ndarray, nodes: np.ndarray, allowed: np.ndarray,
                   min_width: float):
    """Each box split at its middle along its widest allowed axis (the first among equal
    widths), the splits recorded in ``cover``: the halves and their nodes, or ``(None,) * 3``
    when a box is narrower than ``min_width``."""
    widths = H - L
    rows = np.arange(len(L))
    k = np.argmax(np.where(allowed, widths, -1.0), axis=1)
    if np.any(widths[rows, k] < min_width):
        return None, None, None
    mid = (L[rows, k] + H[rows, k]) / 2
    lower_hi, upper_lo = H.copy(), L.copy()
    lower_hi[rows, k] = mid
    upper_lo[rows, k] = mid
    kid = np.array([cover.split(int(node), int(a), float(m)) for node, a, m in zip(nodes, k, mid)],
                   dtype=np.int64).reshape(-1, 2)
    return np.vstack([L, upper_lo]), np.vstack([lower_hi, H]), np.concatenate([kid[:, 0], kid[:, 1]])


class _Cover:
    """The cover a search builds, as a tree: each node a leaf token or a split with its two
    halves; :meth:`tokens` writes it in the checker's order (depth first, the upper half of
    each split first, as a stack pops it)."""

    def __init__(self):
        self.token: list = [None]
        self.kids: dict[int, tuple[int, int]] = {}

    def split(self, node: int, axis: int, mid: float) -> tuple[int, int]:
        self.token[node] = ("s", axis, mid)
        a = len(self.token)
        self.token += [None, None]
        self.kids[node] = (a, a + 1)
        return a, a + 1

    def tokens(self) -> list:
        out, stack = [], [0]
        while stack:
            node = stack.pop()
            out.append(self.token[node])
            if node in self.kids:
                stack += list(self.kids[node])
        return out


def _boundary_faces(chi: Chi, lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, int, np.ndarray]]:
    """The faces of the boxes that lie on a box chi's boundary, as ``(boxes, axis, value)``:
    for each box index in ``boxes``, the box with ``x[axis] = value`` is part of chi's boundary."""
    if chi.radius is None and len(lo):
        faces = []
        for k in range(lo.shape[1]):
            for side, bound in ((lo, chi.lower[k]), (hi, chi.upper[k])):
                on = np.flatnonzero(side[:, k] == bound)
                if len(on):
                    faces.append((on, k, side[on, k]))
        return faces
    return []


def certify_level(chi: Chi, forms: LevelForms, level: float, r_min: float, budget: int = 2_000_000,
                  min_width: float | None = None, record: list | None = None,
                  deadline: float = math.inf, core: tuple[np.ndarray, np.ndarray] | None = None,
                  presplit: int = 6) -> LevelCertificate:
    """Prove the level set property of :class:`LevelCertificate` by branch and bound, one
    generation of boxes at a time (every box of a generation enclosed in one call of
    ``forms``, a :class:`LevelForms`).

    A box is discharged when ``V > level`` on it, when it lies in the excluded ball, or
    when it lies in chi with ``dV/dt < 0`` on it and, where it touches the boundary of a
    box chi, ``V > level`` on each such face (for a ball chi a box that leaves the ball
    must have ``V > level`` on the whole box). Every comparison is made on rigorous
    enclosures (true only when it holds for every point of the enclosure). A box that is
    not discharged is split at its middle along its widest axis, or, when only a face
    fails, along the widest axis of that face. A point of chi outside the excluded ball
    where ``V < level`` and ``dV/dt >= 0`` (or, on a box chi's boundary, ``V < level``)
    refutes the level at once. With ``record``, the cover is appended to it as the
    certificate file's tokens (:mod:`cladp_verify.certificate_format`). With ``core``, a box
    ``[lower, upper]`` about the origin where :func:`certify_core` proved ``dV/dt < 0``
    (but at the origin), a box inside it is discharged too (a ``core`` leaf). The first
    ``presplit`` generations are split without being enclosed (chi itself and its first
    halves are never discharged where a level is worth proving; each generation costs its
    calls, not its boxes): the cover is the same tree with those splits at its top."""
    n = len(chi.lower)

    def in_core(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        far = np.maximum(np.abs(lo), np.abs(hi))
        out = within_many(far, r_min) if r_min > 0 else np.zeros(len(lo), dtype=bool)
        if core is not None:
            out |= np.all((lo >= core[0]) & (hi <= core[1]), axis=1)
        return out

    lo, hi = chi.lower[None].astype(float), chi.upper[None].astype(float)
    min_width = min_width if min_width is not None else 1e-4 * float(np.max(chi.upper - chi.lower))
    cover, nodes, seen = _Cover(), np.zeros(1, dtype=np.int64), 0
    lo, hi, nodes = _presplit(cover, lo, hi, nodes, presplit, min_width)

    def fail(reason: str, timed_out: bool = False) -> LevelCertificate:
        return LevelCertificate(level, r_min, False, seen, timed_out=timed_out, reason=reason)

    while len(lo):
        seen += len(lo)
        if seen > budget:
            return fail(f"more than {budget} boxes")
        if time.monotonic() > deadline:
            return fail("out of time", timed_out=True)
        todo = np.ones(len(lo), dtype=bool)
        if chi.radius is not None:                              # boxes that miss a ball chi
            off = ~within_many(np.clip(0.0, lo, hi), chi.radius)
            _leaves(cover, nodes[off], "off")
            todo &= ~off
        far = np.maximum(np.abs(lo), np.abs(hi))
        inner = todo & in_core(lo, hi)
        _leaves(cover, nodes[inner], "core")
        todo &= ~inner
        idx = np.flatnonzero(todo)
        (V, Vdot), (Vc, Vdc) = forms(lo[idx], hi[idx], level)
        above = V.lo > level
        _leaves(cover, nodes[idx[above]], "above")
        keep = ~above
        idx, V, Vdot, Vc, Vdc = idx[keep], V[keep], Vdot[keep], Vc[keep], Vdc[keep]
        L, H = lo[idx], hi[idx]
        c = (L + H) / 2
        in_chi = (np.all((c >= chi.lower) & (c <= chi.upper), axis=1) if chi.radius is None
                  else within_many(c, chi.radius))
        refuting = in_chi & ~in_core(c, c) & (Vc.hi < level) & (Vdc.lo >= 0)
        if np.any(refuting):
            return fail(f"dV/dt >= 0 at {c[np.argmax(refuting)].tolist()}, where V < level")
        inside = np.ones(len(idx), dtype=bool) if chi.radius is None else within_many(far[idx], chi.radius)
        decreasing = inside & (Vdot.hi < 0)
        failed_axes = np.zeros((len(idx), n), dtype=bool)      # axes of the faces where V > level is not shown
        face_failed = np.zeros(len(idx), dtype=bool)
        for on, k, value in _boundary_faces(chi, L, H):
            flo, fhi = L[on].copy(), H[on].copy()
            flo[:, k] = fhi[:, k] = value
            Vf, Vfc = forms.V(flo, fhi)
            below = Vfc.hi < level
            if np.any(below):
                x = (flo[below][0] + fhi[below][0]) / 2
                return fail(f"V < level at {x.tolist()} on chi's boundary")
            bad = ~(Vf.lo > level)
            face_failed[on[bad]] = True
            failed_axes[on[bad]] |= np.arange(n) != k
        done = decreasing & ~face_failed
        _leaves(cover, nodes[idx[done]], "decreasing")
        split = ~done
        L, H, idx = L[split], H[split], idx[split]
        # the widest axis; for a decreasing box whose only failure is on faces, the widest
        # axis that lies in one of those faces
        allowed = np.where((decreasing[split])[:, None], failed_axes[split], True)
        if np.any(~allowed.any(axis=1)):
            return fail("V <= level is not excluded at a corner of chi")
        lo, hi, nodes = _bisect_widest(cover, L, H, nodes[idx], allowed, min_width)
        if lo is None:
            return fail(f"a box narrower than {min_width:.3g} is not discharged")
    if record is not None:
        record.extend(cover.tokens())
    return LevelCertificate(level, r_min, True, seen)


def _presplit(cover: _Cover, lo: np.ndarray, hi: np.ndarray, nodes: np.ndarray, generations: int, min_width: float):
    """The boxes after ``generations`` splits of every box along its widest axis, recorded in ``cover``."""
    for _ in range(generations):
        halves = _bisect_widest(cover, lo, hi, nodes, np.ones_like(lo, dtype=bool), min_width)
        if halves[0] is None:
            break
        lo, hi, nodes = halves
    return lo, hi, nodes


def _leaves(cover: _Cover, nodes: np.ndarray, token: str) -> None:
    for node in nodes.tolist():
        cover.token[node] = token


@dataclass(frozen=True)
class Core:
    """The box ``[lower, upper]`` about the origin where ``dV/dt < 0`` but at the origin is
    proven by :func:`certify_core`, with its cover (the certificate file's tokens)."""

    lower: np.ndarray
    upper: np.ndarray
    cover: list = field(repr=False)


def find_core(chi: Chi, V: sp.Expr, F: Sequence[sp.Expr], symbols, deadline: float = math.inf,
              deepest: int = 8, first: int = 4, budget: int = 512, loop: ClosedLoop | None = None
              ) -> tuple[HessianCore | None, Core | None, str]:
    """The Hessian of ``dV/dt`` (None where :meth:`HessianCore.unavailable`) and the largest
    box :func:`core_box` of chi, between chi / 2 and chi / 2^``deepest``, on which
    :func:`certify_core` proves ``dV/dt < 0`` but at the origin within ``budget`` boxes (the
    second-order forms of :class:`LevelForms` take over outside it), and why there is none.
    The search starts at depth ``first`` and grows the box while it is proven, or shrinks
    it until it is (two or three tries where a sweep from the deepest took eight)."""
    reason = HessianCore.unavailable(V, F, symbols)
    if reason is not None:
        return None, None, reason
    hessian = HessianCore(V, F, symbols, loop)

    def attempt(depth: int) -> Core | None:
        lower, upper = core_box(chi, depth)
        tokens = certify_core(hessian, lower, upper, budget=budget, deadline=deadline)
        return Core(lower, upper, tokens) if tokens is not None else None

    core = attempt(first)
    if core is not None:
        for depth in range(first - 1, 0, -1):           # grow while it holds
            bigger = attempt(depth)
            if bigger is None:
                break
            core = bigger
    else:
        for depth in range(first + 1, deepest + 1):     # shrink until it holds
            core = attempt(depth)
            if core is not None:
                break
    if core is None:
        return hessian, None, (f"the Hessian of dV_hat/dt is not proven negative definite on the box chi / "
                               f"2^{deepest} about the origin")
    return hessian, core, ""


def boundary_minimum(chi: Chi, V: sp.Expr, symbols, starts: int = 8, seed: int = 0) -> float:
    """The smallest value of ``V`` found on chi's boundary by local minimization (L-BFGS-B
    on each face of a box chi, on the sphere of a ball chi, from each face's centre and
    ``starts`` seeded points): a value at a point of the boundary, so no level at or above
    it can be certified. Sampled estimates of the level in several dimensions lie far
    above it (the sampled boundary misses the minimum), and each level the search refutes
    costs a generation of boxes."""
    from scipy.optimize import minimize

    from .expressions import Program
    xs = list(symbols)
    n = len(xs)
    prog = Program([V] + [sp.diff(V, x) for x in xs], xs)
    rng = np.random.default_rng(seed)
    best = math.inf

    def run(fun, x0, bounds=None):
        nonlocal best
        r = minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": 200})
        if np.isfinite(r.fun):
            best = min(best, float(r.fun))

    if chi.radius is None:
        for k in range(n):
            for side in (chi.lower[k], chi.upper[k]):
                others = [j for j in range(n) if j != k]

                def fun(y, k=k, side=side, others=others):
                    x = np.empty(n)
                    x[k], x[others] = side, y
                    v = prog.scalar(x)
                    return v[0], v[1:][others]
                if not others:                                  # a 1-D chi: its ends are the boundary
                    best = min(best, float(prog.scalar([side])[0]))
                    continue
                lo, hi = chi.lower[others], chi.upper[others]
                for y0 in [(lo + hi) / 2] + [rng.uniform(lo, hi) for _ in range(starts)]:
                    run(fun, y0, list(zip(lo, hi)))
    else:
        R = chi.radius

        def on_sphere(y):
            r = float(np.linalg.norm(y))
            x = R * y / r
            v = prog.scalar(x)
            g = v[1:]
            return v[0], R * (g - x * (g @ x) / (R * R)) / r           # the gradient along the sphere
        for y0 in rng.normal(size=(starts + 2 * n, n)):
            run(on_sphere, y0)
    return best


def region_of_attraction(chi: Chi, V: sp.Expr, F: Sequence[sp.Expr], symbols, estimate: float, r_min: float,
                         steps: int = 12, time_limit: float = math.inf, loop: ClosedLoop | None = None
                         ) -> LevelCertificate:
    """The largest level below ``estimate`` (the sampled level) that :func:`certify_level`
    proves for ``dV/dt = grad V . F``, to ``2^-steps`` of the estimate; level 0 with
    ``certified = False`` when none is; the estimate is first lowered below the smallest
    ``V`` found on chi's boundary (:func:`boundary_minimum`). Near the origin the search first looks for a
    Hessian core (:func:`find_core`): where there is one, ``dV/dt < 0`` is proven on the
    whole sublevel set but the origin (``r_min`` 0); else the ball of radius ``r_min`` is
    left out of the claim. The proven level is usually just below the sampled one, so the
    levels ``estimate (1 - 2^-k)`` are tried from ``k = steps`` down first, and the
    bisection runs between the last two of them. Past ``time_limit`` seconds the search
    stops: the result is the largest level proven by then (``timed_out`` set), or level 0.
    A certified result carries its cover (the certificate file's tokens) and its core.
    ``loop`` is :class:`ClosedLoop` of ``V`` and ``F`` where the caller has it already."""
    symbols = list(symbols)
    loop = loop if loop is not None else ClosedLoop(V, F, symbols)
    deadline = time.monotonic() + time_limit
    edge = boundary_minimum(chi, V, symbols)
    if math.isfinite(edge) and 0 < edge < estimate:
        estimate = edge * (1 - 2.0 ** -steps)          # levels at or above it are false
    hessian, core, why = find_core(chi, V, F, symbols, deadline, loop=loop)
    prog = LevelForms(V, loop.Vdot, symbols, hessian, loop)
    if core is not None:
        r_min = 0.0
    best: LevelCertificate | None = None

    def certify(level: float) -> LevelCertificate:
        nonlocal best
        cover: list = []
        cert = certify_level(chi, prog, level, r_min, deadline=deadline, record=cover,
                             core=None if core is None else (core.lower, core.upper))
        cert.cover.extend(cover)
        if cert.timed_out:
            raise _OutOfTime
        if cert.certified and (best is None or cert.level > best.level):
            best = cert
        return cert

    def result(cert: LevelCertificate | None, timed_out: bool = False) -> LevelCertificate:
        if cert is None:
            return LevelCertificate(0.0, r_min, False, 0, timed_out=timed_out, reason=why, core=core)
        return LevelCertificate(cert.level, r_min, cert.certified, cert.boxes, timed_out=timed_out,
                                cover=cert.cover, reason=cert.reason, core=core)

    try:
        first = certify(estimate)
        if first.certified:
            return result(first)
        hi = estimate
        for k in range(steps, 0, -1):                  # galloping down from the estimate
            level = estimate * (1 - 2.0 ** -k)
            if certify(level).certified:
                return result(_bisect(certify, level, hi, best, max(0, steps - k - 1)))
            hi = level
        found = _bisect(certify, 0.0, hi, None, steps)
        return result(found) if found is not None else LevelCertificate(0.0, r_min, False, first.boxes,
                                                                      reason=first.reason, core=core)
    except _OutOfTime:
        return result(best, timed_out=True)


class _OutOfTime(Exception):
    """The certificate search reached its time limit."""


def _bisect(certify: Callable, lo: float, hi: float, best, steps: int):
    """``steps`` bisections of ``[lo, hi]`` (``lo`` certified as ``best``, ``hi`` not);
    the certificate of the largest level proven."""
    for _ in range(steps):
        mid = (lo + hi) / 2
        cert = certify(mid)
        if cert.certified:
            lo, best = mid, cert
        else:
            hi = mid
    return best
