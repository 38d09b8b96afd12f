"""The proofs' array interval arithmetic (``cladp_verify.intervals``) against independent
oracles: SymPy's 40-digit values at points of each interval, exact rationals for the
rounding of sums and products, and extrema and domains worked out by hand."""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from cladp_verify import functions, intervals
from cladp_verify.intervals import BoxProgram, Iv

X = sp.Symbol("x", real=True)
DOMAIN = {"asin": (-0.95, 0.95), "acos": (-0.95, 0.95), "log": (0.05, 4.0), "sqrt": (0.0, 4.0), "tan": (-1.4, 1.4)}


def _contains(iv: Iv, value: sp.Expr) -> bool:
    """Whether the exact (40-digit) ``value`` lies in ``[lo, hi]``, compared as rationals."""
    q = sp.Rational(sp.N(value, 40))
    return Fraction(float(iv.lo)) <= Fraction(int(q.p), int(q.q)) <= Fraction(float(iv.hi))


@pytest.mark.parametrize("fn", functions.TABLE, ids=[f.name for f in functions.TABLE])
def test_each_function_encloses_its_range_on_many_intervals(fn):
    """200 random intervals in the function's domain (some a few ulps wide, some points):
    each enclosure holds the 40-digit value at 9 points of its interval, ends included."""
    a, b = DOMAIN.get(fn.name, (-4.0, 4.0))
    rng = np.random.default_rng(11)
    lo = rng.uniform(a, b, 200)
    width = np.where(rng.random(200) < 0.3, 0.0, rng.uniform(0, b - a, 200) * rng.choice([1e-14, 1e-3, 1.0], 200))
    hi = np.minimum(lo + width, b)
    prog = BoxProgram([fn.sympy(X)], [X])
    out = prog(lo[:, None], hi[:, None])[0]
    for i in range(200):
        for t in np.linspace(0.0, 1.0, 9):
            x = min(max(float(lo[i] + t * (hi[i] - lo[i])), float(lo[i])), float(hi[i]))
            assert _contains(out[i], fn.sympy(sp.Float(x, 40))), (fn.name, lo[i], hi[i], x)


def test_extrema_and_domains_as_worked_out_by_hand():
    """sin on [1, 2] reaches 1 at pi/2; cos on [3, 3.5] reaches -1 at pi; cosh on [-1, 2]
    has its minimum 1 at 0; tan on [1.5, 1.7] meets its pole, 1/x on [-1, 1] and log on
    [0, 1] are unbounded, asin on [0.5, 1.5] leaves its domain: not finite; sqrt on
    [-1, 4] is taken on [0, 4]; |x| on [-3, 2] is [0, 3] and sign on [-1, 2] is [-1, 1]."""
    def on(expr, a, b):
        return BoxProgram([expr], [X])(np.array([[a]]), np.array([[b]]))[0][0]
    assert on(sp.sin(X), 1.0, 2.0).hi == 1.0 and on(sp.sin(X), 1.0, 2.0).lo < math.sin(1.0)
    assert on(sp.cos(X), 3.0, 3.5).lo == -1.0
    assert on(sp.cos(X), -1e7, 1e7).lo == -1.0 and on(sp.cos(X), -1e7, 1e7).hi == 1.0
    assert on(sp.cosh(X), -1.0, 2.0).lo == 1.0 and on(sp.cosh(X), -1.0, 2.0).hi >= math.cosh(2.0)
    for expr, a, b in ((sp.tan(X), 1.5, 1.7), (1 / X, -1.0, 1.0), (sp.asin(X), 0.5, 1.5)):
        v = on(expr, a, b)
        assert v.lo == -math.inf and v.hi == math.inf, expr
    assert on(sp.log(X), 0.0, 1.0).lo == -math.inf and on(sp.log(X), 0.0, 1.0).hi >= 0.0
    s = on(sp.sqrt(X), -1.0, 4.0)
    assert s.lo == 0.0 and 2.0 <= s.hi < 2.0 + 1e-15
    assert (on(sp.Abs(X), -3.0, 2.0).lo, on(sp.Abs(X), -3.0, 2.0).hi) == (0.0, 3.0)
    assert (on(sp.sign(X), -1.0, 2.0).lo, on(sp.sign(X), -1.0, 2.0).hi) == (-1.0, 1.0)


def test_outward_rounding_encloses_the_exact_sums_and_products():
    """For random doubles a, b (normal, tiny and subnormal), the exact rational a + b and
    a b lie in the enclosure of the point intervals' sum and product; a rational that is
    no double (1/10) is enclosed by the doubles on either side of it."""
    rng = np.random.default_rng(5)
    a = rng.normal(size=2000) * 10.0 ** rng.integers(-320, 300, 2000)
    b = rng.normal(size=2000) * 10.0 ** rng.integers(-320, 300, 2000)
    A, B = intervals.point(a), intervals.point(b)
    with np.errstate(over="ignore", invalid="ignore"):             # overflows are infinite endpoints
        s, p = A + B, A * B
    for i in range(2000):
        fa, fb = Fraction(float(a[i])), Fraction(float(b[i]))
        if math.isfinite(s.hi[i]) and math.isfinite(s.lo[i]):
            assert Fraction(float(s.lo[i])) <= fa + fb <= Fraction(float(s.hi[i]))
        if math.isfinite(p.hi[i]) and math.isfinite(p.lo[i]):
            assert Fraction(float(p.lo[i])) <= fa * fb <= Fraction(float(p.hi[i]))
    tenth = intervals.constant(Fraction(1, 10))
    assert Fraction(tenth.lo) < Fraction(1, 10) < Fraction(tenth.hi)
    assert math.nextafter(tenth.lo, math.inf) == tenth.hi
    half = intervals.constant(Fraction(1, 2))
    assert half.lo == half.hi == 0.5


