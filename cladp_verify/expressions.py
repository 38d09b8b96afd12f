"""Expressions written in scenario files: a whitelisting parser and a compiler to numbers.

User text is parsed with :func:`ast.parse` and walked node by node; only numbers, the
declared names, ``+ - * / ** ^`` (``^`` is read as ``**``, as in MATLAB), unary minus and calls of
the functions in :data:`FUNCTIONS` are accepted. The tree is rebuilt as a SymPy
expression from those nodes (no ``eval``, ``exec`` or ``sympify`` of user text), so
gradients are derived symbolically. :class:`Program` turns a list of SymPy expressions
into a closure tree over common subexpressions, evaluated at one point (floats, ``math``)
or at many points at once (arrays, ``numpy``).
"""
from __future__ import annotations

import ast
import difflib
import math
from collections.abc import Callable, Sequence

import numpy as np
import sympy as sp

from .errors import InputError

MAX_LENGTH = 2000
MAX_DEPTH = 40
MAX_EXPONENT = 64
MAX_MAGNITUDE = 300        # constants folded while parsing stay below 1e300

FUNCTIONS: dict[str, Callable] = {
    "sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "asin": sp.asin, "acos": sp.acos,
    "atan": sp.atan, "sinh": sp.sinh, "cosh": sp.cosh, "tanh": sp.tanh, "exp": sp.exp,
    "log": sp.log, "sqrt": sp.sqrt, "abs": sp.Abs, "sign": sp.sign,
}
CONSTANTS = {"pi": sp.pi, "e": sp.E}

_BINOPS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
           ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b,
           ast.Pow: lambda a, b: a ** b}


class _Walker:
    """Rebuilds a whitelisted :mod:`ast` tree as a SymPy expression, one method per node kind."""

    def __init__(self, text: str, names: dict[str, sp.Expr], file, key):
        self.text, self.names, self.file, self.key = text, names, file, key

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
        return sp.Integer(node.value) if isinstance(node.value, int) else sp.Float(node.value)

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
        out = _BINOPS[type(node.op)](left, right)
        if out.is_Number and not out.is_finite or out.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
            raise self.bad("a constant that is not finite (a division by zero?)")
        return out

    def _UnaryOp(self, node, depth):
        if not isinstance(node.op, (ast.USub, ast.UAdd)):
            raise self.bad(f"{type(node.op).__name__} is not allowed")
        v = self.walk(node.operand, depth + 1)
        return -v if isinstance(node.op, ast.USub) else v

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
        return fn(self.walk(node.args[0], depth + 1))


def parse(text: str | float | int, names: dict[str, sp.Expr], file: str | None = None,
          key: str | None = None) -> sp.Expr:
    """Parse one expression over ``names`` (symbol name -> SymPy expression).

    Raises :class:`InputError` naming ``file`` and ``key`` for anything outside the
    whitelist: unknown names or functions, attribute access, subscripts, lambdas,
    comprehensions, strings, keyword arguments, over-long or too deeply nested input.
    """
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        return sp.Float(text) if isinstance(text, float) else sp.Integer(text)
    if not isinstance(text, str):
        raise InputError(f"expected an expression (string or number), got {type(text).__name__}",
                         file=file, key=key)
    w = _Walker(text, names, file, key)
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
        return w.walk(tree)
    except RecursionError:
        raise w.bad("nesting too deep") from None


def parse_definitions(defs: dict[str, str | float | int], symbols: dict[str, sp.Symbol], file=None,
                      key="system.definitions") -> dict[str, sp.Expr]:
    """Parse named intermediate expressions, each over the symbols and earlier definitions."""
    names: dict[str, sp.Expr] = dict(symbols)
    out = {}
    for name, text in defs.items():
        if not name.isidentifier() or name in FUNCTIONS or name in CONSTANTS or name in symbols:
            raise InputError(f"{name!r} cannot be used as a definition name", file=file, key=f"{key}.{name}")
        out[name] = names[name] = parse(text, names, file, f"{key}.{name}")
    return out


