"""Expressions written in scenario files: a whitelisting parser and a compiler to numbers.

User text is parsed with :func:`ast.parse` and walked node by node; only numbers, the
declared names, ``+ - * / ** ^`` (``^`` is read as ``**``, as in MATLAB), unary minus and calls of
the functions and constants of :mod:`cladp_verify.functions` (its table is the one list) are
accepted. The tree is rebuilt as a SymPy expression from those nodes (no ``eval``,
``exec`` or ``sympify`` of user text), so gradients are derived symbolically.
:class:`Program` compiles a list of SymPy expressions over common subexpressions
(:class:`cladp_verify.arithmetic.Tree`), evaluated at one point (floats, ``math``) or at
many points at once (arrays, ``numpy``).
"""
from __future__ import annotations

import ast
import difflib
import math
from collections.abc import Callable, Sequence
from decimal import Decimal
from fractions import Fraction

import numpy as np
import sympy as sp

from . import functions
from .arithmetic import SCALAR, VECTOR, Tree
from .errors import InputError

MAX_LENGTH = 2000
MAX_DEPTH = 40
MAX_EXPONENT = 64
MAX_MAGNITUDE = 300        # constants folded while parsing stay below 1e300
MAX_NODES = 10_000         # tree nodes of one expression once definitions are substituted
MAX_TOTAL_NODES = 50_000   # tree nodes of all the model's expressions of one scenario
MAX_TREE_DEPTH = 60        # levels of one expression once definitions are substituted (SymPy recurses)

FUNCTIONS: dict[str, Callable] = {f.name: f.sympy for f in functions.TABLE}
CONSTANTS: dict[str, sp.Expr] = {k.name: k.sympy for k in functions.CONSTANTS_TABLE}

_BINOPS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
           ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b,
           ast.Pow: lambda a, b: a ** b}


_NOT_FINITE = (sp.zoo, sp.nan, sp.oo, -sp.oo)


class Size:
    """The size of expressions as trees once every definition is substituted (a definition
    used twice counts twice: what ``diff``, ``subs`` and ``cse`` walk), counted over the
    shared nodes once each, so that counting costs what building them did.

    Each node the walker builds is checked as it is built (:meth:`check`), so a chain of
    short definitions that doubles at every step (``d2 = d1*d1 + d1``, ...) is refused at
    the first one past :data:`MAX_NODES` (or :data:`MAX_TREE_DEPTH` levels deep, beyond
    what SymPy's recursive ``diff`` survives), before SymPy walks any of it; the same pass
    refuses a constant that is not finite and a power whose exponent, after SymPy combined
    powers (``(x^64)^64``, ``x*x*...*x``), is beyond :data:`MAX_EXPONENT`.
    """

    def __init__(self) -> None:
        self.memo: dict[sp.Basic, tuple[int, int]] = {}      # node -> (tree nodes, depth)

    def measure(self, expr: sp.Basic, walker: _Walker | None = None) -> tuple[int, int]:
        """The tree size and depth of ``expr``; with ``walker``, its limits on single nodes
        are enforced as it goes."""
        memo, stack = self.memo, [expr]
        while stack:
            e = stack[-1]
            if e in memo:
                stack.pop()
                continue
            todo = [a for a in e.args if a not in memo]
            if todo:
                stack.extend(todo)
                continue
            stack.pop()
            if walker is not None:
                _node_limits(e, walker)
            below = [memo[a] for a in e.args]
            memo[e] = 1 + sum(n for n, _ in below), 1 + max((d for _, d in below), default=0)
        return memo[expr]

    def nodes(self, expr: sp.Basic) -> int:
        """The tree size of ``expr``."""
        return self.measure(expr)[0]

    def check(self, expr: sp.Expr, walker: _Walker) -> sp.Expr:
        """``expr``, refused (naming the walker's file and key) when it is too large or too deep."""
        n, depth = self.measure(expr, walker)
        if n > MAX_NODES:
            raise walker.bad(f"the expression, with its definitions substituted, has {n} tree nodes, more than "
                             f"the limit of {MAX_NODES}")
        if depth > MAX_TREE_DEPTH:
            raise walker.bad(f"the expression, with its definitions substituted, is nested {depth} levels deep, "
                             f"more than the limit of {MAX_TREE_DEPTH}")
        return expr


def _node_limits(e: sp.Basic, walker: _Walker) -> None:
    """The limits on one node: finite constants, exponents up to :data:`MAX_EXPONENT`."""
    if e in _NOT_FINITE or e.is_Number and not e.is_finite:
        raise walker.bad("a constant that is not finite (a division by zero?)")
    if e.is_Pow and e.exp.is_Number and abs(e.exp) > MAX_EXPONENT:
        raise walker.bad(f"a power of exponent {e.exp} once powers and products are combined, larger than "
                         f"{MAX_EXPONENT} in magnitude")


