"""One compiler of SymPy trees, parameterized by the arithmetic the numbers are computed in.

:class:`Tree` splits a list of expressions into common subexpressions (``sp.cse``, or
SymEngine's for the interval programs: :func:`_symengine_cse`), each a slot of an
environment list after the inputs; :meth:`Tree.compile` turns every node into a
closure over that environment, asking an :class:`Arithmetic` how to compute constants,
sums, products, powers and the functions of :data:`cladp_verify.functions.TABLE`. Two
arithmetics are in use:

- :class:`FloatArithmetic`, floats (``math``) or NumPy arrays: what a run computes
  (:class:`cladp_verify.expressions.Program`); its evaluation order is fixed (runs are
  bit-identical from one version to the next, and the compiled kernel is compared with it);
- :class:`cladp_verify.intervals.ArrayArithmetic` (in its own module), intervals on arrays
  of boxes rounded outward: every result encloses the true range, for the proofs of
  :mod:`cladp_verify.bounds`.

Another arithmetic (exact rationals, say: ``tests/test_expressions.py`` runs one over
Fractions) is a class with the five methods of :class:`Arithmetic`; nothing else changes.
:func:`exact` makes the trees a proof is built from hold exact constants (SymPy folds
Floats with rounding whenever trees are combined; rationals it folds exactly).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import sympy as sp

from . import functions
from .errors import InputError
from .functions import Function

Env = list[Any]
Closure = Callable[[Env], Any]


class Arithmetic(Protocol):
    """How the nodes of a tree are computed, given the closures of their arguments."""

    def constant(self, expr: sp.Expr) -> Any:
        """The value of a SymPy number or named constant (``pi``, ``E``)."""

    def add(self, terms: Sequence[Closure]) -> Closure:
        """The sum of two or more terms."""

    def mul(self, factors: Sequence[Closure]) -> Closure:
        """The product of two or more factors."""

    def power(self, base: Closure, exponent: sp.Expr, exponent_value: Closure) -> Closure:
        """``base ** exponent`` (``exponent_value`` computes the exponent, a constant or not)."""

    def function(self, fn: Function, arg: Closure) -> Closure:
        """A function of the table at its argument."""


def left_sum(terms: Sequence[Closure]) -> Closure:
    """``((t0 + t1) + t2) + ...``."""
    if len(terms) == 2:
        a, b = terms
        return lambda env: a(env) + b(env)

    def add(env: Env) -> Any:
        v = terms[0](env)
        for f in terms[1:]:
            v = v + f(env)
        return v
    return add


def left_product(factors: Sequence[Closure]) -> Closure:
    """``((f0 * f1) * f2) * ...``."""
    if len(factors) == 2:
        a, b = factors
        return lambda env: a(env) * b(env)

    def mul(env: Env) -> Any:
        v = factors[0](env)
        for f in factors[1:]:
            v = v * f(env)
        return v
    return mul


def compile_tree(expr: sp.Expr, slot: dict[sp.Symbol, int], arithmetic: Arithmetic) -> Closure:
    """The closure computing ``expr`` from the environment (``slot`` maps each symbol to
    its index there), node by node in ``arithmetic``."""
    if expr.is_Symbol:
        i = slot[expr]
        return lambda env: env[i]
    if expr.is_Number or expr in functions.CONSTANT_BY_SYMPY:
        c = arithmetic.constant(expr)
        return lambda env: c
    args = [compile_tree(a, slot, arithmetic) for a in expr.args]
    if expr.is_Add:
        return arithmetic.add(args)
    if expr.is_Mul:
        return arithmetic.mul(args)
    if expr.is_Pow:
        return arithmetic.power(args[0], expr.args[1], args[1])
    fn = functions.BY_SYMPY.get(expr.func)
    if fn is None or len(args) != 1:
        raise InputError(f"cannot evaluate {expr.func} (not a function of the expression table)")
    return arithmetic.function(fn, args[0])


@dataclass(frozen=True)
class Steps:
    """A compiled :class:`Tree`: ``pre`` writes each common subexpression into its slot,
    in order; ``outs`` compute the outputs from the filled environment."""

    pre: list[tuple[int, Closure]]
    outs: list[Closure]

    def fill(self, env: Env) -> Env:
        """Compute the common subexpressions into ``env`` (the inputs first, then one slot each)."""
        for i, f in self.pre:
            env[i] = f(env)
        return env


class Tree:
    """Expressions of the same symbols with their common subexpressions shared.

    ``prefix`` names the subexpressions' symbols; it is part of the result, since SymPy
    orders the terms of a sum by the names in it (each program keeps its own, so that its
    evaluation order stays as it was).
    """

    def __init__(self, exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol], prefix: str,
                 engine: str = "sympy"):
        found = _symengine_cse(exprs, symbols) if engine == "symengine" else None
        if found is not None:
            inputs, self.subs, self.reduced = found
        else:
            inputs = list(symbols)
            self.subs, self.reduced = sp.cse(list(exprs), symbols=sp.numbered_symbols(prefix))
        self.slot = {s: i for i, s in enumerate(inputs)}
        for s, _ in self.subs:
            self.slot[s] = len(self.slot)
        self.n_in, self.n_out, self.n_env = len(symbols), len(self.reduced), len(self.slot)

    def compile(self, arithmetic: Arithmetic) -> Steps:
        return Steps([(self.slot[s], compile_tree(e, self.slot, arithmetic)) for s, e in self.subs],
                     [compile_tree(e, self.slot, arithmetic) for e in self.reduced])


def _symengine_cse(exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol]) -> tuple[list, list, list] | None:
    """``(inputs, subs, reduced)``: the common subexpressions of ``exprs`` found by
    SymEngine (its C++ ``cse``, about 2x SymPy's on the proofs' trees), back as SymPy
    trees, with the inputs renamed ``_in0, _in1, ...`` (SymEngine's symbols carry no
    assumptions, and its subexpressions are named ``x0, x1, ...``, which a model's own
    states may be called); None when a tree does not survive the round trip (a function
    SymEngine does not know), and the caller takes SymPy's. The trees are the same
    functions, regrouped (SymEngine distributes a number over a sum): for the interval
    programs, whose every result encloses the true range whatever the order, not for the
    run's, whose order is fixed."""
    given = [sp.sympify(e) for e in exprs]
    if any(not e.free_symbols <= set(symbols) for e in given):
        return None                               # a tree of other symbols: its names could meet ours
    try:
        import symengine as se
        plain = [sp.Symbol(f"_in{i}") for i in range(len(symbols))]
        rename = dict(zip(symbols, plain))
        subs, reduced = se.cse([se.sympify(e.xreplace(rename)) for e in given])
        back = [(sp.sympify(a), sp.sympify(b)) for a, b in subs], [sp.sympify(r) for r in reduced]
    except Exception:  # noqa: BLE001 - any failure of the round trip: SymPy's cse instead
        return None
    known = set(plain) | {a for a, _ in back[0]}
    trees = [b for _, b in back[0]] + back[1]
    if any(not t.free_symbols <= known or _foreign(t) for t in trees):
        return None
    return plain, *back


