"""Interval arithmetic on arrays of boxes, rounded outward: the proofs' fast arithmetic.

:class:`Iv` is an array of intervals ``[lo, hi]`` (two NumPy float arrays of one shape);
:class:`ArrayArithmetic` computes the nodes of a :class:`cladp_verify.arithmetic.Tree`
on them, so that one call of a :class:`BoxProgram` encloses its expressions on thousands
of boxes at once (the branch and bound of :mod:`cladp_verify.bounds` works on whole
generations of boxes; one box at a time in arb balls costs a thousand times more).

Why every result encloses the true range:

- ``+``, ``-``, ``*``, ``/`` and ``sqrt`` are correctly rounded in IEEE 754 double
  arithmetic (an error of at most half an ulp), so moving each computed endpoint one ulp
  outward (``nextafter``) encloses the exact result; an overflow gives an infinite
  endpoint, and an undefined one (``inf - inf``, ``0 * inf``) the whole line.
- A constant is the interval between the doubles on either side of its exact rational
  (a point when the rational is a double: :func:`cladp_verify.arithmetic.exact` makes
  every Float of a proof's trees the rational of its double).
- The elementary functions are not computed by NumPy (whose libm is not correctly
  rounded): their values at the endpoints come from arb balls (python-flint, rigorous),
  memoized per endpoint, and each function's monotone pieces and extrema (``sin`` and
  ``cos`` at ``pi/2 + k pi``, ``cosh`` at 0) are taken into account, a possible extremum
  included whenever floating-point rounding leaves it in doubt.
- Outside a function's domain (``log`` on a box meeting 0, ``asin`` beyond 1, a pole of
  ``tan``, ``1/x`` on a box holding 0) the interval is not finite, so that nothing is
  proven there (as arb's balls are not finite there).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp

from . import functions
from .arithmetic import Closure, Env, Tree, exact
from .functions import Function

_INF = math.inf


_EPS = 2.0 ** -52          # |x - r| <= ulp(r) / 2 <= |r| 2^-53 for a correctly rounded r of a normal x
_TINY = 2.0 ** -1074       # the ulp of subnormals (and of 0)


def _slack(r: np.ndarray) -> np.ndarray:
    """``|r| 2^-52 + 2^-1074``, at least one ulp of ``r``: moving a correctly rounded ``r``
    by it (itself rounded to nearest) lands beyond the exact value (a proof in
    docs/verification.md). Cheaper than ``nextafter`` by a factor of four on arrays."""
    e = np.abs(r)
    e *= _EPS
    e += _TINY
    return e


def down(r: np.ndarray) -> np.ndarray:
    """A double at or below every real that rounds to nearest to ``r``."""
    return r - _slack(r)


def up(r: np.ndarray) -> np.ndarray:
    """A double at or above every real that rounds to nearest to ``r``."""
    return r + _slack(r)


class Iv:
    """Intervals ``[lo, hi]`` elementwise (arrays of one shape, or scalars for a constant)."""

    __slots__ = ("lo", "hi")

    def __init__(self, lo: Any, hi: Any):
        self.lo, self.hi = lo, hi

    @staticmethod
    def clean(lo: np.ndarray, hi: np.ndarray) -> Iv:
        """An interval from computed endpoints: an undefined endpoint (nan) becomes infinite
        (``fmax(nan, -inf) = -inf``, and every other value, the signed zeros and the
        infinities included, is kept as it is: one ufunc per endpoint instead of two)."""
        return Iv(np.fmax(lo, -_INF), np.fmin(hi, _INF))

    def __add__(self, o: Iv) -> Iv:
        return Iv.clean(down(self.lo + o.lo), up(self.hi + o.hi))

    def __neg__(self) -> Iv:
        return Iv(-self.hi, -self.lo)

    def __mul__(self, o: Iv) -> Iv:
        a, b, c, d = self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi
        with np.errstate(invalid="ignore"):
            lo = np.minimum(np.minimum(a, b), np.minimum(c, d))
            hi = np.maximum(np.maximum(a, b), np.maximum(c, d))
        return Iv.clean(down(lo), up(hi))

    def scale(self, c: float) -> Iv:
        """``c * self`` for a double ``c`` (two products instead of four)."""
        a, b = c * self.lo, c * self.hi
        lo, hi = (a, b) if c >= 0 else (b, a)
        return Iv.clean(down(lo), up(hi))

    def meet(self, o: Iv) -> Iv:
        """The intersection of two enclosures of the same range."""
        return Iv(np.maximum(self.lo, o.lo), np.minimum(self.hi, o.hi))

    def magnitude(self) -> np.ndarray:
        """``max |v|`` (an upper bound)."""
        return np.maximum(np.abs(self.lo), np.abs(self.hi))

    def __getitem__(self, k) -> Iv:
        return Iv(self.lo[k], self.hi[k])


def point(v: np.ndarray) -> Iv:
    return Iv(v, v)


def constant(q: Fraction) -> Iv:
    """The tightest interval of doubles around the rational ``q`` (a point if it is one)."""
    f = float(q)                                   # correctly rounded
    if not math.isfinite(f):
        return Iv(-_INF if f < 0 else f, _INF if f > 0 else f)
    exact_f = Fraction(f)
    if exact_f == q:
        return Iv(f, f)
    return Iv(f, math.nextafter(f, _INF)) if exact_f < q else Iv(math.nextafter(f, -_INF), f)


def _ball_bounds(ball: Any) -> tuple[float, float]:
    """Doubles below and above an arb ball (infinite when it is not finite)."""
    if not ball.is_finite():
        return -_INF, _INF
    return (math.nextafter(float(ball.lower()), -_INF), math.nextafter(float(ball.upper()), _INF))


# ---- elementary functions: rigorous endpoint values ------------------------------------------------

_ENDPOINTS: dict[tuple[str, float], tuple[float, float]] = {}


def _values(fn: Function, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Doubles below and above ``fn`` at each double of ``v`` (arb balls, memoized)."""
    from flint import arb
    flat = np.asarray(v, float).ravel()
    uniq, inverse = np.unique(flat, return_inverse=True)
    lo, hi = np.empty(len(uniq)), np.empty(len(uniq))
    memo, name = _ENDPOINTS, fn.name
    if len(memo) > 2_000_000:
        memo.clear()
    for i, x in enumerate(uniq.tolist()):
        key = (name, x)
        got = memo.get(key)
        if got is None:
            got = memo[key] = _ball_bounds(fn.ball(arb(x))) if math.isfinite(x) else (-_INF, _INF)
        lo[i], hi[i] = got
    return lo[inverse].reshape(np.shape(v)), hi[inverse].reshape(np.shape(v))