def test_even_powers_stay_nonnegative_and_undefined_results_are_unbounded():
    """x^2 on [-2, 1] is [0, 4] (not the product's [-2, 4]); inf - inf is the whole line."""
    sq = intervals.power_int(Iv(np.array([-2.0]), np.array([1.0])), 2)
    assert sq.lo[0] == 0.0 and 4.0 <= sq.hi[0] < 4.0 + 1e-14
    inf = Iv(np.array([math.inf]), np.array([math.inf]))
    with np.errstate(invalid="ignore"):
        d = inf + (-inf)
    assert d.lo[0] == -math.inf and d.hi[0] == math.inf


def test_a_program_on_many_boxes_holds_its_values_at_sampled_points():
    """A two-state expression with every kind of node, on 500 random boxes: the enclosure
    holds its float value at 20 points of each box (to the floats' own rounding)."""
    x1, x2 = sp.symbols("x1 x2", real=True)
    expr = sp.tanh(x1) * x2 ** 3 - sp.Rational(3, 10) * sp.cos(2 * x1 + x2) / (2 + x1 ** 2) + sp.exp(-x2 ** 2)
    prog = BoxProgram([expr], [x1, x2])
    f = sp.lambdify([x1, x2], expr, "numpy")
    rng = np.random.default_rng(2)
    c, w = rng.uniform(-2, 2, (500, 2)), rng.uniform(0, 0.5, (500, 2))
    out = prog(c - w, c + w)[0]
    for _ in range(20):
        P = c + w * rng.uniform(-1, 1, (500, 2))
        v = f(P[:, 0], P[:, 1])
        slack = 1e-13 * (1 + np.abs(v))
        assert np.all(out.lo <= v + slack) and np.all(v - slack <= out.hi)


def test_jacobian_equals_sympys_derivatives():
    """arithmetic.jacobian (SymEngine where it applies) against SymPy's own derivatives, at
    rational points to 40 digits: every function of the expression table SymEngine takes,
    exact rational constants, a symbol with assumptions; abs and floats fall back to SymPy
    and come out the same too. The result holds the caller's symbols, not look-alikes."""
    from cladp_verify.arithmetic import jacobian
    x, y = sp.symbols("x1 x2", real=True)
    c = sp.Rational(3602879701896397, 36028797018963968)
    exprs = [c * x ** 2 * sp.cos(2 * x) * y - sp.exp(x * y) / 3 + sp.atan(x) * sp.sqrt(x ** 2 + 1),
             (x - y) ** 3 / (1 + x ** 2) + sp.sin(x) * sp.tan(y / 4) + sp.asin(x / 3) * sp.acos(y / 5),
             sp.tanh(x * y) ** 2 + sp.log(2 + sp.sin(y)) + sp.sinh(x) / sp.cosh(y), sp.Abs(x) * y, 0.1 * x * y]
    J = jacobian(exprs, [x, y])
    for row, e in zip(J, exprs):
        for d, s in zip(row, (x, y)):
            assert d.free_symbols <= {x, y}
            for point in ({x: sp.Rational(1, 3), y: sp.Rational(-7, 5)}, {x: sp.Rational(2, 7), y: sp.Rational(1, 2)}):
                want = sp.diff(e, s).subs(point).evalf(40)
                assert abs(d.subs(point).evalf(40) - want) <= 1e-35 * (1 + abs(want)), (e, s)


def test_programs_share_subexpressions_through_symengine_and_enclose_the_exact_values():
    """BoxPrograms find their common subexpressions with SymEngine: with states named as
    SymEngine names its subexpressions (x0, x1, x2), the program's enclosure at points
    holds the exact rational value of each expression (computed here with SymPy from the
    trees as given), and the trees are shared (fewer slots than SymPy's would need without
    sharing). A tree SymEngine cannot take back whole is compiled through SymPy's cse."""
    from cladp_verify.arithmetic import Tree, _symengine_cse
    x0, x1, x2 = sp.symbols("x0 x1 x2", real=True)
    s = (x0 + 2 * x1 - x2) ** 2
    exprs = [s * sp.sin(x0 + 2 * x1 - x2) + x2, sp.Rational(1, 3) * s + sp.exp(x0 * x1), sp.tanh(x0 * x1) - s ** 2]
    found = _symengine_cse(exprs, [x0, x1, x2])
    assert found is not None and len(found[1]) >= 2                 # the sum and x0*x1 at least, shared
    prog = BoxProgram(exprs, [x0, x1, x2])
    P = np.array([[0.5, -0.25, 1.0], [-1.5, 0.75, 0.125], [2.0, 1.0, -3.0]])
    out = prog(P, P)
    for k, e in enumerate(exprs):
        for i, p in enumerate(P.tolist()):
            exact = e.subs({x0: sp.Rational(p[0]), x1: sp.Rational(p[1]), x2: sp.Rational(p[2])}).evalf(40)
            assert out[k].lo[i] <= exact <= out[k].hi[i]
            assert out[k].hi[i] - out[k].lo[i] <= 1e-12 * (1 + abs(float(exact)))
    other = sp.Function("mystery")(x0) + x1                          # not a function of the table
    assert _symengine_cse([other], [x0, x1]) is None
    y = sp.Symbol("y")                                               # a symbol that is not an input
    assert _symengine_cse([x0 + y], [x0]) is None
    assert Tree([x0 * x1 + sp.sin(x0 * x1)], [x0, x1], "_t", engine="symengine").n_env == 3
