"""The table of expression functions and the compiler of SymPy trees (issue: one table of
expression functions, one tree compiler parameterized by its arithmetic): each row's float,
array, ball and C forms against SymPy's high-precision evaluation, the parser accepting
exactly the table and refusing SymPy's other names, and the compiler running an arithmetic
defined outside the package."""
from __future__ import annotations

import re
from fractions import Fraction

import flint
import numpy as np
import pytest
import sympy as sp
from flint import arb
from shipped import ROOT

from cladp_verify import arithmetic, functions, kernel
from cladp_verify.bounds import ChiConstants
from cladp_verify.errors import InputError
from cladp_verify.expressions import Program, parse
from cladp_verify.intervals import BoxProgram
from cladp_verify.model import ControlAffineModel

X1, X2 = sp.Symbol("x1", real=True), sp.Symbol("x2", real=True)
NAMES = {"x1": X1, "x2": X2}
# where each function is sampled: inside its real domain
DOMAIN = {"asin": (-0.95, 0.95), "acos": (-0.95, 0.95), "log": (0.05, 4.0), "sqrt": (0.0, 4.0), "tan": (-1.4, 1.4)}
OUTSIDE = {"asin": (1.5, 2.0), "acos": (-3.0, -1.5), "log": (-2.0, -1.0)}


def _reference(fn: functions.Function, v: float) -> sp.Float:
    """The function at the double ``v``, by SymPy's arbitrary precision (40 digits)."""
    return sp.N(fn.sympy(sp.Float(v, 40)), 40)


@pytest.mark.parametrize("fn", functions.TABLE, ids=[f.name for f in functions.TABLE])
def test_each_functions_float_and_array_forms_are_the_function(fn):
    lo, hi = DOMAIN.get(fn.name, (-2.0, 2.0))
    xs = np.linspace(lo, hi, 41)
    ref = np.array([float(_reference(fn, v)) for v in xs])
    np.testing.assert_allclose([fn.scalar(v) for v in xs], ref, rtol=4e-16, atol=1e-300)
    np.testing.assert_allclose(fn.vector(xs), ref, rtol=4e-16, atol=1e-300)


def _reference_ball(fn: functions.Function, v: float):
    """:func:`_reference` as a ball: the exact double where the value is one (sign, sqrt(0),
    cosh(0)), else the 40 digits with a radius of 1e-38, read at 160 bits."""
    r = _reference(fn, v)
    if r.is_Rational or r == sp.Float(float(r), 40):
        return arb(float(r))
    old, flint.ctx.prec = flint.ctx.prec, 160
    try:
        return arb(str(r), 1e-38)
    finally:
        flint.ctx.prec = old


@pytest.mark.parametrize("fn", functions.TABLE, ids=[f.name for f in functions.TABLE])
def test_each_functions_ball_encloses_its_range(fn):
    """On a wide and a narrow ball, the enclosure holds the function at points of the ball
    (:func:`_reference_ball`)."""
    lo, hi = DOMAIN.get(fn.name, (-2.0, 2.0))
    for a, b in ((lo, hi), (0.3 * lo + 0.7 * hi, 0.3 * lo + 0.7 * hi + 1e-9)):
        box = arb(a).union(arb(b))
        out = fn.ball(box)
        assert out.is_finite(), (fn.name, a, b)
        for v in np.linspace(a, b, 17):
            assert out.contains(_reference_ball(fn, float(v))), (fn.name, v, out)
    if fn.name in OUTSIDE:                                    # a ball outside the domain is not finite
        assert not fn.ball(arb(OUTSIDE[fn.name][0]).union(arb(OUTSIDE[fn.name][1]))).is_finite()


def test_each_functions_c_form_computes_what_numpy_computes():
    """A model whose terms use every function of the table and both constants, compiled
    through the kernel's printer: ``cv_terms`` equals the NumPy program at random states."""
    calls = {"asin": "asin(x1/4)", "acos": "acos(x2/4)", "log": "log(2 + x1^2)", "sqrt": "sqrt(3 + x2^2)",
             "tan": "tan(x1/3)"}
    texts = [calls.get(f.name, f"{f.name}(x1 - x2/2)") for f in functions.TABLE] + ["pi*x1 + e", "(2 + x2^2)^(1/3)"]
    exprs = [parse(t, NAMES) for t in texts]
    assert len(exprs) == 16
    model = ControlAffineModel([X1, X2], sp.Matrix([0, 0]), sp.Matrix(2, 8, exprs), sp.Matrix([1, exprs[-1]]),
                               sp.Matrix([X1 ** 2, X1 * X2]))
    source = kernel.terms_source(model)
    for fn in functions.TABLE:
        assert fn.name == "sqrt" or fn.c.split("(")[0] in source, fn.name
    lib = kernel.load(model)
    rng = np.random.default_rng(4)
    for _ in range(20):
        x = rng.uniform(-1.5, 1.5, 2)
        flat = np.concatenate([a.ravel() for a in model.terms(x)])
        out = np.empty_like(flat)
        lib.cv_terms_at(x.ctypes.data, out.ctypes.data)
        np.testing.assert_allclose(out, flat, rtol=1e-14, atol=1e-15)


