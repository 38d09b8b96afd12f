"""An independent checker of region-of-attraction certificates (``cladp-verify check``).

It reads the certificate file that :mod:`cladp_verify.certificate_format` describes and
re-proves its claim with its own code: its own evaluator of the expression trees in
python-flint's ``arb`` ball arithmetic (rigorous: every result encloses the true range),
its own forward-mode derivative for ``grad V`` (so ``dV/dt = grad V . F`` is computed
here from ``V`` and ``F``, not taken from the prover), exact rationals for every distance
and every number of the file, and its own walk of the cover (the boxes are rebuilt from
chi and the splits, so that they cover chi by construction). Nothing of the prover
(``bounds.py``, SymPy, NumPy) is imported: a bug there cannot hide a bug here.

A leaf that this checker cannot confirm as given is split further (up to
``REFINE_DEPTH`` halvings), which is sound; a leaf still unconfirmed refuses the
certificate, with the box and the reason.

A certificate with a core (format 2) proves ``dV/dt < 0`` near the origin from the
Hessian of ``dV/dt``: this checker confirms here that ``F(0) = 0`` exactly and that ``V``
is a polynomial with ``grad V(0) = 0`` (so ``dV/dt`` and its gradient vanish at the
origin), encloses the Hessian ``sum_i V_ijk F_i + V_ij dF_i/dx_k + V_ik dF_i/dx_j + V_i
d2F_i/dx_j dx_k`` on each box of the core's cover (V's derivatives exact polynomials,
F's from its own second-order jets) and proves it negative definite in exact rationals
(Rohn's condition: ``-(M + s I)`` positive definite by exact LDL' pivots, ``M`` the
midpoint matrix, ``s`` the largest row sum of the radius matrix). Taylor's formula with
integral remainder on the convex core box then gives ``dV/dt(x) < 0`` for ``x != 0``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction
from operator import methodcaller
from pathlib import Path

from flint import arb

FORMATS = ("cladp-verify region-of-attraction certificate 1", "cladp-verify region-of-attraction certificate 2")
REFINE_DEPTH = 6
LEAVES = ("off", "core", "above", "decreasing")
CORE_LEAVES = ("hessian",)


class CertificateError(Exception):
    """The file is not a certificate this checker reads."""


@dataclass(frozen=True)
class Verdict:
    """``accepted`` with the boxes checked, or the first reason for refusing."""

    accepted: bool
    reason: str
    leaves: int
    boxes_checked: int


def _q(text) -> Fraction:
    if not isinstance(text, str):
        raise CertificateError(f"expected an exact rational 'p/q', found {text!r}")
    try:
        return Fraction(text)
    except (ValueError, ZeroDivisionError) as e:
        raise CertificateError(f"not a rational: {text!r}") from e


def _ball(q: Fraction) -> arb:
    return arb(q.numerator) / arb(q.denominator)


# ---- expression trees in arb, with a forward-mode gradient ---------------------------

_UNARY = {name: methodcaller(name) for name in ("sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh",
                                                 "exp", "log", "sqrt")} | {"abs": abs}


def _power(v: arb, n: int) -> arb:
    if n == 0:
        return arb(1)
    if n < 0:
        return 1 / _power(v, -n)
    if n % 2 == 0:                                   # even power: from the least |v| to the largest
        if not v.is_finite():
            return abs(v) ** n
        lo, hi = v.abs_lower(), v.abs_upper()        # exact; arb's abs of a ball about 0 is not >= 0
        return (arb(0) if lo <= 0 else lo ** n).union(hi ** n)
    out = v
    for _ in range(n - 1):
        out = interval_product(out, v)
    return out


def intern(node, n: int, table: dict | None = None):
    """The tree ``node`` (of ``n`` variables) checked and made a DAG: each distinct subtree
    one tuple ``(op, ...)``, shared wherever it recurs (the certificate's trees repeat
    their subtrees many times: the model's definitions are written out at each use), so
    that an evaluation computes each once. ``table`` shares subtrees between trees."""
    table = {} if table is None else table
    if not isinstance(node, list) or not node:
        raise CertificateError(f"not an expression: {node!r}")
    op, args = node[0], node[1:]
    if op == "x":
        if len(args) != 1:
            raise CertificateError(f"'x' without its index: {node!r}")
        key: tuple = ("x", _index(args[0], n))
    elif op in ("q", "pi", "e"):
        key = ("c", op, *args) if op == "q" else ("c", op)
        if key not in table:
            table[key] = ("c", _constant(op, args))
        return table[key]
    elif op in ("+", "*", "pow") or op in _UNARY:
        if op in ("+", "*") and not args or op == "pow" and len(args) != 2 or op in _UNARY and len(args) != 1:
            raise CertificateError(f"{op!r} with {len(args)} arguments: {node!r}")
        kids = tuple(intern(a, n, table) for a in args)
        key = (op, *map(id, kids))
        if key not in table:
            table[key] = (op, *kids)
        return table[key]
    elif op == "^":
        if len(args) != 2:
            raise CertificateError(f"'^' without its arguments: {node!r}")
        kid, k = intern(args[0], n, table), _exponent(args[1])
        key = ("^", id(kid), k)
        if key not in table:
            table[key] = ("^", kid, k)
        return table[key]
    else:
        raise CertificateError(f"unknown operation {op!r}")
    if key not in table:
        table[key] = key
    return table[key]


def _run(node: tuple, box: list, arith, memo: dict):
    """The interned tree ``node`` on ``box`` in the arithmetic ``arith``: :class:`_Balls`
    (values) or :class:`Jet` (values with derivatives), one walk for both, each shared
    subtree computed once (``memo``, by identity). ``arith.variable(box, i)`` and
    ``arith.constant(c, n)`` make the leaves; ``arith.mul``, ``arith.power(v, k)`` and
    ``arith.unary(v, name)`` act on values; ``+`` is the values' own."""
    got = memo.get(id(node))
    if got is not None:
        return got
    op = node[0]
    if op == "x":
        v = arith.variable(box, node[1])
    elif op == "c":
        v = arith.constant(node[1], len(box))
    elif op in ("+", "*"):
        parts = [_run(a, box, arith, memo) for a in node[1:]]
        v = parts[0]
        for q in parts[1:]:
            v = v + q if op == "+" else arith.mul(v, q)
    elif op == "pow":                                 # exp(e log b)
        exponent, base = _run(node[2], box, arith, memo), _run(node[1], box, arith, memo)
        v = arith.unary(arith.mul(exponent, arith.unary(base, "log")), "exp")
    elif op == "^":
        v = arith.power(_run(node[1], box, arith, memo), node[2])
    else:
        v = arith.unary(_run(node[1], box, arith, memo), op)
    memo[id(node)] = v
    return v


def _walk(node, box: list, arith):
    """A JSON tree ``node`` on ``box`` in ``arith`` (:func:`intern`, then :func:`_run`)."""
    return _run(intern(node, len(box)), box, arith, {})


def interval_product(a: arb, b: arb) -> arb:
    """``a b`` as an interval product: the hull of the products of the balls' exact
    endpoints. A midpoint-radius product (arb's own) loses the sign of a product of two
    positive balls that are wide (``[0.3 +/- 0.3] [0.9 +/- 0.3]`` reaches below 0), where
    the endpoints keep it."""
    if not (a.is_finite() and b.is_finite()) or a.rad() == 0 or b.rad() == 0:
        return a * b
    al, au, bl, bu = a.lower(), a.upper(), b.lower(), b.upper()
    return (al * bl).union(al * bu).union(au * bl).union(au * bu)


class _Balls:
    """The arithmetic of plain enclosures: a value is an arb ball (products of intervals
    by their endpoints, :func:`interval_product`)."""

    mul = staticmethod(interval_product)

    @staticmethod
    def variable(box: list[arb], i: int) -> arb:
        return box[i]

    @staticmethod
    def constant(c: arb, n: int) -> arb:
        return c

    @staticmethod
    def power(v: arb, k: int) -> arb:
        return _power(v, k)

    @staticmethod
    def unary(v: arb, name: str) -> arb:
        return _UNARY[name](v)


def evaluate(node, box: list[arb]) -> arb:
    """The enclosure of the tree ``node`` on ``box`` (a list of arb balls)."""
    return _walk(node, box, _Balls)


def _constant(op, args) -> arb:
    return _ball(_q(args[0])) if op == "q" else (arb.pi() if op == "pi" else arb.const_e())


def _index(i, n: int) -> int:
    if not isinstance(i, int) or isinstance(i, bool) or not 0 <= i < n:
        raise CertificateError(f"no variable {i!r}")
    return i


def _exponent(k) -> int:
    if not isinstance(k, int) or isinstance(k, bool):
        raise CertificateError(f"integer power expected, found {k!r}")
    return k


def _derivatives(name: str, v: arb) -> tuple[arb, arb]:
    """The first and second derivative of the unary function ``name`` on the ball ``v``."""
    if name in ("sin", "cos"):
        s, c = v.sin(), v.cos()
        return (c, -s) if name == "sin" else (-s, -c)
    if name in ("tan", "tanh"):
        t = v.tan() if name == "tan" else v.tanh()
        sign = 1 if name == "tan" else -1
        d1 = 1 + sign * t * t
        return d1, 2 * sign * t * d1
    if name in ("asin", "acos"):
        w = 1 - v * v
        d1, d2 = 1 / w.sqrt(), v / (w * w.sqrt())
        return (d1, d2) if name == "asin" else (-d1, -d2)
    if name == "atan":
        w = 1 + v * v
        return 1 / w, -2 * v / (w * w)
    if name in ("sinh", "cosh"):
        sh, ch = v.sinh(), v.cosh()
        return (ch, sh) if name == "sinh" else (sh, ch)
    if name == "exp":
        e = v.exp()
        return e, e
    if name == "log":
        return 1 / v, -1 / (v * v)
    if name == "sqrt":
        r = v.sqrt()
        return 1 / (2 * r), -1 / (4 * v * r)
    raise CertificateError(f"{name} has no second derivative")       # abs: not differentiable at 0


class Jet:
    """A value with its gradient and Hessian (second-order forward mode) in arb: the
    enclosures of ``q``, ``grad q`` and ``hess q`` on a box."""

    __slots__ = ("v", "g", "h")

    def __init__(self, v: arb, g: list, h: list):
        self.v, self.g, self.h = v, g, h

    @classmethod
    def constant(cls, c: arb, n: int) -> Jet:
        return cls(c, [arb(0)] * n, [[arb(0)] * n for _ in range(n)])

    def __add__(self, o: Jet) -> Jet:
        return Jet(self.v + o.v, [a + b for a, b in zip(self.g, o.g)],
                   [[a + b for a, b in zip(r, t)] for r, t in zip(self.h, o.h)])

    def __mul__(self, o: Jet) -> Jet:
        n = len(self.g)
        sh, oh, sg, og, sv, ov = self.h, o.h, self.g, o.g, self.v, o.v
        h = [[arb(0)] * n for _ in range(n)]
        for i in range(n):                            # symmetric: the upper triangle, mirrored
            for j in range(i, n):
                h[i][j] = h[j][i] = sh[i][j] * ov + sg[i] * og[j] + og[i] * sg[j] + sv * oh[i][j]
        return Jet(sv * ov, [a * ov + sv * b for a, b in zip(sg, og)], h)

    def apply(self, f: arb, d1: arb, d2: arb) -> Jet:
        """``phi(self)`` given ``phi``, ``phi'`` and ``phi''`` at ``self.v`` (the chain rule)."""
        n = len(self.g)
        h = [[arb(0)] * n for _ in range(n)]
        for i in range(n):
            for j in range(i, n):
                h[i][j] = h[j][i] = d1 * self.h[i][j] + d2 * self.g[i] * self.g[j]
        return Jet(f, [d1 * a for a in self.g], h)

    # the arithmetic that :func:`_walk` computes in
    @staticmethod
    def mul(a: Jet, b: Jet) -> Jet:
        return a * b

    @classmethod
    def variable(cls, box: list[arb], i: int) -> Jet:
        n = len(box)
        return cls(box[i], [arb(int(j == i)) for j in range(n)], [[arb(0)] * n for _ in range(n)])

    def power(self, k: int) -> Jet:
        d1 = k * _power(self.v, k - 1) if k else arb(0)
        d2 = k * (k - 1) * _power(self.v, k - 2) if k not in (0, 1) else arb(0)
        return self.apply(_power(self.v, k), d1, d2)

    def unary(self, name: str) -> Jet:
        return self.apply(_UNARY[name](self.v), *_derivatives(name, self.v))


class Gradient:
    """A value with its gradient (first-order forward mode) in arb: what the mean-value
    forms need, at a quarter of a :class:`Jet`'s cost in four variables."""

    __slots__ = ("v", "g")

    def __init__(self, v: arb, g: list):
        self.v, self.g = v, g

    @classmethod
    def constant(cls, c: arb, n: int) -> Gradient:
        return cls(c, [arb(0)] * n)

    def __add__(self, o: Gradient) -> Gradient:
        return Gradient(self.v + o.v, [a + b for a, b in zip(self.g, o.g)])

    def __mul__(self, o: Gradient) -> Gradient:
        return Gradient(self.v * o.v, [a * o.v + self.v * b for a, b in zip(self.g, o.g)])

    @staticmethod
    def mul(a: Gradient, b: Gradient) -> Gradient:
        return a * b

    @classmethod
    def variable(cls, box: list[arb], i: int) -> Gradient:
        return cls(box[i], [arb(int(j == i)) for j in range(len(box))])

    def power(self, k: int) -> Gradient:
        d1 = k * _power(self.v, k - 1) if k else arb(0)
        return Gradient(_power(self.v, k), [d1 * a for a in self.g])

    def unary(self, name: str) -> Gradient:
        return Gradient(_UNARY[name](self.v), [_derivatives(name, self.v)[0] * a for a in self.g])


def jet(node, box: list[arb]) -> Jet:
    """The :class:`Jet` of the tree ``node`` on ``box``."""
    return _walk(node, box, Jet)


def smooth(node) -> bool:
    """Whether the tree has no ``abs`` (whose derivative jumps at 0: no mean-value form)."""
    if not isinstance(node, list):
        return True
    return node[:1] != ["abs"] and all(smooth(a) for a in node[1:])


# ---- polynomial trees, exactly ---------------------------------------------------------

Poly = dict  # monomial (a tuple of exponents) -> Fraction


def polynomial(node, n: int) -> Poly | None:
    """The tree as an exact polynomial (sparse: exponents -> rational), or None when it is
    not one (a function, a real or negative power)."""
    if not isinstance(node, list) or not node:
        raise CertificateError(f"not an expression: {node!r}")
    op, args = node[0], node[1:]
    if op in ("x", "q", "^") and len(args) < (2 if op == "^" else 1):
        raise CertificateError(f"{op!r} without its arguments: {node!r}")
    if op == "x":
        i = _index(args[0], n)
        return {tuple(int(j == i) for j in range(n)): Fraction(1)}
    if op == "q":
        return {(0,) * n: _q(args[0])}
    if op in ("+", "*"):
        found = [polynomial(a, n) for a in args]
        parts = [q for q in found if q is not None]
        if len(parts) != len(found):
            return None
        total = parts[0]
        for q in parts[1:]:
            total = _padd(total, q) if op == "+" else _pmul(total, q)
        return total
    if op == "^":
        k = _exponent(args[1])
        base = polynomial(args[0], n)
        if base is None or k < 0:
            return None
        power: Poly = {(0,) * n: Fraction(1)}
        for _ in range(k):
            power = _pmul(power, base)
        return power
    return None


def _padd(a: Poly, b: Poly) -> Poly:
    out = dict(a)
    for m, c in b.items():
        out[m] = out.get(m, Fraction(0)) + c
    return {m: c for m, c in out.items() if c != 0}


def _pmul(a: Poly, b: Poly) -> Poly:
    out: Poly = {}
    for ma, ca in a.items():
        for mb, cb in b.items():
            m = tuple(i + j for i, j in zip(ma, mb))
            out[m] = out.get(m, Fraction(0)) + ca * cb
    return {m: c for m, c in out.items() if c != 0}


def _pdiff(a: Poly, i: int) -> Poly:
    out: Poly = {}
    for m, c in a.items():
        if m[i]:
            d = m[:i] + (m[i] - 1,) + m[i + 1:]
            out[d] = out.get(d, Fraction(0)) + c * m[i]
    return out


def peval(a: Poly, box: list[arb]) -> arb:
    """The enclosure of the polynomial on the box (each power of a variable enclosed
    once, even powers of a ball that holds 0 from 0 up)."""
    out = arb(0)
    for m, c in a.items():
        term = _ball(c)
        for v, k in zip(box, m):
            if k:
                term = interval_product(term, _power(v, k))
        out = out + term
    return out


# ---- the cover -------------------------------------------------------------------------

class _Claim:
    """The certificate's numbers, exactly, and the checks of one box."""

    def __init__(self, doc: dict):
        if doc.get("format") not in FORMATS:
            raise CertificateError(f"format {doc.get('format')!r} is not one of {FORMATS}")
        self.names = doc["variables"]
        n = len(self.names)
        chi = doc["chi"]
        if chi.get("kind") == "ball":
            self.radius2: Fraction | None = _q(chi["radius"]) ** 2
            r = _q(chi["radius"])
            self.lower, self.upper = [-r] * n, [r] * n
        elif chi.get("kind") == "box":
            self.radius2 = None
            self.lower, self.upper = [_q(v) for v in chi["lower"]], [_q(v) for v in chi["upper"]]
            if len(self.lower) != n or len(self.upper) != n:
                raise CertificateError("chi's bounds do not match the variables")
            if not all(a < 0 < b for a, b in zip(self.lower, self.upper)):
                raise CertificateError("chi does not contain the origin in its interior")
        else:
            raise CertificateError(f"chi kind {chi.get('kind')!r}")
        self.level, self.r_min2 = _q(doc["level"]), _q(doc["r_min"]) ** 2
        self.level_ball = _ball(self.level)
        if self.level <= 0:
            raise CertificateError("the level is not positive")
        self.V, self.F = doc["V"], doc["F"]
        self.smooth = smooth(self.V) and all(smooth(f) for f in self.F)
        if len(self.F) != n:
            raise CertificateError("F does not have one component per variable")
        # polynomial V and F: dV/dt and every gradient exactly, as polynomials (tight enclosures)
        pv, found = polynomial(self.V, n), [polynomial(f, n) for f in self.F]
        pf = [q for q in found if q is not None]
        self.poly: tuple[Poly, list[Poly], Poly, list[Poly]] | None = None
        if pv is not None and len(pf) == len(found):
            vdot: Poly = {}
            for i, fi in enumerate(pf):
                vdot = _padd(vdot, _pmul(_pdiff(pv, i), fi))
            self.poly = (pv, [_pdiff(pv, i) for i in range(n)], vdot, [_pdiff(vdot, i) for i in range(n)])
        # a polynomial V: its derivatives exactly, for the second-order forms and the core
        self.d: tuple | None = None
        if pv is not None and self.smooth:
            d1 = [_pdiff(pv, i) for i in range(n)]
            d2 = [[_pdiff(d1[i], j) for j in range(n)] for i in range(n)]
            d3 = [[[_pdiff(d2[i][j], k) for k in range(n)] for j in range(n)] for i in range(n)]
            self.d = (d1, d2, d3)
        table: dict = {}                                  # V and F as one DAG of shared subtrees
        self.Vn, self.Fn = intern(self.V, n, table), [intern(f, n, table) for f in self.F]
        self.core = _Core(doc["core"], pv, self) if doc.get("core") is not None else None

    def value(self, box: list[arb]) -> arb:
        return _run(self.Vn, box, _Balls, {})

    def field(self, box: list[arb]) -> list[arb]:
        memo: dict = {}
        return [_run(f, box, _Balls, memo) for f in self.Fn]

    def jets(self, box: list[arb]) -> tuple[Jet, list[Jet]]:
        """The jets of V and of each component of F on the box (one walk of the shared DAG)."""
        memo: dict = {}
        return _run(self.Vn, box, Jet, memo), [_run(f, box, Jet, memo) for f in self.Fn]

    def box(self, lo, hi) -> list[arb]:
        return [_ball(a).union(_ball(b)) for a, b in zip(lo, hi)]

    def off(self, lo, hi) -> bool:
        near2 = sum(min(max(Fraction(0), a), b) ** 2 for a, b in zip(lo, hi))
        return self.radius2 is not None and near2 > self.radius2

    def far2(self, lo, hi) -> Fraction:
        return sum((max(abs(a), abs(b)) ** 2 for a, b in zip(lo, hi)), Fraction(0))

    def above(self, lo, hi) -> bool:
        """``V > level`` on the box: the natural enclosure, else the mean-value form."""
        b = self.box(lo, hi)
        if self.value(b) > self.level_ball:
            return True
        if not self.smooth:
            return False
        c, dev = self.centre(lo, hi)
        if self.poly is not None:
            pv, grad, _, _ = self.poly
            if peval(pv, c) + sum((peval(g, b) * d for g, d in zip(grad, dev)), arb(0)) > self.level_ball:
                return True
        else:
            g = _run(self.Vn, b, Gradient, {}).g
            if self.value(c) + sum((gi * d for gi, d in zip(g, dev)), arb(0)) > self.level_ball:
                return True
        if self.d is None:
            return False
        d1, d2, _ = self.d
        grad_c = [peval(p, c) for p in d1]
        return bool(_second_order(self.value(c), grad_c, [[peval(p, b) for p in row] for row in d2], dev)
                    > self.level_ball)

    def vdot_hessian(self, b: list[arb], F: list[Jet] | None = None) -> list[list[arb]]:
        """The Hessian of ``dV/dt = sum_i V_i F_i`` on the box ``b``: ``sum_i V_ijk F_i +
        V_ij dF_i/dx_k + V_ik dF_i/dx_j + V_i d2F_i/dx_j dx_k`` (V's derivatives exact
        polynomials, F's from its second-order jets)."""
        assert self.d is not None
        d1, d2, d3 = self.d
        n = len(b)
        F = self.jets(b)[1] if F is None else F
        return [[sum((peval(d3[i][j][k], b) * F[i].v + peval(d2[i][j], b) * F[i].g[k] + peval(d2[i][k], b) * F[i].g[j]
                      + peval(d1[i], b) * F[i].h[j][k] for i in range(n)), arb(0)) for k in range(n)] for j in range(n)]

    def vdot_second_order(self, lo, hi, F_box: list[Jet] | None = None) -> arb:
        """``dV/dt`` on the box by the second-order Taylor form about its centre ``c``:
        ``q(c) + grad q(c) . d + d' H(box) d / 2``, with ``grad q_j = sum_i V_ij F_i + V_i
        dF_i/dx_j`` at the centre."""
        assert self.d is not None
        d1, d2, _ = self.d
        c, dev = self.centre(lo, hi)
        n = len(c)
        memo: dict = {}
        Fc = [_run(f, c, Gradient, memo) for f in self.Fn]
        V1, V2 = [peval(p, c) for p in d1], [[peval(p, c) for p in row] for row in d2]
        q = sum((V1[i] * Fc[i].v for i in range(n)), arb(0))
        grad = [sum((V2[i][j] * Fc[i].v + V1[i] * Fc[i].g[j] for i in range(n)), arb(0)) for j in range(n)]
        return _second_order(q, grad, self.vdot_hessian(self.box(lo, hi), F_box), dev)

    def centre(self, lo, hi) -> tuple[list[arb], list[arb]]:
        """The box's centre (exact) and the box minus it."""
        mid = [(a + b) / 2 for a, b in zip(lo, hi)]
        return [_ball(m) for m in mid], [_ball(a - m).union(_ball(b - m)) for a, b, m in zip(lo, hi, mid)]

    def vdot_below_zero(self, lo, hi) -> bool:
        """``dV/dt = grad V . F < 0`` on the box, computed here from V and F: the natural
        form, else the mean-value form about the centre with ``grad(dV/dt)_j = sum_i
        (hess V)_ij F_i + (grad V)_i dF_i/dx_j``."""
        if not self.smooth:
            raise CertificateError("dV/dt needs a differentiable V and F (no abs)")
        b = self.box(lo, hi)
        if self.poly is not None:
            _, _, vdot, vgrad = self.poly
            if peval(vdot, b) < 0:
                return True
            c, dev = self.centre(lo, hi)
            if peval(vdot, c) + sum((peval(g, b) * d for g, d in zip(vgrad, dev)), arb(0)) < 0:
                return True
            return bool(self.vdot_second_order(lo, hi) < 0)
        memo: dict = {}
        J, Fj = _run(self.Vn, b, Jet, {}), [_run(f, b, Gradient, memo) for f in self.Fn]
        n = len(b)
        if sum((J.g[i] * Fj[i].v for i in range(n)), arb(0)) < 0:
            return True
        c, dev = self.centre(lo, hi)
        Jc = _run(self.Vn, c, Gradient, {})
        at_c = sum((Jc.g[i] * f for i, f in enumerate(self.field(c))), arb(0))
        grad = [sum((J.h[i][j] * Fj[i].v + J.g[i] * Fj[i].g[j] for i in range(n)), arb(0)) for j in range(n)]
        if at_c + sum((gj * d for gj, d in zip(grad, dev)), arb(0)) < 0:
            return True
        return self.d is not None and bool(self.vdot_second_order(lo, hi) < 0)

    def decreasing(self, lo, hi) -> bool:
        if self.radius2 is not None and self.far2(lo, hi) > self.radius2:
            return False                                  # leaves the ball chi
        if not self.vdot_below_zero(lo, hi):
            return False
        if self.radius2 is None:                          # V > level on each face on chi's boundary
            for k in range(len(lo)):
                for side, bound in ((lo[k], self.lower[k]), (hi[k], self.upper[k])):
                    if side == bound:
                        flo, fhi = list(lo), list(hi)
                        flo[k] = fhi[k] = side
                        if not self.above(flo, fhi):
                            return False
        return True

    def in_core(self, lo, hi) -> bool:
        if self.far2(lo, hi) <= self.r_min2:
            return True
        c = self.core
        return c is not None and all(a >= cl and b <= cu for a, b, cl, cu in zip(lo, hi, c.lower, c.upper))

    def holds(self, reason: str, lo, hi) -> bool:
        if reason == "off":
            return self.off(lo, hi)
        if reason == "core":
            return self.in_core(lo, hi)
        if reason == "above":
            return self.above(lo, hi)
        return self.decreasing(lo, hi)

    def refine(self, lo, hi, depth: int) -> tuple[bool, int]:
        """Whether the box is discharged by any reason, halving it up to ``depth`` times."""
        if self.off(lo, hi) or self.in_core(lo, hi) or self.above(lo, hi) or self.decreasing(lo, hi):
            return True, 1
        return _halves(self.refine, lo, hi, depth)


def _second_order(q: arb, grad: list[arb], H: list[list[arb]], dev: list[arb]) -> arb:
    """``q + grad . d + d' H d / 2`` over the balls ``d`` (each square enclosed from 0 up)."""
    n = len(dev)
    out = q + sum((g * d for g, d in zip(grad, dev)), arb(0))
    for j in range(n):
        out = out + H[j][j] * _power(dev[j], 2) / 2
        for k in range(j + 1, n):
            out = out + (H[j][k] + H[k][j]) / 2 * dev[j] * dev[k]
    return out


def _fraction(v: arb) -> Fraction:
    """An exact arb (an endpoint) as a rational."""
    m, e = v.man_exp()
    return Fraction(int(m)) * (Fraction(2) ** int(e))


def _positive_definite(M: list[list[Fraction]]) -> bool:
    """Every pivot of the LDL' factorization of the symmetric ``M``, exactly, is > 0."""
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


class _Core:
    """The certificate's core: a box about the origin where the Hessian of ``dV/dt`` is
    negative definite on every box of its cover (see the module's docstring)."""

    def __init__(self, core: dict, pv: Poly | None, claim: _Claim):
        n = len(claim.names)
        if core.get("kind") != "hessian":
            raise CertificateError(f"core kind {core.get('kind')!r}")
        self.lower, self.upper = [_q(v) for v in core["lower"]], [_q(v) for v in core["upper"]]
        if len(self.lower) != n or len(self.upper) != n:
            raise CertificateError("the core's bounds do not match the variables")
        if not all(cl <= a < 0 < b <= cu for a, b, cl, cu in zip(self.lower, self.upper, claim.lower, claim.upper)):
            raise CertificateError("the core box does not hold the origin inside chi's bounds")
        if pv is None or claim.d is None:
            raise CertificateError("a Hessian core needs a polynomial V and a differentiable F")
        if any(sum(m) == 1 and c != 0 for m, c in pv.items()):
            raise CertificateError("grad V(0) is not 0: the core's Taylor form does not apply")
        zero = [arb(0)] * n
        if not all(f.is_zero() for f in claim.field(zero)):
            raise CertificateError("F(0) is not exactly 0: the origin is not an equilibrium")
        self.claim = claim
        self.tokens = core["cover"]

    def hessian_negative_definite(self, lo, hi) -> bool:
        H = self.claim.vdot_hessian(self.claim.box(lo, hi))
        n = len(H)
        if not all(h.is_finite() for row in H for h in row):
            return False
        bounds = [[(_fraction(h.lower()), _fraction(h.upper())) for h in row] for row in H]
        hull = [[(min(bounds[j][k][0], bounds[k][j][0]), max(bounds[j][k][1], bounds[k][j][1])) for k in range(n)]
                for j in range(n)]
        mid = [[(a + c) / 2 for a, c in row] for row in hull]
        s = max(sum((c - a) / 2 for a, c in row) for row in hull)
        return _positive_definite([[-mid[j][k] - (s if j == k else 0) for k in range(n)] for j in range(n)])

    def refine(self, lo, hi, depth: int) -> tuple[bool, int]:
        if self.hessian_negative_definite(lo, hi):
            return True, 1
        return _halves(self.refine, lo, hi, depth)


def _halves(refine, lo, hi, depth: int) -> tuple[bool, int]:
    """``refine`` on both halves of the box (split along its widest side), ``depth - 1`` deep."""
    if depth == 0:
        return False, 1
    k = max(range(len(lo)), key=lambda j: hi[j] - lo[j])
    mid = (lo[k] + hi[k]) / 2
    a, na = refine(lo, hi[:k] + [mid] + hi[k + 1:], depth - 1)
    if not a:
        return False, na
    b, nb = refine(lo[:k] + [mid] + lo[k + 1:], hi, depth - 1)
    return b, na + nb


def _leaves_of(tokens, lower, upper, leaves, what: str) -> tuple[list, str]:
    """The leaves ``(token, lo, hi)`` of a cover of ``[lower, upper]``, its boxes rebuilt
    from the tokens (so that they cover the box by construction), in the file's order; or
    the reason the token stream is no cover."""
    stack = [(list(lower), list(upper))]
    out: list[tuple] = []
    for tok in tokens:
        if not stack:
            return out, f"the {what} has more tokens than boxes"
        lo, hi = stack.pop()
        if isinstance(tok, list) and len(tok) == 3 and tok[0] == "s":
            k, mid = tok[1], _q(tok[2])
            if not isinstance(k, int) or not 0 <= k < len(lo) or not lo[k] < mid < hi[k]:
                return out, f"a split {tok!r} of the {what} does not cut its box"
            stack += [(lo, hi[:k] + [mid] + hi[k + 1:]), (lo[:k] + [mid] + lo[k + 1:], hi)]
            continue
        if tok not in leaves:
            return out, f"unknown token {tok!r} in the {what}"
        out.append((tok, lo, hi))
    if stack:
        return out, f"the {what} leaves {len(stack)} boxes unchecked"
    return out, ""


_WORK: tuple | None = None          # (holds, refine) for the worker processes (inherited by fork)


def _worker_signals() -> None:
    """A worker ends quietly when its pool ends it (the caller's handlers are not its own)."""
    import signal
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _confirm(chunk: list) -> tuple[int | None, int]:
    """The position in ``chunk`` of the first leaf not confirmed (None when all are), and
    the boxes checked: each leaf by its reason, else split up to ``REFINE_DEPTH`` times."""
    assert _WORK is not None
    holds, refine = _WORK
    checked = 0
    for i, (tok, lo, hi) in enumerate(chunk):
        checked += 1
        if holds(tok, lo, hi):
            continue
        ok, used = refine(lo, hi, REFINE_DEPTH)
        checked += used
        if not ok:
            return i, checked
    return None, checked


def _walk_cover(tokens, lower, upper, leaves, holds, refine, what: str, workers: int = 1) -> Verdict:
    """Rebuild the boxes of a cover of ``[lower, upper]`` from its tokens and confirm each
    leaf (``holds(token, lo, hi)``, else ``refine(lo, hi, REFINE_DEPTH)``), in ``workers``
    processes (forked: each holds the same claim) when there are many leaves."""
    global _WORK
    found, broken = _leaves_of(tokens, lower, upper, leaves, what)
    if broken:                                       # no cover: refused whatever its leaves say
        return Verdict(False, broken, len(found), 0)
    _WORK = (holds, refine)
    size = max(1, -(-len(found) // (4 * workers)))
    chunks = [found[i:i + size] for i in range(0, len(found), size)]
    if workers > 1 and len(found) > 2000:
        import multiprocessing
        pool = multiprocessing.get_context("fork").Pool(workers, initializer=_worker_signals)
        try:
            results = pool.map(_confirm, chunks)
            pool.close()
        finally:
            pool.terminate()
            pool.join()
    else:
        results = [_confirm(c) for c in chunks]
    checked = 0
    for start, (chunk, (bad, used)) in enumerate(zip(chunks, results)):
        checked += used
        if bad is not None:
            tok, lo, hi = chunk[bad]
            box = [f"[{float(a):.6g}, {float(b):.6g}]" for a, b in zip(lo, hi)]
            return Verdict(False, f"the box {' x '.join(box)} of the {what} is not {tok!r}: the claim fails there or "
                                  f"this checker cannot confirm it in {REFINE_DEPTH} halvings",
                           sum(len(c) for c in chunks[:start]) + bad + 1, checked)
    return Verdict(True, "", len(found), checked)


def check(doc: dict, workers: int | None = None) -> Verdict:
    """Re-check the certificate ``doc`` (the parsed file), in ``workers`` processes (the
    machine's cores by default)."""
    import os
    workers = workers if workers is not None else (os.cpu_count() or 1)
    try:
        claim = _Claim(doc)
        tokens = doc["cover"]
        core_tokens = claim.core.tokens if claim.core is not None else None
    except (KeyError, TypeError) as e:
        raise CertificateError(f"missing or malformed field: {e}") from e
    leaves = checked = 0
    if claim.core is not None:
        core = claim.core
        found = _walk_cover(core_tokens, core.lower, core.upper, CORE_LEAVES,
                            lambda tok, lo, hi: core.hessian_negative_definite(lo, hi), core.refine, "core's cover",
                            workers)
        if not found.accepted:
            return found
        leaves, checked = found.leaves, found.boxes_checked
    found = _walk_cover(tokens, claim.lower, claim.upper, LEAVES, claim.holds,
                        lambda lo, hi, depth: claim.refine(lo, hi, depth), "cover", workers)
    if not found.accepted:
        return Verdict(False, found.reason, leaves + found.leaves, checked + found.boxes_checked)
    leaves, checked = leaves + found.leaves, checked + found.boxes_checked
    x0 = doc.get("x0")
    note = "" if claim.core is None else "; the core's Hessian is negative definite on every box of its cover"
    if x0 is not None:
        v0 = claim.value([_ball(_q(v)) for v in x0])
        note += "; x0 lies in the certified sublevel set" if v0 < claim.level_ball else "; x0 is not shown inside"
    return Verdict(True, f"every box of the cover re-checked{note}", leaves, checked)


def check_file(path: Path) -> Verdict:
    """Re-check the certificate at ``path`` (a file, or a results folder holding
    ``verification/region_of_attraction.json``)."""
    from .errors import InputError
    from .files import read_input
    path = Path(path)
    if path.is_dir():
        path = path / "verification" / "region_of_attraction.json"
    try:
        doc = json.loads(read_input(path, what="certificate"))
    except InputError as e:                      # a FIFO, a folder or a device: never opened to read
        raise CertificateError(e.message) from None
    except ValueError as e:
        raise CertificateError(f"cannot be read as JSON: {e}") from e
    return check(doc)
