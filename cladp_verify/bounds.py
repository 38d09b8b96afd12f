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

import heapq
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import sympy as sp

from .arithmetic import BallArithmetic, Tree, exact, rational
from .expressions import expanded_terms

BUDGET = 6000          # boxes split at most, per bound
MAX_EXPANDED_TERMS = 5000   # a term of the model is expanded (to find its state factors) up to this size
REL_TOL = 2e-3
_MEMO: dict = {}       # bounds that depend on the model and chi only (ChiConstants._memo)


def _flint():
    from flint import arb
    return arb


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


# ---- interval evaluation of SymPy trees ----------------------------------------------------

class IntervalProgram:
    """Many expressions of the same symbols evaluated on a box in ball arithmetic
    (:class:`cladp_verify.arithmetic.BallArithmetic`), common subexpressions shared (the
    compiler of :class:`cladp_verify.expressions.Program`, over arb balls). Every Float of
    the trees is taken as the exact rational of its double (:func:`~cladp_verify.arithmetic.exact`)."""

    def __init__(self, exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol]):
        tree = Tree([exact(e) for e in exprs], symbols, "_iv")
        self.n_in, self.n_env = tree.n_in, tree.n_env
        self._steps = tree.compile(BallArithmetic(_flint()))

    def __call__(self, box: list) -> list:
        env = self._steps.fill(list(box) + [None] * (self.n_env - self.n_in))
        return [f(env) for f in self._steps.outs]


# ---- norms of interval matrices, rigorous upper bounds ---------------------------------------

def abs_upper(values) -> np.ndarray:
    """Upper bounds of ``|v|`` (inf where the enclosure is not finite), one ulp up: the
    conversion to float rounds to nearest."""
    return np.array([math.nextafter(float(v.abs_upper()), math.inf) if v.is_finite() else math.inf for v in values],
                    dtype=float)


def _spectral_small(flat: list, rows: int, cols: int) -> float | None:
    """``||A||_2`` of the ``rows x cols`` matrix given row-major, in plain floats, for one
    or two rows or columns: the Euclidean norm for a row or a column, the closed form
    ``sqrt(lambda_max)`` of the 2 x 2 Gram matrix for two (a relative error of a few ulps,
    no cancellation: every term is nonnegative); None for larger matrices. A branch and
    bound asks for tens of thousands of these, where NumPy's per-call cost would dominate."""
    if rows == 1 or cols == 1:
        return math.sqrt(math.fsum(v * v for v in flat))
    if rows == 2:
        u, v = flat[:cols], flat[cols:]
    elif cols == 2:
        u, v = flat[0::2], flat[1::2]
    else:
        return None
    a, d, b = math.fsum(x * x for x in u), math.fsum(y * y for y in v), math.fsum(x * y for x, y in zip(u, v))
    return math.sqrt((a + d) / 2 + math.sqrt(((a - d) / 2) ** 2 + b * b))


def spectral_norm(A: np.ndarray) -> float:
    """``||A||_2`` of a small matrix (:func:`_spectral_small`, else an SVD)."""
    A = np.atleast_2d(A)
    small = _spectral_small(A.ravel().tolist(), *A.shape)
    return small if small is not None else float(np.linalg.norm(A, 2))


def norm_upper_flat(flat: list, rows: int, cols: int) -> float:
    """An upper bound of the spectral norm of every matrix ``M`` with ``|M_ij| <= A_ij``,
    ``A`` the ``rows x cols`` matrix given row-major as a list of nonnegative floats:
    ``||M|| <= || |M| || <= ||A||`` (the spectral norm is monotone on nonnegative
    matrices), with ``||A||`` inflated by 1e-10 (its error is about 1e-16 relative), and
    never above the Frobenius norm of ``A``."""
    if not all(math.isfinite(v) for v in flat):
        return math.inf
    fro = math.sqrt(math.fsum(v * v for v in flat))
    spec = _spectral_small(flat, rows, cols)
    if spec is None:
        spec = float(np.linalg.norm(np.array(flat).reshape(rows, cols), 2))
    return math.nextafter(min(fro * (1 + 1e-12), spec * (1 + 1e-10)), math.inf)


