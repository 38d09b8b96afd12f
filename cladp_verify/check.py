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
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction
from operator import methodcaller
from pathlib import Path

from flint import arb

FORMAT = "cladp-verify region-of-attraction certificate 1"
REFINE_DEPTH = 6
LEAVES = ("off", "core", "above", "decreasing")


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
    if n % 2 == 0:                                   # even power: enclose |v| first, then multiply
        a = abs(v)
        out = a
        for _ in range(n - 1):
            out = out * a
        return out
    out = v
    for _ in range(n - 1):
        out = out * v
    return out


def _walk(node, box: list[arb], arith):
    """The tree ``node`` on ``box`` in the arithmetic ``arith``: :class:`_Balls` (values)
    or :class:`Jet` (values with derivatives), one walk for both. ``arith.variable(box, i)``
    and ``arith.constant(c, n)`` make the leaves; ``arith.power(v, k)`` and
    ``arith.unary(v, name)`` act on a value (for :class:`Jet`, its methods called through
    the class); ``+`` and ``*`` are the values' own."""
    if not isinstance(node, list) or not node:
        raise CertificateError(f"not an expression: {node!r}")
    op, args = node[0], node[1:]
    if op == "x":
        return arith.variable(box, _index(args[0], len(box)))
    if op in ("q", "pi", "e"):
        return arith.constant(_constant(op, args), len(box))
    if op in ("+", "*"):
        parts = [_walk(a, box, arith) for a in args]
        out = parts[0]
        for q in parts[1:]:
            out = out + q if op == "+" else out * q
        return out
    if op == "pow":                                   # exp(e log b)
        exponent, base = _walk(args[1], box, arith), _walk(args[0], box, arith)
        return arith.unary(exponent * arith.unary(base, "log"), "exp")
    if op == "^":
        return arith.power(_walk(args[0], box, arith), _exponent(args[1]))
    if op in _UNARY:
        return arith.unary(_walk(args[0], box, arith), op)
    raise CertificateError(f"unknown operation {op!r}")


class _Balls:
    """The arithmetic of plain enclosures: a value is an arb ball."""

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
        h = [[self.h[i][j] * o.v + self.g[i] * o.g[j] + o.g[i] * self.g[j] + self.v * o.h[i][j] for j in range(n)]
             for i in range(n)]
        return Jet(self.v * o.v, [a * o.v + self.v * b for a, b in zip(self.g, o.g)], h)

    def apply(self, f: arb, d1: arb, d2: arb) -> Jet:
        """``phi(self)`` given ``phi``, ``phi'`` and ``phi''`` at ``self.v`` (the chain rule)."""
        n = len(self.g)
        return Jet(f, [d1 * a for a in self.g],
                   [[d1 * self.h[i][j] + d2 * self.g[i] * self.g[j] for j in range(n)] for i in range(n)])

    # the arithmetic that :func:`_walk` computes in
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
                term = term * _power(v, k)
        out = out + term
    return out


# ---- the cover -------------------------------------------------------------------------

