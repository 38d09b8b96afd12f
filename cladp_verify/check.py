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


def _derivative(name: str, v: arb) -> arb:
    """d/dv of the unary function ``name`` at the ball ``v``."""
    table = {"sin": lambda: v.cos(), "cos": lambda: -v.sin(), "tan": lambda: 1 + v.tan() ** 2,
             "asin": lambda: 1 / (1 - v * v).sqrt(), "acos": lambda: -1 / (1 - v * v).sqrt(),
             "atan": lambda: 1 / (1 + v * v), "sinh": lambda: v.cosh(), "cosh": lambda: v.sinh(),
             "tanh": lambda: 1 - v.tanh() ** 2, "exp": lambda: v.exp(), "log": lambda: 1 / v,
             "sqrt": lambda: 1 / (2 * v.sqrt()), "abs": lambda: v.sgn()}
    return table[name]()


def evaluate(node, box: list[arb], grad: bool = False):
    """The enclosure of the tree ``node`` on ``box`` (a list of arb balls); with ``grad``,
    the pair (value, gradient) by forward-mode differentiation."""
    if not isinstance(node, list) or not node:
        raise CertificateError(f"not an expression: {node!r}")
    op, args = node[0], node[1:]
    if op in ("x", "q", "pi", "e"):
        return _leaf(op, args, box, grad)
    if op in ("+", "*"):
        return _nary(op, [evaluate(a, box, grad) for a in args], grad)
    if op in ("^", "pow"):
        return _power_node(op, args, box, grad)
    if op in _UNARY:
        if not grad:
            return _UNARY[op](evaluate(args[0], box))
        v, g = evaluate(args[0], box, True)
        d = _derivative(op, v)
        return _UNARY[op](v), [d * gi for gi in g]
    raise CertificateError(f"unknown operation {op!r}")


def _leaf(op, args, box, grad):
    n = len(box)
    if op == "x":
        i = args[0]
        if not isinstance(i, int) or not 0 <= i < n:
            raise CertificateError(f"no variable {i!r}")
        return (box[i], [arb(int(j == i)) for j in range(n)]) if grad else box[i]
    c = _ball(_q(args[0])) if op == "q" else (arb.pi() if op == "pi" else arb.const_e())
    return (c, [arb(0)] * n) if grad else c


def _nary(op, parts, grad):
    if not grad:
        out = parts[0]
        for p in parts[1:]:
            out = out + p if op == "+" else out * p
        return out
    v, g = parts[0]
    for pv, pg in parts[1:]:
        if op == "+":
            v, g = v + pv, [a + b for a, b in zip(g, pg)]
        else:
            v, g = v * pv, [a * pv + v * b for a, b in zip(g, pg)]
    return v, g


def _power_node(op, args, box, grad):
    if op == "pow":
        if grad:
            (b, gb), (e, ge) = evaluate(args[0], box, True), evaluate(args[1], box, True)
            val = (e * b.log()).exp()
            return val, [val * (ge_i * b.log() + e * gb_i / b) for gb_i, ge_i in zip(gb, ge)]
        return (evaluate(args[1], box) * evaluate(args[0], box).log()).exp()
    k = args[1]
    if not isinstance(k, int) or isinstance(k, bool):
        raise CertificateError(f"integer power expected, found {k!r}")
    if not grad:
        return _power(evaluate(args[0], box), k)
    v, g = evaluate(args[0], box, True)
    d = k * _power(v, k - 1) if k != 0 else arb(0)
    return _power(v, k), [d * gi for gi in g]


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
            self.radius2 = _q(chi["radius"]) ** 2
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
        if len(self.F) != n:
            raise CertificateError("F does not have one component per variable")

    def box(self, lo, hi) -> list[arb]:
        return [_ball(a).union(_ball(b)) for a, b in zip(lo, hi)]

    def off(self, lo, hi) -> bool:
        near2 = sum(min(max(Fraction(0), a), b) ** 2 for a, b in zip(lo, hi))
        return self.radius2 is not None and near2 > self.radius2

    def far2(self, lo, hi) -> Fraction:
        return sum(max(abs(a), abs(b)) ** 2 for a, b in zip(lo, hi))

    def above(self, lo, hi) -> bool:
        return bool(evaluate(self.V, self.box(lo, hi)) > self.level_ball)

    def decreasing(self, lo, hi) -> bool:
        if self.radius2 is not None and self.far2(lo, hi) > self.radius2:
            return False                                  # leaves the ball chi
        b = self.box(lo, hi)
        _, g = evaluate(self.V, b, grad=True)
        vdot = sum((gi * evaluate(fi, b) for gi, fi in zip(g, self.F)), arb(0))
        if not vdot < 0:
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
    path = Path(path)
    if path.is_dir():
        path = path / "verification" / "region_of_attraction.json"
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise CertificateError(f"{path}: cannot be read as JSON: {e}") from e
    return check(doc)