def _foreign(tree: sp.Basic) -> bool:
    """Whether ``tree`` holds a function outside :data:`cladp_verify.functions.TABLE`."""
    return any(f.func not in functions.BY_SYMPY for f in tree.atoms(sp.Function))


# ---- floats and arrays: the run ---------------------------------------------------------------

class FloatArithmetic:
    """Floats (``vector=False``: ``math``, which raises outside a function's domain) or
    NumPy arrays (``vector=True``: nan outside). Sums of more than two terms are Python's
    ``sum``, squares ``v * v``, ``v ** -1`` is ``1.0 / v``, ``v ** (1/2)`` the square root,
    any other power ``**`` with a float exponent: the order the run's numbers come from."""

    def __init__(self, vector: bool):
        self.vector = vector
        self._sqrt = functions.SQRT.vector if vector else functions.SQRT.scalar

    def constant(self, expr: sp.Expr) -> float:
        return float(expr)

    def add(self, terms: Sequence[Closure]) -> Closure:
        if len(terms) == 2:
            return left_sum(terms)
        return lambda env: sum(f(env) for f in terms)

    def mul(self, factors: Sequence[Closure]) -> Closure:
        return left_product(factors)

    def power(self, base: Closure, exponent: sp.Expr, exponent_value: Closure) -> Closure:
        if exponent == 2:
            return lambda env: (lambda v: v * v)(base(env))
        if exponent == -1:
            return lambda env: 1.0 / base(env)
        if exponent == sp.Rational(1, 2):
            sqrt = self._sqrt
            return lambda env: sqrt(base(env))
        return lambda env: base(env) ** exponent_value(env)

    def function(self, fn: Function, arg: Closure) -> Closure:
        f = fn.vector if self.vector else fn.scalar
        return lambda env: f(arg(env))


