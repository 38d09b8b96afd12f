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

    def describe(self) -> str:
        return f"{self.key} (line {self.line})" if self.key else f"a {MARKER} note at line {self.line}"


def find(text: str) -> list[Placeholder]:
    """Every ``FILL IN`` marker in the TOML ``text`` (which must parse), in file order."""
    if MARKER not in text:
        return []
    base = tomllib.loads(text)
    lines = text.split("\n")
    starts = _line_starts(lines)
    out = []
    for m in _CANDIDATE.finditer(text):
        if _starts_comment(text, m.start(), base):
            line = text.count("\n", 0, m.start())                  # 0-based
            out.append(Placeholder(_marked_key(lines, line, starts[line], m.start(), base), line + 1))
    return out


def unfilled(text: str, set_keys: list[str]) -> list[Placeholder]:
    """The markers of ``text`` whose key no ``--set`` key in ``set_keys`` gives a value
    (the key itself, or a table above it); notes always count."""
    def filled(key: str) -> bool:
        return any(key == k or key.startswith(k + ".") for k in set_keys)
    return [p for p in find(text) if p.key is None or not filled(p.key)]


def _line_starts(lines: list[str]) -> list[int]:
    starts, pos = [], 0
    for line in lines:
        starts.append(pos)
        pos += len(line) + 1
    return starts


def _parses_to(text: str) -> dict[str, Any] | None:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return None


def _starts_comment(text: str, pos: int, base: dict[str, Any]) -> bool:
    """Whether the ``#`` at ``pos``, followed by the marker, begins a TOML comment: the
    marker's words can change there without changing the data (not inside a string or a
    key), and the ``#`` cannot go (then the words would be TOML, not a comment)."""
    at = text.index(MARKER, pos)
    if _parses_to(text[:at] + MARKER.replace(" ", "_") + text[at + len(MARKER):]) != base:
        return False
    return _parses_to(text[:pos] + " " + text[pos + 1:]) != base


def _probe_path(lines: list[str], before: int, base: dict[str, Any]) -> tuple[str, ...] | None:
    """The table a key inserted before line ``before`` (0-based) would land in, as its
    dotted path (array-of-tables elements by index); None when no statement can start
    there (inside a multi-line array, string or inline table)."""
    probed = _parses_to("\n".join([*lines[:before], f"{_PROBE} = 0", *lines[before:]]))
    if probed is None:
        return None
    path = _where(probed, ())
    if path is None or _without_probe(probed, path) != base:
        return None
    return path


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


def _statement_key(lines: list[str], start: int, base: dict[str, Any]) -> str | None:
    """The dotted key of the statement that begins on line ``start`` (0-based): a table
    header's table, or the table of a key/value line joined with its key."""
    if lines[start].lstrip().startswith("["):
        path = _probe_path(lines, start + 1, base)           # a key right after a header lands in its table
        return ".".join(path) if path else None
    m = _KEY_AT_START.match(lines[start])
    table = _probe_path(lines, start, base)
    if m is None or table is None:
        return None
    key: Any = _parses_to(f"{m.group(1)} = 0")
    parts: list[str] = []
    while isinstance(key, dict) and len(key) == 1:
        (k, key), = key.items()
        parts.append(k)
    return ".".join([*table, *parts]) if parts else None


def _marked_key(lines: list[str], line: int, line_start: int, pos: int, base: dict[str, Any]) -> str | None:
    """The key a marker at ``pos`` on ``line`` (0-based) marks: the statement it trails,
    or (on a line of its own) the statement on the next line; None for a note."""
    if lines[line][:pos - line_start].strip():
        for start in range(line, -1, -1):                    # up to where the statement begins
            if lines[start].strip() and not lines[start].lstrip().startswith("#") and \
                    _probe_path(lines, start, base) is not None:
                return _statement_key(lines, start, base)
        return None
    nxt = line + 1
    if nxt < len(lines) and lines[nxt].strip() and not lines[nxt].lstrip().startswith("#") and \
            _probe_path(lines, nxt, base) is not None:
        return _statement_key(lines, nxt, base)
    return None