def test_a_cube_root_below_zero_fails_in_c_as_in_numpy():
    """``x^(1/3)`` is not real at ``x < 0`` in the NumPy path; the C is ``pow`` (SymPy's C99
    printer writes the real ``cbrt``, so the kernel ran on where NumPy stopped)."""
    model = ControlAffineModel([X1, X2], sp.Matrix([0, 0]), sp.Matrix([[parse("x1^(1/3)", NAMES)], [X2]]),
                               sp.Matrix([1, 1]), sp.Matrix([X1 ** 2, X2 ** 2]))
    assert "cbrt" not in kernel.terms_source(model)
    x = np.array([-8.0, 1.0])
    out = np.empty(2 + 2 + 2 + 4)
    kernel.load(model).cv_terms_at(x.ctypes.data, out.ctypes.data)
    with np.errstate(invalid="ignore"):
        numpy = model.terms_at(x[None])
    assert np.isnan(out[2]) and np.isnan(numpy.Y[0, 0, 0])
    assert model.terms_at(np.array([[8.0, 1.0]])).Y[0, 0, 0] == pytest.approx(2.0, rel=1e-15)


def test_the_parser_accepts_exactly_the_table():
    for fn in functions.TABLE:
        assert parse(f"{fn.name}(x1 + 2)", NAMES) == fn.sympy(X1 + 2)
    assert parse("pi + e", NAMES) == sp.pi + sp.E
    guide = (ROOT / "docs" / "user-guide.md").read_text()
    listed = re.search(r"and the functions `([^`]*)`", guide).group(1).split()
    assert listed == [f.name for f in functions.TABLE]


@pytest.mark.parametrize("text", [
    "zoo", "zoo*x1", "oo + x1", "nan", "I*x1", "E", "S(1)", "Subs(x1, x1, 1)", "Symbol('a')", "sympify('x1')",
    "__import__('os')", "__import__", "Integral(x1)", "Derivative(x1, x1)", "Function('f')(x1)", "Lambda(x1, x1)",
    "gamma(x1)", "floor(x1)", "exp2(x1)", "Abs(x1)", "x1.subs(x1, 2)", "sin.__class__", "sin", "sin(x1, x2)",
    "sin(x=x1)", "exp(x1)(x2)", "eval('1')", "exec('1')",
])
@pytest.mark.parametrize("exact", [False, True])
def test_sympys_other_names_and_forms_are_refused(text, exact):
    with pytest.raises(InputError) as e:
        parse(text, NAMES, "f.toml", "system.basis.0", exact=exact)
    assert "f.toml [system.basis.0]" in str(e.value)


class FractionArithmetic:
    """Exact rationals for constants, sums, products and integer powers (an arithmetic the
    package does not define)."""

    def constant(self, expr):
        if expr.is_Rational:
            return Fraction(int(expr.p), int(expr.q))
        return Fraction(float(expr))                    # a float: its exact binary value

    def add(self, terms):
        return arithmetic.left_sum(terms)

    def mul(self, factors):
        return arithmetic.left_product(factors)

    def power(self, base, exponent, exponent_value):
        n = int(exponent)
        return lambda env: base(env) ** n

    def function(self, fn, arg):
        raise NotImplementedError(fn.name)


def test_the_compiler_runs_an_arithmetic_defined_outside_the_package():
    """Rational polynomials with shared subexpressions, evaluated in exact rationals, equal
    SymPy's exact substitution; the same trees in floats are the float program's numbers."""
    exprs = [parse(t, NAMES) for t in ("(x1 + 2*x2)^3/7 - x1*x2^2 + 1/3", "(x1 + 2*x2)^2 * x2 - 5", "x1^-2 + x2")]
    tree = arithmetic.Tree(exprs, [X1, X2], "_t")
    assert tree.subs                                       # x1 + 2*x2 is shared
    steps = tree.compile(FractionArithmetic())
    for x in ((Fraction(1, 3), Fraction(-2, 7)), (Fraction(5, 2), Fraction(1, 9))):
        env = steps.fill(list(x) + [None] * (tree.n_env - tree.n_in))
        exact = [e.subs({X1: sp.Rational(x[0].numerator, x[0].denominator),
                         X2: sp.Rational(x[1].numerator, x[1].denominator)}) for e in exprs]
        assert [f(env) for f in steps.outs] == [Fraction(int(v.p), int(v.q)) for v in exact]
        floats = tree.compile(arithmetic.SCALAR)
        env = floats.fill([float(v) for v in x] + [0.0] * (tree.n_env - tree.n_in))
        assert np.array([f(env) for f in floats.outs]).tobytes() == \
            Program(exprs, [X1, X2]).scalar([float(v) for v in x]).tobytes()