SCALAR = FloatArithmetic(vector=False)
VECTOR = FloatArithmetic(vector=True)


# ---- exact constants: what the proofs are built from ---------------------------------------------

def rational(value: Any) -> sp.Rational:
    """The exact value of a double (or of a SymPy Float, at its precision) as a rational."""
    return sp.Rational(value) if isinstance(value, sp.Float) else sp.Rational(*float(value).as_integer_ratio())


def exact(expr: Any) -> Any:
    """``expr`` (an expression or a matrix) with every Float replaced by its exact rational
    (:func:`rational`). SymPy folds Floats with ordinary rounding whenever trees are combined
    (``0.1*(3*x)`` becomes ``0.30000000000000004*x``); rationals fold exactly, so a tree
    built from exact pieces holds the constants the doubles stand for, and the ball
    arithmetic encloses them. The run's trees are never made exact: its numbers are the
    doubles folded as they always were."""
    if not isinstance(expr, (sp.Basic, sp.MatrixBase)):
        return expr
    floats = expr.atoms(sp.Float)
    return expr.xreplace({f: rational(f) for f in floats}) if floats else expr


def positive_definite_exactly(M) -> bool:
    """Whether the symmetric matrix ``M`` of exact rationals (``fractions.Fraction``) is
    positive definite: every pivot of its LDL' factorization, computed exactly, is > 0."""
    M = [list(row) for row in M]
    n = len(M)
    for k in range(n):
        if M[k][k] <= 0:
            return False
        for i in range(k + 1, n):
            f = M[i][k] / M[k][k]
            for j in range(k + 1, n):
                M[i][j] -= f * M[k][j]
    return True


# ---- exact derivatives: the proofs' gradients and Hessians -----------------------------------------

# functions SymPy and SymEngine both differentiate by the same textbook rule, with no case
# split (abs, sign and piecewise expressions stay with SymPy)
_SYMENGINE_SAFE = frozenset({sp.sin, sp.cos, sp.tan, sp.exp, sp.log, sp.sinh, sp.cosh, sp.tanh, sp.asin, sp.acos,
                             sp.atan})


def _symengine_can(exprs: Sequence[sp.Expr]) -> bool:
    for e in exprs:
        if e.atoms(sp.Float):                       # the proofs' trees are exact; floats stay with SymPy's folding
            return False
        for f in e.atoms(sp.Function):
            if f.func not in _SYMENGINE_SAFE:
                return False
    return True


def jacobian(exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol]) -> list[list[sp.Expr]]:
    """The exact partial derivatives ``d exprs[i] / d symbols[j]`` (rows: expressions) of
    exact trees (rational constants, :func:`exact`). SymEngine (the SymPy project's C++
    core) differentiates them where every function in them is one it differentiates by the
    same rule (about ten times faster than SymPy, whose derivatives were the costliest step
    of a small proof), and the results come back as SymPy trees of the same symbols; SymPy
    differentiates the rest. Either way the derivative is exact, and the independent
    checker (:mod:`cladp_verify.check`) differentiates on its own."""
    exprs, symbols = [sp.sympify(e) for e in exprs], list(symbols)
    try:
        import symengine as se
    except ImportError:                              # pragma: no cover - a dependency; SymPy then
        se = None
    free = set(symbols).union(*(e.free_symbols for e in exprs))
    if se is None or not _symengine_can(exprs) or len({s.name for s in free}) != len(free):
        return [[sp.diff(e, s) for s in symbols] for e in exprs]
    xs = [se.Symbol(s.name) for s in symbols]
    back = {sp.Symbol(s.name): s for s in free}          # SymEngine's symbols carry no assumptions
    converted = [se.sympify(e) for e in exprs]
    return [[sp.sympify(c.diff(x)).xreplace(back) for x in xs] for c in converted]