def matrix_norm_upper(absM: np.ndarray) -> float:
    """:func:`norm_upper_flat` of a (small) array of nonnegative entries."""
    A = np.atleast_2d(absM)
    return norm_upper_flat(A.ravel().tolist(), *A.shape)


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

    def meets(self, lo, hi) -> bool:
        """Whether the box ``[lo, hi]`` meets chi."""
        if self.radius is None:
            return True
        return within([min(max(0.0, a), b) for a, b in zip(lo, hi)], self.radius)

    def contains(self, x) -> bool:
        if self.radius is None:
            return all(a <= v <= b for v, a, b in zip(x, self.lower.tolist(), self.upper.tolist()))
        return math.hypot(*x) <= self.radius


def to_box(lo, hi) -> list:
    """The box ``[lo, hi]`` as arb balls, each the union of its two (exact, binary)
    endpoints, so that it encloses the interval however narrow it is."""
    arb = _flint()
    return [arb(float(a)).union(arb(float(b))) for a, b in zip(lo, hi)]


def sup(chi: Chi, upper_on: Callable, value_at: Callable, budget: int = BUDGET, rel_tol: float = REL_TOL) -> Bound:
    """A proven upper bound of ``sup_{x in chi} q(x)`` for a quantity ``q >= 0``.

    ``upper_on(lo, hi)`` bounds ``q`` from above on the box ``[lo, hi]`` (rigorously);
    ``value_at(x)`` is ``q`` at a point (boxes and points are tuples of floats). Boxes that
    miss chi are dropped; the box with the largest bound (the first made, among equal
    bounds) is split along its widest side until the bound is within ``rel_tol`` of the
    best value at a centre inside chi (a centre outside a ball chi is pulled onto its
    sphere, where suprema often lie), or ``budget`` splits are done.
    """
    best = 0.0
    heap: list = []
    made = 0
    R = chi.radius

    def push(lo, hi):
        nonlocal best, made
        if not chi.meets(lo, hi):
            return
        c = tuple((a + b) / 2 for a, b in zip(lo, hi))
        if R is not None:
            r = math.hypot(*c)
            if r > R:                                         # the centre pulled onto the ball
                c = tuple(v * (R * (1 - 1e-12) / r) for v in c)
        if chi.contains(c):
            best = max(best, float(value_at(c)))
        u = float(upper_on(lo, hi))
        made += 1
        heapq.heappush(heap, (-(u if math.isfinite(u) else math.inf), made, lo, hi))

    push(tuple(chi.lower.tolist()), tuple(chi.upper.tolist()))
    splits = 0
    while heap and splits < budget:
        u = -heap[0][0]
        if u <= best * (1 + rel_tol) + 1e-300:
            break
        _, _, lo, hi = heapq.heappop(heap)
        widths = [b - a for a, b in zip(lo, hi)]
        k = widths.index(max(widths))
        mid = (lo[k] + hi[k]) / 2
        push(lo, hi[:k] + (mid,) + hi[k + 1:])
        push(lo[:k] + (mid,) + lo[k + 1:], hi)
        splits += 1
    upper = -heap[0][0] if heap else 0.0
    return Bound(upper=float(upper), lower=best, boxes=len(heap), converged=upper <= best * (1 + rel_tol) + 1e-300)


def min_norm(lo, hi) -> float:
    """The smallest ``||x||`` over the box (a lower bound, rounded down)."""
    return math.nextafter(math.hypot(*(min(max(0.0, a), b) for a, b in zip(lo, hi))) * (1 - 1e-12), 0.0)