def _increasing(fn: Function, a: Iv) -> Iv:
    lo, _ = _values(fn, a.lo)
    _, hi = _values(fn, a.hi)
    return Iv.clean(lo, hi)


def _contains_point(a: Iv, offset: float, period: float) -> np.ndarray:
    """Whether ``[lo, hi]`` may hold a point ``offset + k period`` (k an integer): decided
    in floats with a margin far above their rounding, so a point is never missed."""
    margin = 1e-9 * (1 + np.maximum(np.abs(a.lo), np.abs(a.hi)))
    k_lo = np.ceil((a.lo - margin - offset) / period)
    return k_lo * period + offset <= a.hi + margin


def _periodic(fn: Function, a: Iv, peak: float) -> Iv:
    """``sin`` (``peak = pi/2``) or ``cos`` (``peak = 0``) on intervals: the hull of the
    endpoint values and of the extrema ``+1`` at ``peak + 2k pi``, ``-1`` at ``peak + pi + 2k pi``."""
    l_lo, l_hi = _values(fn, a.lo)
    h_lo, h_hi = _values(fn, a.hi)
    lo, hi = np.minimum(l_lo, h_lo), np.maximum(l_hi, h_hi)
    wide = ~(np.abs(a.lo) < 1e6) | ~(np.abs(a.hi) < 1e6)
    hi = np.where(_contains_point(a, peak, 2 * math.pi) | wide, 1.0, hi)
    lo = np.where(_contains_point(a, peak + math.pi, 2 * math.pi) | wide, -1.0, lo)
    return Iv(np.maximum(lo, -1.0), np.minimum(hi, 1.0))


