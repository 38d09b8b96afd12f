"""Text from an FMU (names, descriptions, log messages) made safe to show.

An FMU's strings are the FMU author's: an ESC sequence in a variable name or a log message
would move the cursor, retitle the terminal or hide lines when printed, and a newline in a
name would start a new line of a table or a comment. :func:`printable` is the one place
they are neutralised: every control character (C0, DEL, C1) and every invisible bidirectional
override becomes a visible ``\\xNN`` / ``\\uNNNN`` escape. Printed lines, ``summary.md``,
the HTML pages (before their own HTML escaping) and the comments of generated TOML pass
FMU text through it.
"""
from __future__ import annotations

import re

# C0 controls, DEL, C1 controls; the bidi embeddings, overrides and isolates (text shown reordered)
_UNSAFE = re.compile("[\x00-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069\u2028\u2029\ufeff]")


def _escape(m: re.Match[str]) -> str:
    c = ord(m.group())
    return f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}"


def printable(text: object, keep_newlines: bool = False) -> str:
    """``str(text)`` with every control character written as a visible escape (``ESC`` is
    ``\\x1b``, a newline ``\\x0a`` unless ``keep_newlines``); other text is unchanged."""
    s = str(text)
    if keep_newlines:
        return "\n".join(_UNSAFE.sub(_escape, line) for line in s.split("\n"))
    return _UNSAFE.sub(_escape, s)