def abs_upper_list(values) -> list:
    """:func:`abs_upper` as a list of floats."""
    return [math.nextafter(float(v.abs_upper()), math.inf) if v.is_finite() else math.inf for v in values]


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
    return IntervalProgram(h, symbols) if h is not None else None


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
        n = model.n
        self.Rinv = np.asarray(Rinv, float)
        self.R_norm = float(np.nextafter(np.linalg.norm(Rinv, 2) * (1 + 1e-9), math.inf))
        # the values at points come from the trees in floats, as the run folds them; the
        # enclosures from the same trees with exact constants (arithmetic.exact), combined
        # with the exact rationals of theta and the weights, so that SymPy rounds nothing
        th = sp.Matrix([sp.Float(float(t)) for t in theta])
        self.f = model.f0 + model.Y * th
        self.Y_exact = exact(model.Y)
        self.f_exact = exact(model.f0) + self.Y_exact * sp.Matrix([rational(t) for t in theta])
        origin = {s: 0 for s in self.syms}
        self.f_zero = all(sp.simplify(e.subs(origin)) == 0 for e in self.f_exact)
        self.Y_zero = all(sp.simplify(e.subs(origin)) == 0 for e in self.Y_exact)
        self.Bg = model.dsigma * model.g                                   # L x m
        self._dsigma = IntervalProgram(_vec(model.dsigma), self.syms)
        self._Bg = IntervalProgram(_vec(exact(model.dsigma) * exact(model.g)), self.syms)
        self._Y = IntervalProgram(_vec(self.Y_exact), self.syms)
        self._dY = IntervalProgram([sp.diff(e, s) for e in self.Y_exact for s in self.syms], self.syms)
        self.theta = np.asarray(theta, float)
        from .expressions import Program
        self._points = Program(_vec(model.dsigma) + _vec(self.Bg) + _vec(model.Y) + _vec(self.f), self.syms)
        self._cuts = np.cumsum([len(model.dsigma), len(self.Bg), len(model.Y)])
        self.eps = None
        if v_star is not None and W_star is not None:
            W = sp.Matrix([sp.Float(float(w)) for w in W_star])
            e = v_star - (W.T * model.basis)[0]
            grad = [sp.diff(e, s) for s in self.syms]
            e_exact = exact(v_star) - (sp.Matrix([rational(w) for w in W_star]).T * exact(model.basis))[0]
            self._eps = IntervalProgram([e_exact], self.syms)
            self._deps = IntervalProgram([sp.diff(e_exact, s) for s in self.syms], self.syms)
            self._eps_pts = Program([e] + grad, self.syms)
            self.eps = True
        self.n = n

    def _at(self, x):
        v = self._points.scalar(x)
        m, (a, b, c) = self.model, self._cuts
        return v[:a].reshape(m.L, m.n), v[a:b].reshape(m.L, m.m), v[b:c].reshape(m.n, m.p), v[c:]

    def sup_dsigma(self, chi: Chi) -> Bound:
        L, n = self.model.L, self.n
        return self._memo("sup_dsigma", (self.model.dsigma,), chi, lambda: sup(
            chi, lambda lo, hi: matrix_norm_upper(abs_upper(self._dsigma(to_box(lo, hi))).reshape(L, n)),
            lambda x: spectral_norm(self._at(x)[0])))

    def sup_G_sigma(self, chi: Chi) -> Bound:
        """``||G_sigma|| <= ||R^-1|| ||sigma' g||^2`` (equal for one input)."""
        L, m = self.model.L, self.model.m
        def value(x):
            Bg = self._at(x)[1]
            return spectral_norm(Bg @ self.Rinv @ Bg.T)
        return self._memo("sup_G_sigma", (self.Bg, self.Rinv.tobytes()), chi, lambda: sup(
            chi, lambda lo, hi: self.R_norm * matrix_norm_upper(abs_upper(self._Bg(to_box(lo, hi))).reshape(L, m)) ** 2,
            value))

    def sup_G(self, chi: Chi) -> Bound:
        """``||g R^-1 g'|| <= ||R^-1|| ||g||^2`` (equal for one input), rounded upward. The
        programs are compiled only when the bound is not memoized (a sweep's later runs)."""
        def compute() -> Bound:
            from .expressions import Program
            n, m = self.n, self.model.m
            g_box = IntervalProgram(_vec(exact(self.model.g)), self.syms)
            g_at = Program(_vec(self.model.g), self.syms)

            def value(x):
                g = g_at.scalar(x).reshape(n, m)
                return spectral_norm(g @ self.Rinv @ g.T)

            def upper(lo, hi):
                norm = matrix_norm_upper(abs_upper(g_box(to_box(lo, hi))).reshape(n, m))
                return float(np.nextafter(self.R_norm * norm * norm * (1 + 1e-15), math.inf))
            return sup(chi, upper, value)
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
            d = abs_upper_list(program(to_box(lo, hi)))            # (rows, cols, n) row-major
            if cols == 1:                                          # [A_1 ... A_n] is d as rows x n
                return min(norm_upper_flat(d, rows, n), norm_upper_flat(d, rows * n, 1))
            blocks = [np.array(d).reshape(rows, cols, n)[:, :, k] for k in range(n)]
            return min(matrix_norm_upper(np.hstack(blocks)), matrix_norm_upper(np.vstack(blocks)))

        def upper(lo, hi):
            r = min_norm(lo, hi)
            factored = mean_value(lo, hi, fprog) if fprog is not None else math.inf
            if r <= 0:
                return min(factored, mean_value(lo, hi))
            hull = mean_value(tuple(min(a, 0.0) for a in lo), tuple(max(b, 0.0) for b in hi))
            return min(factored, hull, norm_upper_flat(abs_upper_list(prog(to_box(lo, hi))), rows, cols) / r)

        def value(x):
            nx = math.hypot(*x)
            return spectral_norm(np.atleast_2d(at(x))) / nx if nx > 1e-12 else 0.0
        return sup(chi, upper, value)

    def L_Y(self, chi: Chi) -> Bound:
        m = self.model
        return self._memo("L_Y", (m.Y,), chi, lambda: self._lipschitz(
            chi, self._Y, self._dY, m.n, m.p, self.Y_zero, lambda x: self._at(x)[2],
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
        prog = IntervalProgram(_vec(F_exact), self.syms)
        dprog = IntervalProgram([sp.diff(e, s) for e in F_exact for s in self.syms], self.syms)
        at = Program(_vec(F), self.syms)
        return self._lipschitz(chi, prog, dprog, self.n, 1, True, lambda x: at.scalar(x).reshape(-1, 1),
                               _factored(_vec(F_exact), self.syms))

    def eps_bar(self, chi: Chi) -> Bound | None:
        if not self.eps:
            return None
        return sup(chi, lambda lo, hi: float(abs_upper(self._eps(to_box(lo, hi)))[0]),
                   lambda x: abs(self._eps_pts.scalar(x)[0]))

    def eps_prime(self, chi: Chi) -> Bound | None:
        if not self.eps:
            return None
        return sup(chi, lambda lo, hi: float(np.nextafter(np.linalg.norm(abs_upper(self._deps(to_box(lo, hi)))),
                                                          math.inf)),
                   lambda x: np.linalg.norm(self._eps_pts.scalar(x)[1:]))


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




class LevelProgram:
    """``[V, dV/dt]`` on a box for :func:`certify_level`: each the intersection of the
    natural interval extension and the mean-value (centred) form ``q(c) + grad q(box) .
    (box - c)`` about the box's centre ``c``, whose overestimate shrinks with the square
    of the width (the natural form's only with the width), so that in three or four
    dimensions the boxes near the excluded ball need not be tiny. :meth:`point` gives
    the values at a point, which the search uses to refute a level at once."""

    def __init__(self, V: sp.Expr, Vdot: sp.Expr, symbols: Sequence[sp.Symbol]):
        syms = list(symbols)
        self.natural = IntervalProgram([V, Vdot], syms)
        self.gradient = IntervalProgram([sp.diff(q, x) for q in (V, Vdot) for x in syms], syms)
        self.n = len(syms)

    def point(self, c: Sequence[float]) -> list:
        arb = _flint()
        return self.natural([arb(float(v)) for v in c])

    centre: list | None = None      # [V, dV/dt] at the centre of the box last enclosed

    def __call__(self, box: list) -> list:
        arb = _flint()
        natural = self.natural(box)
        mid = [b.mid() for b in box]
        at_mid = self.centre = self.natural(mid)
        g = self.gradient(box)
        dev = [b - m for b, m in zip(box, mid)]
        out = []
        for j, (nat, c) in enumerate(zip(natural, at_mid)):
            centred = c + sum((g[j * self.n + i] * dev[i] for i in range(self.n)), arb(0))
            out.append(_meet(nat, centred))
        return out


def _meet(a, b):
    """The intersection of two enclosures of the same range (either may be non-finite)."""
    if not b.is_finite():
        return a
    if not a.is_finite():
        return b
    return a.intersection(b)


def _boundary_faces(chi: Chi, lo: tuple, hi: tuple) -> list[tuple[int, float]]:
    """The faces of the box ``[lo, hi]`` that lie on a box chi's boundary, as ``(axis,
    value)``: the box ``[lo, hi]`` with ``x[axis] = value`` is part of chi's boundary."""
    if chi.radius is not None:
        return []
    faces = []
    for k, (a, b, cl, cu) in enumerate(zip(lo, hi, chi.lower.tolist(), chi.upper.tolist())):
        faces += [(k, a)] if a == cl else []
        faces += [(k, b)] if b == cu else []
    return faces


def _face(lo: tuple, hi: tuple, axis: int, value: float) -> tuple[tuple, tuple]:
    return lo[:axis] + (value,) + lo[axis + 1:], hi[:axis] + (value,) + hi[axis + 1:]


def certify_level(chi: Chi, prog: IntervalProgram | LevelProgram, level: float, r_min: float, budget: int = 40000,
                  min_width: float | None = None, record: list | None = None,
                  deadline: float = math.inf) -> LevelCertificate:
    """Prove the level set property of :class:`LevelCertificate` by branch and bound;
    ``prog(box)`` returns the enclosures ``[V, dV/dt]`` on a box.

    A box is discharged when ``V > level`` on it, when it lies in the excluded ball, or
    when it lies in chi with ``dV/dt < 0`` on it and, where it touches the boundary of a
    box chi, ``V > level`` on each such face (for a ball chi a box that leaves the ball
    must have ``V > level`` on the whole box). Every comparison is made on arb balls
    (true only when it holds for every point of the enclosure). A box that is not
    discharged is split along its widest axis, or, when only a face fails, along the
    widest axis of that face. With ``record``, the cover is appended to it as the
    certificate file's tokens (:mod:`cladp_verify.certificate_format`), in visiting order."""
    note = record.append if record is not None else (lambda token: None)
    point = getattr(prog, "point", None)

    def refuted(lo, hi, faces) -> bool:
        """A point of chi, outside the excluded ball, where ``V < level`` and ``dV/dt >= 0``
        (or, on a box chi's boundary, ``V < level``): the level is false, stop at once. The
        centre's values are those ``prog`` just computed for the box's centred form."""
        if point is None:
            return False
        c = [(a + b) / 2 for a, b in zip(lo, hi)]
        if not chi.contains(c) or within(c, r_min):
            return False
        Vc, Vdc = getattr(prog, "centre", None) or point(c)
        if Vc < level and Vdc >= 0:
            return True
        return any(point(c[:k] + [v] + c[k + 1:])[0] < level for k, v in faces)

    lo0, hi0 = tuple(chi.lower.tolist()), tuple(chi.upper.tolist())
    min_width = min_width if min_width is not None else 1e-4 * max(b - a for a, b in zip(lo0, hi0))
    stack, seen = [(lo0, hi0)], 0
    while stack:
        lo, hi = stack.pop()
        seen += 1
        if seen > budget:
            return LevelCertificate(level, r_min, False, seen)
        if seen % 256 == 0 and time.monotonic() > deadline:
            return LevelCertificate(level, r_min, False, seen, timed_out=True)
        if not chi.meets(lo, hi):
            note("off")
            continue
        far = [max(abs(a), abs(b)) for a, b in zip(lo, hi)]        # the farthest corner
        if within(far, r_min):
            note("core")
            continue                                          # inside the excluded ball
        V, Vdot = prog(to_box(lo, hi))
        if V > level:
            note("above")
            continue                                          # outside the sublevel set
        faces = _boundary_faces(chi, lo, hi)
        if refuted(lo, hi, faces):
            return LevelCertificate(level, r_min, False, seen)
        inside = chi.radius is None or within(far, chi.radius)
        decreasing = inside and Vdot < 0
        failed = [(k, v) for k, v in faces if not prog(to_box(*_face(lo, hi, k, v)))[0] > level]
        if decreasing and not failed:
            note("decreasing")
            continue                                          # V decreases here, and is above level on chi's faces
        widths = [b - a for a, b in zip(lo, hi)]
        axes = range(len(lo)) if not decreasing else sorted({j for k, _ in failed for j in range(len(lo)) if j != k})
        if not axes:
            return LevelCertificate(level, r_min, False, seen)   # a corner of chi (or a 1-D chi's end) with V <= level
        k = max(axes, key=lambda j: (widths[j], -j))
        if widths[k] < min_width:
            return LevelCertificate(level, r_min, False, seen)
        mid = (lo[k] + hi[k]) / 2
        note(("s", k, mid))
        stack += [(lo, hi[:k] + (mid,) + hi[k + 1:]), (lo[:k] + (mid,) + lo[k + 1:], hi)]
    return LevelCertificate(level, r_min, True, seen)


def region_of_attraction(chi: Chi, V: sp.Expr, Vdot: sp.Expr, symbols, estimate: float, r_min: float,
                         steps: int = 12, time_limit: float = math.inf) -> LevelCertificate:
    """The largest level below ``estimate`` (the sampled level) that :func:`certify_level`
    proves, to ``2^-steps`` of the estimate; level 0 with ``certified = False`` when none
    is. The proven level is usually just below the sampled one, so the levels
    ``estimate (1 - 2^-k)`` are tried from ``k = steps`` down first, and the bisection
    runs between the last two of them. Past ``time_limit`` seconds the search stops: the
    result is the largest level proven by then (``timed_out`` set), or level 0. A certified
    result carries its cover (the certificate file's tokens)."""
    prog = LevelProgram(V, Vdot, symbols)
    deadline = time.monotonic() + time_limit
    best: LevelCertificate | None = None

    def certify(level: float) -> LevelCertificate:
        nonlocal best
        cover: list = []
        cert = certify_level(chi, prog, level, r_min, deadline=deadline, record=cover)
        cert.cover.extend(cover)
        if cert.timed_out:
            raise _OutOfTime
        if cert.certified and (best is None or cert.level > best.level):
            best = cert
        return cert

    try:
        first = certify(estimate)
        if first.certified:
            return first
        hi = estimate
        for k in range(steps, 0, -1):                  # galloping down from the estimate
            level = estimate * (1 - 2.0 ** -k)
            if certify(level).certified:
                return _bisect(certify, level, hi, best, max(0, steps - k - 1))
            hi = level
        found = _bisect(certify, 0.0, hi, None, steps)
        return found if found is not None else LevelCertificate(0.0, r_min, False, first.boxes)
    except _OutOfTime:
        if best is not None:
            return LevelCertificate(best.level, r_min, True, best.boxes, timed_out=True, cover=best.cover)
        return LevelCertificate(0.0, r_min, False, 0, timed_out=True)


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