def _tan(fn: Function, a: Iv) -> Iv:
    inner = _increasing(fn, a)
    pole = _contains_point(a, math.pi / 2, math.pi) | ~(np.abs(a.lo) < 1e6) | ~(np.abs(a.hi) < 1e6)
    return Iv(np.where(pole, -_INF, inner.lo), np.where(pole, _INF, inner.hi))


def _cosh(fn: Function, a: Iv) -> Iv:
    l_lo, l_hi = _values(fn, a.lo)
    h_lo, h_hi = _values(fn, a.hi)
    zero = (a.lo <= 0) & (a.hi >= 0)
    return Iv(np.where(zero, 1.0, np.minimum(l_lo, h_lo)), np.maximum(l_hi, h_hi))


def _within(lower: float, upper: float, inner: Callable[[Function, Iv], Iv]) -> Callable[[Function, Iv], Iv]:
    """``inner`` where the interval lies in the domain ``[lower, upper]``, else not finite."""
    def f(fn: Function, a: Iv) -> Iv:
        out = inner(fn, Iv(np.clip(a.lo, lower, upper), np.clip(a.hi, lower, upper)))
        bad = (a.lo < lower) | (a.hi > upper) | np.isnan(a.lo) | np.isnan(a.hi)
        return Iv(np.where(bad, -_INF, out.lo), np.where(bad, _INF, out.hi))
    return f


def _acos(fn: Function, a: Iv) -> Iv:
    lo, _ = _values(fn, a.hi)
    _, hi = _values(fn, a.lo)
    return Iv.clean(lo, hi)


def _log(fn: Function, a: Iv) -> Iv:
    tiny = np.finfo(float).tiny
    out = _increasing(fn, Iv(np.maximum(a.lo, tiny), np.maximum(a.hi, tiny)))
    return Iv(np.where(a.lo > 0, out.lo, -_INF), np.where(a.hi > 0, out.hi, _INF))


def _sqrt(fn: Function, a: Iv) -> Iv:
    """On the argument's nonnegative part (as the ball form); IEEE's sqrt is correctly rounded."""
    with np.errstate(invalid="ignore"):
        lo, hi = np.sqrt(np.maximum(a.lo, 0.0)), np.sqrt(a.hi)
    out = Iv.clean(np.maximum(down(lo), 0.0), up(hi))
    neg = ~(a.hi >= 0)
    return Iv(np.where(neg, -_INF, out.lo), np.where(neg, _INF, out.hi))


def _abs(fn: Function, a: Iv) -> Iv:
    lo = np.where(a.lo > 0, a.lo, np.where(a.hi < 0, -a.hi, 0.0))
    return Iv(lo, np.maximum(-a.lo, a.hi))


def _sign(fn: Function, a: Iv) -> Iv:
    return Iv(np.sign(a.lo), np.sign(a.hi))


_FUNCTIONS: dict[str, Callable[[Function, Iv], Iv]] = {
    "sin": lambda fn, a: _periodic(fn, a, math.pi / 2), "cos": lambda fn, a: _periodic(fn, a, 0.0), "tan": _tan,
    "asin": _within(-1.0, 1.0, _increasing), "acos": _within(-1.0, 1.0, _acos), "atan": _increasing,
    "sinh": _increasing, "cosh": _cosh, "tanh": _increasing, "exp": _increasing, "log": _log, "sqrt": _sqrt,
    "abs": _abs, "sign": _sign,
}


def power_int(v: Iv, n: int) -> Iv:
    """``v ** n`` for an integer ``n``: even powers of the magnitude interval (so that they
    stay nonnegative), odd powers as products; a negative power is the reciprocal."""
    if n == 0:
        return Iv(1.0, 1.0)
    if n < 0:
        return reciprocal(power_int(v, -n))
    if n % 2 == 0:
        lo = np.where(v.lo > 0, v.lo, np.where(v.hi < 0, -v.hi, 0.0))
        hi = np.maximum(-v.lo, v.hi)
        out_lo, out_hi = lo, hi
        for _ in range(n - 1):
            out_lo, out_hi = np.maximum(down(out_lo * lo), 0.0), up(out_hi * hi)
        return Iv.clean(out_lo, out_hi)
    out = v
    for _ in range(n - 1):
        out = out * v
    return out