def expanded_terms(expr: sp.Basic, cap: int) -> int:
    """An upper bound of the number of terms ``sp.expand(expr)`` has (and of those of any
    function argument it expands on the way), counted without expanding; stops at ``cap``
    (returns a number above it). A product multiplies its factors' counts, a power
    ``b**k`` of a positive integer ``k`` has at most ``C(t + k - 1, k)`` terms for a ``b``
    of ``t`` terms."""
    memo: dict[sp.Basic, int] = {}

    def terms(e: sp.Basic) -> int:
        if e in memo:
            return memo[e]
        if not e.args:
            n = 1
        elif e.is_Add:
            n = sum(terms(a) for a in e.args)
        elif e.is_Mul:
            n = 1
            for a in e.args:
                n = min(n * terms(a), cap + 1)
        elif e.is_Pow and e.exp.is_Integer and e.exp > 0:
            t = terms(e.base)
            n = math.comb(t + int(e.exp) - 1, int(e.exp)) if t <= cap else cap + 1
        else:                                  # a function or another power: its arguments expand inside
            n = 1 if max((terms(a) for a in e.args), default=1) <= cap else cap + 1
        memo[e] = n = min(n, cap + 1)
        return n
    return terms(expr)


class _Walker:
    """Rebuilds a whitelisted :mod:`ast` tree as a SymPy expression, one method per node kind.
    With ``source`` (the text :func:`ast.parse` read), a decimal literal is the exact rational
    it is written as (``0.1`` is 1/10), not the nearest double."""

    def __init__(self, text: str, names: dict[str, sp.Expr], file, key, source: str | None = None,
                 size: Size | None = None):
        self.text, self.names, self.file, self.key, self.source = text, names, file, key, source
        self.size = size if size is not None else Size()

    def bad(self, msg: str) -> InputError:
        return InputError(f"{msg} in expression {self.text[:80]!r}", file=self.file, key=self.key)

    def walk(self, node, depth: int = 0) -> sp.Expr:
        if depth > MAX_DEPTH:
            raise self.bad(f"nesting deeper than {MAX_DEPTH}")
        visit = getattr(self, f"_{type(node).__name__}", None)
        if visit is None:
            raise self.bad(f"{type(node).__name__} is not allowed")
        return visit(node, depth)

    def _Expression(self, node, depth):
        return self.walk(node.body, depth + 1)

    def _Constant(self, node, depth):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise self.bad(f"only numbers are allowed as constants, not {node.value!r}")
        if isinstance(node.value, float) and not math.isfinite(node.value) or (
                isinstance(node.value, int) and node.value.bit_length() > 1000):
            raise self.bad(f"the constant {str(node.value)[:20]} is not a finite double")
        if isinstance(node.value, int):
            return sp.Integer(node.value)
        if self.source is not None:
            return decimal_rational(ast.get_source_segment(self.source, node) or repr(node.value))
        return sp.Float(node.value)

    def _Name(self, node, depth):
        if node.id in self.names:
            return self.names[node.id]
        if node.id in CONSTANTS:
            return CONSTANTS[node.id]
        near = difflib.get_close_matches(node.id, list(self.names) + list(CONSTANTS), n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise self.bad(f"unknown symbol {node.id!r}{hint}; known: {', '.join(self.names)}")

    def _BinOp(self, node, depth):
        if type(node.op) not in _BINOPS:
            raise self.bad(f"{type(node.op).__name__} is not allowed")
        left, right = self.walk(node.left, depth + 1), self.walk(node.right, depth + 1)
        if isinstance(node.op, ast.Pow) and right.is_Number and abs(float(right)) > MAX_EXPONENT:
            raise self.bad(f"exponent {right} is larger than {MAX_EXPONENT} in magnitude")
        if left.is_Number and right.is_Number:        # constant folding, bounded before it is done
            a, b = abs(float(left)) if left != 0 else 0.0, float(right)
            size = (math.log10(a) * b if isinstance(node.op, ast.Pow) and a > 0
                    else math.log10(max(a, 1e-300)) + math.log10(max(abs(b), 1e-300)))
            if size > MAX_MAGNITUDE:
                raise self.bad(f"a constant larger than 1e{MAX_MAGNITUDE}")
        return self.size.check(_BINOPS[type(node.op)](left, right), self)

    def _UnaryOp(self, node, depth):
        if not isinstance(node.op, (ast.USub, ast.UAdd)):
            raise self.bad(f"{type(node.op).__name__} is not allowed")
        v = self.walk(node.operand, depth + 1)
        return self.size.check(-v, self) if isinstance(node.op, ast.USub) else v

    def _Call(self, node, depth):
        if not isinstance(node.func, ast.Name):
            raise self.bad("only calls of plain function names are allowed")
        fn = FUNCTIONS.get(node.func.id)
        if fn is None:
            near = difflib.get_close_matches(node.func.id, FUNCTIONS, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise self.bad(f"unknown function {node.func.id!r}{hint}")
        if node.keywords or len(node.args) != 1:
            raise self.bad(f"{node.func.id}() takes exactly one positional argument")
        return self.size.check(fn(self.walk(node.args[0], depth + 1)), self)


def decimal_rational(literal: str) -> sp.Rational:
    """The exact rational a decimal literal (``0.1``, ``2.5e-3``, ``1_000.5``) is written as."""
    q = Fraction(Decimal(literal))
    return sp.Rational(q.numerator, q.denominator)


def parse(text: str | float | int, names: dict[str, sp.Expr], file: str | None = None,
          key: str | None = None, exact: bool = False, size: Size | None = None) -> sp.Expr:
    """Parse one expression over ``names`` (symbol name -> SymPy expression).

    Raises :class:`InputError` naming ``file`` and ``key`` for anything outside the
    whitelist: unknown names or functions, attribute access, subscripts, lambdas,
    comprehensions, strings, keyword arguments, over-long or too deeply nested input.

    The tree's decimal constants are Floats, folded by SymPy with the doubles' rounding
    (``0.1*(3*x) - 0.3*x`` is ``5.55e-17*x``): the run's numbers. With ``exact``, after the
    same checks, they are the rationals written (that expression is 0; a number given
    as a float, not as text, is the shortest decimal of its double), for proofs about the
    expression as written.

    The result, with the definitions in ``names`` substituted, has at most :data:`MAX_NODES`
    tree nodes (counted as it is built, :class:`Size`; pass one ``size`` to the calls over
    the same names, so that their shared nodes are counted once).
    """
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        if isinstance(text, int):
            return sp.Integer(text)
        return decimal_rational(repr(float(text))) if exact else sp.Float(text)
    if not isinstance(text, str):
        raise InputError(f"expected an expression (string or number), got {type(text).__name__}",
                         file=file, key=key)
    w = _Walker(text, names, file, key, size=size)
    if len(text) > MAX_LENGTH:
        raise w.bad(f"expression longer than {MAX_LENGTH} characters")
    try:
        # '^' means power with the precedence of '**' (strings are rejected, so this is safe)
        tree = ast.parse(text.strip().replace("^", "**"), mode="eval")
    except SyntaxError as e:
        raise w.bad(f"syntax error ({e.msg})") from None
    except (ValueError, RecursionError, MemoryError):
        raise w.bad("unparseable input") from None
    try:
        out = w.walk(tree)
        if exact:
            out = _Walker(text, names, file, key, source=text.strip().replace("^", "**"), size=w.size).walk(tree)
        return out
    except RecursionError:
        raise w.bad("nesting too deep") from None


def parse_definitions(defs: dict[str, str | float | int], symbols: dict[str, sp.Symbol], file=None,
                      key="system.definitions", exact: bool = False, size: Size | None = None
                      ) -> dict[str, sp.Expr]:
    """Parse named intermediate expressions, each over the symbols and earlier definitions
    (``exact`` and ``size`` as in :func:`parse`: each definition, with the earlier ones
    substituted, is within :data:`MAX_NODES`)."""
    names: dict[str, sp.Expr] = dict(symbols)
    size = size if size is not None else Size()
    out = {}
    for name, text in defs.items():
        if not name.isidentifier() or name in FUNCTIONS or name in CONSTANTS or name in symbols:
            raise InputError(f"{name!r} cannot be used as a definition name", file=file, key=f"{key}.{name}")
        out[name] = names[name] = parse(text, names, file, f"{key}.{name}", exact, size)
    return out


def check_total(exprs: Sequence[tuple[str, sp.Expr]], size: Size, file: str | None = None) -> None:
    """Refuse a scenario whose expressions (``(key, expr)`` pairs, with their definitions
    substituted) have more than :data:`MAX_TOTAL_NODES` tree nodes together, naming the
    key at which the sum passes the limit."""
    total = 0
    for key, expr in exprs:
        total += size.nodes(expr)
        if total > MAX_TOTAL_NODES:
            raise InputError(f"the scenario's expressions, with their definitions substituted, have more than "
                             f"{MAX_TOTAL_NODES} tree nodes together (this one brings them to {total})",
                             file=file, key=key)


# ---- evaluation -------------------------------------------------------------

class Program:
    """Evaluate many expressions of the same symbols, sharing common subexpressions.

    Parameters
    ----------
    exprs : sequence of sympy.Expr
        The outputs, flattened.
    symbols : sequence of sympy.Symbol
        The inputs, in the order of the argument vector.
    """

    def __init__(self, exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol]):
        tree = Tree(exprs, symbols, "_cse")
        self.n_in, self.n_out, self.n_env = tree.n_in, tree.n_out, tree.n_env
        self._scalar, self._vector = tree.compile(SCALAR), tree.compile(VECTOR)

    def scalar(self, x) -> np.ndarray:
        """All outputs at one point ``x`` (length ``n_in``)."""
        env = self._scalar.fill([float(v) for v in x] + [0.0] * (self.n_env - self.n_in))
        return np.array([f(env) for f in self._scalar.outs], dtype=float)

    def vector(self, X) -> np.ndarray:
        """All outputs at the rows of ``X`` (shape ``(N, n_in)``); returns ``(N, n_out)``."""
        X = np.asarray(X, dtype=float)
        env = self._vector.fill([X[:, k] for k in range(self.n_in)] + [None] * (self.n_env - self.n_in))
        out = np.empty((X.shape[0], self.n_out))
        for k, f in enumerate(self._vector.outs):
            out[:, k] = f(env)
        return out