class _Claim:
    """The certificate's numbers, exactly, and the checks of one box."""

    def __init__(self, doc: dict):
        if doc.get("format") != FORMAT:
            raise CertificateError(f"format {doc.get('format')!r} is not {FORMAT!r}")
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

    def box(self, lo, hi) -> list[arb]:
        return [_ball(a).union(_ball(b)) for a, b in zip(lo, hi)]

    def off(self, lo, hi) -> bool:
        near2 = sum(min(max(Fraction(0), a), b) ** 2 for a, b in zip(lo, hi))
        return self.radius2 is not None and near2 > self.radius2

    def far2(self, lo, hi) -> Fraction:
        return sum(max(abs(a), abs(b)) ** 2 for a, b in zip(lo, hi))

    def above(self, lo, hi) -> bool:
        """``V > level`` on the box: the natural enclosure, else the mean-value form."""
        b = self.box(lo, hi)
        if evaluate(self.V, b) > self.level_ball:
            return True
        if not self.smooth:
            return False
        c, dev = self.centre(lo, hi)
        if self.poly is not None:
            pv, grad, _, _ = self.poly
            return bool(peval(pv, c) + sum((peval(g, b) * d for g, d in zip(grad, dev)), arb(0)) > self.level_ball)
        g = jet(self.V, b).g
        return bool(evaluate(self.V, c) + sum((gi * d for gi, d in zip(g, dev)), arb(0)) > self.level_ball)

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
            return bool(peval(vdot, c) + sum((peval(g, b) * d for g, d in zip(vgrad, dev)), arb(0)) < 0)
        J, Fj = jet(self.V, b), [jet(f, b) for f in self.F]
        n = len(b)
        if sum((J.g[i] * Fj[i].v for i in range(n)), arb(0)) < 0:
            return True
        c, dev = self.centre(lo, hi)
        Jc = jet(self.V, c)
        at_c = sum((Jc.g[i] * evaluate(self.F[i], c) for i in range(n)), arb(0))
        grad = [sum((J.h[i][j] * Fj[i].v + J.g[i] * Fj[i].g[j] for i in range(n)), arb(0)) for j in range(n)]
        return bool(at_c + sum((gj * d for gj, d in zip(grad, dev)), arb(0)) < 0)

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

    def holds(self, reason: str, lo, hi) -> bool:
        if reason == "off":
            return self.off(lo, hi)
        if reason == "core":
            return self.far2(lo, hi) <= self.r_min2
        if reason == "above":
            return self.above(lo, hi)
        return self.decreasing(lo, hi)

    def refine(self, lo, hi, depth: int) -> tuple[bool, int]:
        """Whether the box is discharged by any reason, halving it up to ``depth`` times."""
        if self.off(lo, hi) or self.far2(lo, hi) <= self.r_min2 or self.above(lo, hi) or self.decreasing(lo, hi):
            return True, 1
        if depth == 0:
            return False, 1
        k = max(range(len(lo)), key=lambda j: hi[j] - lo[j])
        mid = (lo[k] + hi[k]) / 2
        a, na = self.refine(lo, hi[:k] + [mid] + hi[k + 1:], depth - 1)
        if not a:
            return False, na
        b, nb = self.refine(lo[:k] + [mid] + lo[k + 1:], hi, depth - 1)
        return b, na + nb


def check(doc: dict) -> Verdict:
    """Re-check the certificate ``doc`` (the parsed file)."""
    try:
        claim = _Claim(doc)
        tokens = doc["cover"]
    except (KeyError, TypeError) as e:
        raise CertificateError(f"missing or malformed field: {e}") from e
    stack = [(list(claim.lower), list(claim.upper))]
    leaves = checked = 0
    for tok in tokens:
        if not stack:
            return Verdict(False, "the cover has more tokens than boxes", leaves, checked)
        lo, hi = stack.pop()
        if isinstance(tok, list) and len(tok) == 3 and tok[0] == "s":
            k, mid = tok[1], _q(tok[2])
            if not isinstance(k, int) or not 0 <= k < len(lo) or not lo[k] < mid < hi[k]:
                return Verdict(False, f"a split {tok!r} does not cut its box", leaves, checked)
            stack += [(lo, hi[:k] + [mid] + hi[k + 1:]), (lo[:k] + [mid] + lo[k + 1:], hi)]
            continue
        if tok not in LEAVES:
            return Verdict(False, f"unknown token {tok!r}", leaves, checked)
        leaves += 1
        checked += 1
        if claim.holds(tok, lo, hi):
            continue
        ok, used = claim.refine(lo, hi, REFINE_DEPTH)
        checked += used
        if not ok:
            box = [f"[{float(a):.6g}, {float(b):.6g}]" for a, b in zip(lo, hi)]
            return Verdict(False, f"the box {' x '.join(box)} is not {tok!r}: the claim fails there or this "
                                  f"checker cannot confirm it in {REFINE_DEPTH} halvings", leaves, checked)
    if stack:
        return Verdict(False, f"the cover leaves {len(stack)} boxes of chi unchecked", leaves, checked)
    x0 = doc.get("x0")
    note = ""
    if x0 is not None:
        v0 = evaluate(claim.V, [_ball(_q(v)) for v in x0])
        note = "; x0 lies in the certified sublevel set" if v0 < claim.level_ball else "; x0 is not shown inside"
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
