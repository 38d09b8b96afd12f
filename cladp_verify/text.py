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


class PrintableStream:
    """A text stream that writes through :func:`printable` (newlines and tabs kept) to
    ``raw``: the CLI's stdout and stderr while a command runs, so that no FMU name or
    message it prints reaches the terminal as a control sequence. Everything else
    (``fileno``, ``isatty``, ``encoding``, ...) is ``raw``'s; ``raw`` is for output of the
    toolkit's own that needs control characters (a progress bar's carriage returns)."""

    def __init__(self, raw):
        self.raw = raw

    def write(self, s: str) -> int:
        self.raw.write(printable(s, keep_newlines=True).replace("\\x09", "\t"))
        return len(s)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def __getattr__(self, name: str):
        return getattr(self.raw, name)


def raw_stream(stream):
    """The stream under a :class:`PrintableStream` (or ``stream`` itself)."""
    return getattr(stream, "raw", stream) if isinstance(stream, PrintableStream) else stream