# ---- evaluation -------------------------------------------------------------

_SCALAR = {sp.sin: math.sin, sp.cos: math.cos, sp.tan: math.tan, sp.asin: math.asin,
           sp.acos: math.acos, sp.atan: math.atan, sp.sinh: math.sinh, sp.cosh: math.cosh,
           sp.tanh: math.tanh, sp.exp: math.exp, sp.log: math.log, sp.Abs: abs,
           sp.sign: lambda v: math.copysign(1.0, v) if v else 0.0}
_VECTOR = {sp.sin: np.sin, sp.cos: np.cos, sp.tan: np.tan, sp.asin: np.arcsin,
           sp.acos: np.arccos, sp.atan: np.arctan, sp.sinh: np.sinh, sp.cosh: np.cosh,
           sp.tanh: np.tanh, sp.exp: np.exp, sp.log: np.log, sp.Abs: np.abs, sp.sign: np.sign}


def _compile(expr: sp.Expr, slot: dict[sp.Symbol, int], lib: dict, sqrt) -> Callable:
    if expr.is_Symbol:
        i = slot[expr]
        return lambda env: env[i]
    if expr.is_Number or expr in (sp.pi, sp.E):
        c = float(expr)
        return lambda env: c
    args = [_compile(a, slot, lib, sqrt) for a in expr.args]
    if expr.is_Add:
        if len(args) == 2:
            a, b = args
            return lambda env: a(env) + b(env)
        return lambda env: sum(f(env) for f in args)
    if expr.is_Mul:
        if len(args) == 2:
            a, b = args
            return lambda env: a(env) * b(env)

        def mul(env):
            v = args[0](env)
            for f in args[1:]:
                v = v * f(env)
            return v
        return mul
    if expr.is_Pow:
        base, ex = args[0], expr.args[1]
        if ex == 2:
            return lambda env: (lambda v: v * v)(base(env))
        if ex == -1:
            return lambda env: 1.0 / base(env)
        if ex == sp.Rational(1, 2):
            return lambda env: sqrt(base(env))
        p = args[1]
        return lambda env: base(env) ** p(env)
    fn = lib.get(expr.func)
    if fn is None:
        raise InputError(f"cannot evaluate {expr.func}")
    a = args[0]
    return lambda env: fn(a(env))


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
        subs, reduced = sp.cse(list(exprs), symbols=sp.numbered_symbols("_cse"))
        slot = {s: i for i, s in enumerate(symbols)}
        for s, _ in subs:
            slot[s] = len(slot)
        self.n_in, self.n_out, self.n_env = len(symbols), len(reduced), len(slot)
        self._steps = {}
        for mode, lib, sqrt in (("scalar", _SCALAR, math.sqrt), ("vector", _VECTOR, np.sqrt)):
            self._steps[mode] = ([(slot[s], _compile(e, slot, lib, sqrt)) for s, e in subs],
                                 [_compile(e, slot, lib, sqrt) for e in reduced])

    def scalar(self, x) -> np.ndarray:
        """All outputs at one point ``x`` (length ``n_in``)."""
        env = [float(v) for v in x] + [0.0] * (self.n_env - self.n_in)
        pre, outs = self._steps["scalar"]
        for i, f in pre:
            env[i] = f(env)
        return np.array([f(env) for f in outs], dtype=float)

    def vector(self, X) -> np.ndarray:
        """All outputs at the rows of ``X`` (shape ``(N, n_in)``); returns ``(N, n_out)``."""
        X = np.asarray(X, dtype=float)
        env: list = [X[:, k] for k in range(self.n_in)] + [None] * (self.n_env - self.n_in)
        pre, outs = self._steps["vector"]
        for i, f in pre:
            env[i] = f(env)
        out = np.empty((X.shape[0], self.n_out))
        for k, f in enumerate(outs):
            out[:, k] = f(env)
        return out