def test_a_node_outside_the_table_is_refused_by_every_arithmetic():
    for make in (lambda: Program([sp.gamma(X1)], [X1]), lambda: BoxProgram([sp.floor(X1)], [X1])):
        with pytest.raises(InputError, match="not a function of the expression table"):
            make()


# ---- exact constants for the proofs (issue 25, point 3) ----------------------------------------

def _ball_at(exprs, x):
    """The enclosures (``intervals.Iv``, one box) of ``exprs`` at the point ``x``."""
    point = np.array([x], dtype=float)
    return [v[0] for v in BoxProgram(exprs, [X1, X2])(point, point)]


def _holds(iv, q: Fraction) -> bool:
    return np.isfinite(iv.lo) and np.isfinite(iv.hi) and Fraction(float(iv.lo)) <= q <= Fraction(float(iv.hi))


def test_literals_written_as_decimals_are_exact_in_an_exact_parse():
    """``0.1*(3*x1) - 0.3*x1`` is ``2^-54 x1`` once SymPy folds the doubles (and the run
    computes exactly that), and 0 as written; its exact parse is 0, and so is its ball."""
    text = "0.1*(3*x1) - 0.3*x1"
    folded = parse(text, NAMES)
    assert folded == sp.Float(2.0 ** -54) * X1 and 0.1 * 3 - 0.3 == 2.0 ** -54
    assert Program([folded], [X1, X2]).scalar([1.0, 0.0])[0] == 2.0 ** -54          # the run's number, as before
    assert parse(text, NAMES, exact=True) == 0
    assert parse("1_000.5*x1 + 2.5e-3 + (0.1*x1)^2", NAMES, exact=True) == \
        sp.Rational(2001, 2) * X1 + sp.Rational(1, 400) + X1 ** 2 / 100
    assert parse(0.1, NAMES, exact=True) == sp.Rational(1, 10)                     # a TOML float: its shortest decimal
    zero = _ball_at([parse(text, NAMES, exact=True)], [1.5, 0.0])[0]
    assert zero.lo <= 0 <= zero.hi and zero.hi - zero.lo < 1e-300
    assert not _holds(_ball_at([folded], [1.5, 0.0])[0], Fraction(0))


def test_proofs_combine_theta_with_the_model_in_exact_arithmetic():
    """``f = Y theta`` with ``Y = [[0.1 x1, x1], [x2, 0]]`` and ``theta = (3, -0.3)``: in the
    doubles' exact values the first entry is ``2^-55 x1`` (Fractions, the oracle), where
    SymPy's Float folding gives ``2^-54 x1``. The chi constants' enclosures are built from
    the exact column and hold the exact value (the folded one is a point ball that does
    not); their values at points stay the float trees."""
    Y = sp.Matrix([[parse("0.1*x1", NAMES), X1], [X2, 0]])
    model = ControlAffineModel([X1, X2], sp.zeros(2, 1), Y, sp.Matrix([0, 1]), sp.Matrix([X1 ** 2, X2 ** 2]))
    cc = ChiConstants(model, np.eye(1), np.array([3.0, -0.3]))
    exact = Fraction(0.1) * 3 - Fraction(0.3)
    assert exact == Fraction(1, 2 ** 55)
    assert cc.f_exact[0] == sp.Rational(1, 2 ** 55) * X1 and cc.f_exact[1] == 3 * X2
    assert cc.f[0] == sp.Float(2.0 ** -54) * X1                                   # the points' trees, as before
    assert _holds(_ball_at([cc.f_exact[0]], [1.0, 0.0])[0], exact)
    assert not _holds(_ball_at([cc.f[0]], [1.0, 0.0])[0], exact)
    # every Float reaching an interval program is taken as its double's exact rational:
    # x1^2.0 is the square, enclosed below zero too (exp(2.0 log x1) is not finite there)
    square = _ball_at([parse("x1^2.0", NAMES)], [-1.5, 0.0])[0]
    assert _holds(square, Fraction(9, 4))
