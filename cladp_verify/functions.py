"""The functions and constants scenario expressions may use: one table, read by the parser
(:mod:`cladp_verify.expressions`), the arithmetics that evaluate the parsed trees
(:mod:`cladp_verify.arithmetic`: floats, NumPy arrays, arb balls) and the C printer of the
compiled kernel (:mod:`cladp_verify.kernel`).

A function is added by adding one :class:`Function` row to :data:`TABLE` (and its name to
the list in ``docs/user-guide.md``, which a test compares with this table).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp


@dataclass(frozen=True)
class Function:
    """One function of one argument that an expression may call.

    ``sympy`` builds the node of the parsed tree (``sqrt`` builds the power ``x**(1/2)``,
    which the arithmetics and the C printer compute as a power, with this row's
    implementations); ``scalar`` computes it on a float (raising outside its domain),
    ``vector`` on a NumPy array (nan outside), ``ball`` encloses its range on an arb ball
    (a ball that is not finite where the argument leaves the domain); ``c`` is its C99 form,
    ``{0}`` the printed argument; ``domain`` says where it is real and what each does
    outside.
    """

    name: str
    sympy: Callable[[Any], sp.Expr]
    scalar: Callable[[float], float]
    vector: Callable[[np.ndarray], np.ndarray]
    ball: Callable[[Any], Any]
    c: str
    domain: str = "every real"


def _sign(v: float) -> float:
    return math.copysign(1.0, v) if v else 0.0


TABLE: tuple[Function, ...] = (
    Function("sin", sp.sin, math.sin, np.sin, lambda v: v.sin(), "sin({0})"),
    Function("cos", sp.cos, math.cos, np.cos, lambda v: v.cos(), "cos({0})"),
    Function("tan", sp.tan, math.tan, np.tan, lambda v: v.tan(), "tan({0})",
             "x != pi/2 + k pi (the ball is not finite on a box meeting a pole)"),
    Function("asin", sp.asin, math.asin, np.arcsin, lambda v: v.asin(), "asin({0})",
             "|x| <= 1 (floats raise, arrays give nan, the ball is not finite outside)"),
    Function("acos", sp.acos, math.acos, np.arccos, lambda v: v.acos(), "acos({0})",
             "|x| <= 1 (floats raise, arrays give nan, the ball is not finite outside)"),
    Function("atan", sp.atan, math.atan, np.arctan, lambda v: v.atan(), "atan({0})"),
    Function("sinh", sp.sinh, math.sinh, np.sinh, lambda v: v.sinh(), "sinh({0})"),
    Function("cosh", sp.cosh, math.cosh, np.cosh, lambda v: v.cosh(), "cosh({0})"),
    Function("tanh", sp.tanh, math.tanh, np.tanh, lambda v: v.tanh(), "tanh({0})"),
    Function("exp", sp.exp, math.exp, np.exp, lambda v: v.exp(), "exp({0})"),
    Function("log", sp.log, math.log, np.log, lambda v: v.log(), "log({0})",
             "x > 0 (floats raise, arrays give nan or -inf, the ball is not finite on a box meeting 0)"),
    Function("sqrt", sp.sqrt, math.sqrt, np.sqrt, lambda v: v.nonnegative_part().sqrt(), "sqrt({0})",
             "x >= 0 (floats raise, arrays give nan; the ball encloses sqrt on the argument's nonnegative part)"),
    Function("abs", sp.Abs, abs, np.abs, abs, "fabs({0})"),
    Function("sign", sp.sign, _sign, np.sign, lambda v: v.sgn(), "((({0}) > 0) - (({0}) < 0))",
             "every real (its derivative, a Dirac delta, is not an expression function)"),
)


@dataclass(frozen=True)
class Constant:
    """A named constant: its SymPy number, its enclosure as an arb ball (built from the
    ``arb`` type) and its C name (defined in the generated kernel's head)."""

    name: str
    sympy: sp.Expr
    ball: Callable[[Any], Any]
    c: str


CONSTANTS_TABLE: tuple[Constant, ...] = (
    Constant("pi", sp.pi, lambda arb: arb.pi(), "M_PI"),
    Constant("e", sp.E, lambda arb: arb.const_e(), "M_E"),
)

BY_NAME: dict[str, Function] = {f.name: f for f in TABLE}
BY_SYMPY: dict[Any, Function] = {f.sympy: f for f in TABLE if isinstance(f.sympy, type)}
"""The rows whose SymPy node is a function class (all but ``sqrt``, a power), by that class."""
SQRT = BY_NAME["sqrt"]
CONSTANT_BY_SYMPY: dict[sp.Expr, Constant] = {k.sympy: k for k in CONSTANTS_TABLE}


def signature() -> str:
    """The C forms of the table, for the key of compiled kernels: a changed row rebuilds them."""
    return ";".join(f"{f.name}={f.c}" for f in TABLE) + ";" + ";".join(f"{k.name}={k.c}" for k in CONSTANTS_TABLE)
