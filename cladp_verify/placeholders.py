"""``FILL IN`` markers: the comments ``cladp-verify init`` leaves on the keys a user must
still write (``Y = [...]   # FILL IN``). A scenario that holds one is refused by every
command that loads it (:func:`cladp_verify.scenario.load`), naming each marked key.

A marker is a TOML *comment* that begins with :data:`MARKER` (``# FILL IN``, ``#FILL IN:``).
Whether a ``#`` starts a comment is asked of the TOML reader itself, not guessed from the
text: the same words inside a string (``description = "... # FILL IN ..."``), in a later
part of another comment (``# see the notes # FILL IN``) or in a key are not markers. A
marker after a key on its line marks that key (after a table header: that table); a marker
on a line of its own marks the key on the line right below it, or else stands alone as a
note (named by its line).
"""
from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from typing import Any

MARKER = "FILL IN"
BUDGET = 10_000_000         # characters the TOML reader may read while markers are examined (~4 s)
_PROBE = "__cladp_verify_probe__"
_KEY = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\')'
_KEY_AT_START = re.compile(rf"^\s*({_KEY}(?:\s*\.\s*{_KEY})*)\s*=")
_CANDIDATE = re.compile(r"#[ \t]*" + re.escape(MARKER))


@dataclass(frozen=True)
class Placeholder:
    """One marker: the dotted ``key`` it marks (None for a note on a line of its own,
    above no key) and its 1-based ``line``."""

    key: str | None
    line: int
    examined: bool = True       # False: past the reading budget, counted as a marker unexamined

    def describe(self) -> str:
        if not self.examined:
            return f"a possible {MARKER} marker at line {self.line} (too many in the file to examine)"
        return f"{self.key} (line {self.line})" if self.key else f"a {MARKER} note at line {self.line}"


class _Exhausted(Exception):
    """The reading budget (:data:`BUDGET`) is spent."""


def find(text: str) -> list[Placeholder]:
    """Every ``FILL IN`` marker in the TOML ``text`` (which must parse), in file order."""
    if MARKER not in text:
        return []
    reader = _Reader(text)
    out: list[Placeholder] = []
    candidates = list(_CANDIDATE.finditer(text))
    for k, m in enumerate(candidates):
        try:
            hit = reader.marker_at(m.start())
        except _Exhausted:                  # a file made to be slow: what is left counts, unexamined
            return out + [Placeholder(None, reader.line_of(c.start()) + 1, examined=False) for c in candidates[k:]]
        if hit is not None:
            out.append(hit)
    return out


def unfilled(text: str, set_keys: list[str]) -> list[Placeholder]:
    """The markers of ``text`` whose key no ``--set`` key in ``set_keys`` gives a value
    (the key itself, or a table above it); notes always count."""
    def filled(key: str) -> bool:
        return any(key == k or key.startswith(k + ".") for k in set_keys)
    return [p for p in find(text) if p.key is None or not filled(p.key)]


class _Reader:
    """The TOML reader asked about one text: what it parses to, and what it parses to
    with one change (a ``#`` removed, a probe key inserted), within :data:`BUDGET`."""

    def __init__(self, text: str):
        self.text, self.lines, self.spent = text, text.split("\n"), 0
        self.base = tomllib.loads(text)
        self.starts = [0]
        for line in self.lines[:-1]:
            self.starts.append(self.starts[-1] + len(line) + 1)

    def line_of(self, pos: int) -> int:
        """The 0-based line of offset ``pos``."""
        return self.text.count("\n", 0, pos)

    def parses_to(self, text: str) -> dict[str, Any] | None:
        self.spent += len(text)
        if self.spent > BUDGET:
            raise _Exhausted
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError:
            return None

    def marker_at(self, pos: int) -> Placeholder | None:
        """The marker whose ``#`` is at ``pos``, or None when that ``#`` begins no comment."""
        if not self.starts_comment(pos):
            return None
        line = self.line_of(pos)
        return Placeholder(self.marked_key(line, pos), line + 1)

    def starts_comment(self, pos: int) -> bool:
        """Whether the ``#`` at ``pos``, followed by the marker, begins a TOML comment: the
        marker's words can change there without changing the data (not inside a string or
        a key), and the ``#`` cannot go (then the words would be TOML, not a comment)."""
        text = self.text
        at = text.index(MARKER, pos)
        if self.parses_to(text[:at] + MARKER.replace(" ", "_") + text[at + len(MARKER):]) != self.base:
            return False
        return self.parses_to(text[:pos] + " " + text[pos + 1:]) != self.base

    def probe_path(self, before: int) -> tuple[str, ...] | None:
        """The table a key inserted before line ``before`` (0-based) would land in, as
        its dotted path (array-of-tables elements by index); None when no statement can
        start there (inside a multi-line array, string or inline table)."""
        probed = self.parses_to("\n".join([*self.lines[:before], f"{_PROBE} = 0", *self.lines[before:]]))
        if probed is None:
            return None
        path = _where(probed, ())
        if path is None or _without_probe(probed, path) != self.base:
            return None
        return path

    def is_statement_start(self, line: int) -> bool:
        text = self.lines[line].strip()
        return bool(text) and not text.startswith("#") and self.probe_path(line) is not None

    def statement_key(self, start: int) -> str | None:
        """The dotted key of the statement that begins on line ``start`` (0-based): a
        table header's table, or the table of a key/value line joined with its key."""
        if self.lines[start].lstrip().startswith("["):
            path = self.probe_path(start + 1)           # a key right after a header lands in its table
            return ".".join(path) if path else None
        m = _KEY_AT_START.match(self.lines[start])
        table = self.probe_path(start)
        if m is None or table is None:
            return None
        key: Any = self.parses_to(f"{m.group(1)} = 0")
        parts: list[str] = []
        while isinstance(key, dict) and len(key) == 1:
            (k, key), = key.items()
            parts.append(k)
        return ".".join([*table, *parts]) if parts else None

    def marked_key(self, line: int, pos: int) -> str | None:
        """The key a marker at ``pos`` on ``line`` (0-based) marks: the statement it
        trails, or (on a line of its own) the statement on the next line; None for a note."""
        if self.lines[line][:pos - self.starts[line]].strip():
            start = next((s for s in range(line, -1, -1) if self.is_statement_start(s)), None)
            return self.statement_key(start) if start is not None else None
        nxt = line + 1
        return self.statement_key(nxt) if nxt < len(self.lines) and self.is_statement_start(nxt) else None


def _where(node: Any, path: tuple[str, ...]) -> tuple[str, ...] | None:
    if isinstance(node, dict):
        if _PROBE in node:
            return path
        for k, v in node.items():
            hit = _where(v, (*path, k))
            if hit is not None:
                return hit
    elif isinstance(node, list):
        for i, v in enumerate(node):
            hit = _where(v, (*path, str(i)))
            if hit is not None:
                return hit
    return None


def _without_probe(node: Any, path: tuple[str, ...]) -> Any:
    if not path:
        return {k: v for k, v in node.items() if k != _PROBE}
    head, rest = path[0], path[1:]
    if isinstance(node, list):
        return [_without_probe(v, rest) if str(i) == head else v for i, v in enumerate(node)]
    return {k: (_without_probe(v, rest) if k == head else v) for k, v in node.items()}