def reciprocal(v: Iv) -> Iv:
    with np.errstate(divide="ignore", invalid="ignore"):
        lo, hi = down(1.0 / v.hi), up(1.0 / v.lo)
    safe = (v.lo > 0) | (v.hi < 0)
    return Iv(np.where(safe, lo, -_INF), np.where(safe, hi, _INF))


class ArrayArithmetic:
    """The :class:`cladp_verify.arithmetic.Arithmetic` of :class:`Iv` arrays."""

    def constant(self, expr: sp.Expr) -> Iv:
        if expr in functions.CONSTANT_BY_SYMPY:
            from flint import arb
            return Iv(*_ball_bounds(functions.CONSTANT_BY_SYMPY[expr].ball(arb)))
        if expr.is_Rational:
            return constant(Fraction(int(expr.p), int(expr.q)))
        return constant(Fraction(float(expr)))          # a Float of 53 bits: its double, exactly

    def add(self, terms: Sequence[Closure]) -> Closure:
        def add(env: Env) -> Iv:
            parts = [f(env) for f in terms]
            if len(parts) == 2:
                return parts[0] + parts[1]
            # the sum of many terms with one rounding step per term, as a left sum would
            lo, hi = parts[0].lo, parts[0].hi
            for p in parts[1:]:
                lo, hi = down(lo + p.lo), up(hi + p.hi)
            return Iv.clean(lo, hi)
        return add

    def mul(self, factors: Sequence[Closure]) -> Closure:
        def mul(env: Env) -> Iv:
            out = None
            for f in factors:
                v = f(env)
                if out is None:
                    out = v
                elif np.ndim(v.lo) == 0 and v.lo == v.hi:
                    out = out.scale(float(v.lo))
                elif np.ndim(out.lo) == 0 and out.lo == out.hi:
                    out = v.scale(float(out.lo))
                else:
                    out = out * v
            assert out is not None                     # a product has factors
            return out
        return mul

    def power(self, base: Closure, exponent: sp.Expr, exponent_value: Closure) -> Closure:
        if exponent.is_Integer:
            n = int(exponent)
            return lambda env: power_int(base(env), n)
        sqrt, log, exp = functions.SQRT, functions.BY_NAME["log"], functions.BY_NAME["exp"]
        if exponent == sp.Rational(1, 2):
            return lambda env: _sqrt(sqrt, base(env))
        return lambda env: _increasing(exp, exponent_value(env) * _log(log, base(env)))

    def function(self, fn: Function, arg: Closure) -> Closure:
        f = _FUNCTIONS[fn.name]
        return lambda env: f(fn, arg(env))


ARITHMETIC = ArrayArithmetic()


class BoxProgram:
    """Expressions of the same symbols enclosed on many boxes at once: ``prog(lo, hi)``
    with ``lo``, ``hi`` arrays ``(boxes, symbols)`` returns one :class:`Iv` of shape
    ``(boxes,)`` per expression. Every Float of the trees is taken as the exact rational of
    its double (:func:`cladp_verify.arithmetic.exact`); common subexpressions are shared."""

    def __init__(self, exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol]):
        tree = Tree([exact(e) for e in exprs], list(symbols), "_bx", engine="symengine")
        self.n_in, self.n_env, self.n_out = tree.n_in, tree.n_env, tree.n_out
        self._steps = tree.compile(ARITHMETIC)

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> list[Iv]:
        count = lo.shape[0]
        env: list[Any] = [Iv(lo[:, i], hi[:, i]) for i in range(self.n_in)] + [None] * (self.n_env - self.n_in)
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):   # inf and nan are enclosures here
            self._steps.fill(env)
            out = [f(env) for f in self._steps.outs]
        return [Iv(np.broadcast_to(v.lo, (count,)), np.broadcast_to(v.hi, (count,))) for v in out]

    def at(self, x: np.ndarray) -> list[Iv]:
        """Enclosures at points (degenerate boxes)."""
        return self(x, x)
