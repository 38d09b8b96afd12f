"""The region-of-attraction certificate as a file that a separate checker can re-check.

The prover (:func:`cladp_verify.bounds.certify_level`) discharges the boxes of a cover of
chi; this module writes what it proved, in exact terms, so that :mod:`cladp_verify.check`
(which shares no code with the prover, only this format) can verify it:

- ``V`` (the learned value function ``V_hat = Wc' sigma``) and ``F`` (the closed-loop
  vector field ``f0 + Y theta + g u`` under the policy `eq:Vu`) as expression trees whose
  constants are exact rationals (every float of the run taken at its exact binary value);
- chi, the level and the radius ``r_min`` of the excluded ball, as exact rationals
  (``r_min`` is 0 when there is a core);
- the core, when the prover found one: a box ``[lower, upper]`` about the origin with its
  own cover, each leaf ``"hessian"`` a box on which the Hessian of ``dV/dt`` is negative
  definite; with ``F(0) = 0`` and ``grad V(0) = 0`` this proves ``dV/dt < 0`` on the
  core box but at the origin (``cladp_verify.bounds.HessianCore``);
- the cover: the prover's branch and bound as a token stream in the order it visited
  the boxes, each token a split ``["s", axis, mid]`` or a leaf with the reason it was
  discharged (``"off"``: misses a ball chi; ``"core"``: inside the excluded ball, or inside the core box;
  ``"above"``: ``V > level`` on it; ``"decreasing"``: in chi, ``dV/dt < 0`` on it and,
  where it touches a box chi's boundary, ``V > level`` on each such face).

Expression trees are JSON lists: ``["x", i]`` the i-th state, ``["q", "p/q"]`` a rational,
``["pi"]``, ``["e"]``, ``["+", a, b, ...]``, ``["*", a, b, ...]``, ``["^", a, n]`` an
integer power, ``["pow", a, b]`` a real power, and ``[name, a]`` for the functions sin,
cos, tan, asin, acos, atan, sinh, cosh, tanh, exp, log, sqrt, abs.
"""
from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp

FORMAT = "cladp-verify region-of-attraction certificate 2"
FUNCTIONS = {sp.sin: "sin", sp.cos: "cos", sp.tan: "tan", sp.asin: "asin", sp.acos: "acos", sp.atan: "atan",
             sp.sinh: "sinh", sp.cosh: "cosh", sp.tanh: "tanh", sp.exp: "exp", sp.log: "log", sp.Abs: "abs"}


def rational(value: float | int | Fraction) -> str:
    """``value`` exactly, as ``"p/q"`` (a float at its exact binary value)."""
    q = Fraction(value)
    return f"{q.numerator}/{q.denominator}"


def tree(expr: sp.Expr, symbols: list[sp.Symbol]) -> list[Any]:
    """``expr`` as an expression tree of this format; a Float becomes its exact rational."""
    expr = sp.sympify(expr)
    if expr.is_Symbol:
        return ["x", symbols.index(expr)]
    if expr == sp.pi:
        return ["pi"]
    if expr == sp.E:
        return ["e"]
    if expr.is_Rational:
        return ["q", f"{int(expr.p)}/{int(expr.q)}"]
    if expr.is_Float:
        return ["q", rational(Fraction(sp.Rational(expr)))]
    if expr.is_Add:
        return ["+", *(tree(a, symbols) for a in expr.args)]
    if expr.is_Mul:
        return ["*", *(tree(a, symbols) for a in expr.args)]
    if expr.is_Pow:
        base, ex = expr.args
        if ex.is_Integer:
            return ["^", tree(base, symbols), int(ex)]
        if ex == sp.Rational(1, 2):
            return ["sqrt", tree(base, symbols)]
        return ["pow", tree(base, symbols), tree(ex, symbols)]
    name = FUNCTIONS.get(expr.func)
    if name is None or len(expr.args) != 1:
        raise ValueError(f"no certificate form for {expr.func}")
    return [name, tree(expr.args[0], symbols)]


def _tokens(cover: list) -> list:
    return [[tok[0], tok[1], rational(tok[2])] if isinstance(tok, tuple) else tok for tok in cover]


def document(chi, V: sp.Expr, F: list[sp.Expr], symbols: list[sp.Symbol], level: float, r_min: float,
             cover: list, x0: list[float] | None = None, core=None) -> dict[str, Any]:
    """The certificate file's content for a certified ``level`` on ``chi`` (a
    :class:`cladp_verify.bounds.Chi`), with the cover the prover recorded and its core
    (a :class:`cladp_verify.bounds.Core`, or None)."""
    region = ({"kind": "ball", "radius": rational(chi.radius)} if chi.radius is not None else
              {"kind": "box", "lower": [rational(v) for v in chi.lower.tolist()],
               "upper": [rational(v) for v in chi.upper.tolist()]})
    return {
        "format": FORMAT,
        "claim": ("on chi, dV/dt = grad V . F < 0 wherever V <= level but at the origin (an equilibrium: F(0) = 0), "
                  "and V > level on chi's boundary" if core is not None else
                  "on chi, dV/dt = grad V . F < 0 wherever V <= level outside the ball of radius r_min about "
                  "the origin, and V > level on chi's boundary"),
        "variables": [str(s) for s in symbols],
        "chi": region, "level": rational(level), "r_min": rational(r_min),
        "V": tree(V, symbols), "F": [tree(f, symbols) for f in F],
        "x0": None if x0 is None else [rational(v) for v in x0],
        "cover": _tokens(cover),
        **({} if core is None else {"core": {
            "kind": "hessian", "lower": [rational(v) for v in core.lower.tolist()],
            "upper": [rational(v) for v in core.upper.tolist()], "cover": _tokens(core.cover)}}),
    }


def closed_loop(model, Rinv, Wc, Wa, theta) -> tuple[sp.Expr, list[sp.Expr]]:
    """``V_hat = Wc' sigma`` and the closed-loop field ``F = f0 + Y theta + g u`` under the
    policy ``u = -1/2 R^-1 g' sigma'' Wa`` (`eq:Vu`), with every float of the model and
    the run as its exact rational (:func:`cladp_verify.arithmetic.exact`), so that SymPy
    folds nothing with rounding and the certificate states exactly which V and F it is
    about."""
    from . import arithmetic
    W = lambda w: sp.Matrix([[arithmetic.rational(v) for v in row] for row in np.atleast_2d(w)])
    f0, Y, g, dsigma, basis = (arithmetic.exact(getattr(model, k)) for k in ("f0", "Y", "g", "dsigma", "basis"))
    u = -sp.Rational(1, 2) * W(Rinv) * g.T * dsigma.T * W(Wa).T
    F = f0 + Y * W(theta).T + g * u
    V = (W(Wc) * basis)[0]
    return V, list(F)
