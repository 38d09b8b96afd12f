"""What the toolkit may write where, and how: nothing of a user's is ever replaced.

Every file is written beside its target and renamed into place (:func:`atomic_path`), so a
killed process never leaves half a file; a target that is a folder, a FIFO or a device is
refused (:func:`output_file`). A folder the toolkit writes whole carries the marker
:data:`MARKER`; only such a folder (or an empty or absent one) may be replaced
(:func:`claim`, :func:`fresh_folder`), and a file beside results folders only when it is the
toolkit's own (:func:`claim_file`).
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``, so a
    killed process never leaves a half-written file. A ``path`` that is a folder, a FIFO or
    a device is refused (:func:`output_file`), never replaced by a file."""
    path = output_file(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)          # mkstemp makes 0600; results are ordinary files
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text(path: str | Path, text: str) -> Path:
    """Atomically write UTF-8 text."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


MARKER = ".cladp-verify"          # in every folder the toolkit writes whole: it may replace that folder
# what the toolkit's own files start with, for folders written before the marker existed
_SIGNATURES = {"index.html": b"<title>cladp-verify", "summary.md": b"| scenario | verdict | gates |",
               "history.jsonl": b'{"time": ', "plotly.min.js": b"/**\n* plotly.js v"}


def mark(folder: str | Path, kind: str) -> None:
    """Write the marker that says ``folder`` is a ``kind`` folder of cladp-verify
    (``results``, ``sweep``), so that a later run may replace or rewrite it."""
    from . import __version__
    write_text(Path(folder) / MARKER, json.dumps({"written_by": "cladp-verify", "kind": kind,
                                                  "version": __version__}) + "\n")


def _ours(folder: Path) -> bool:
    """Whether ``folder`` was written by cladp-verify: its marker, or (an older folder) a
    ``results.json`` or ``sweep.json`` with the toolkit's keys."""
    if (folder / MARKER).is_file():
        return True
    for name, keys in (("results.json", ("scenario", "status", "settings")), ("sweep.json", ("spec",))):
        try:
            d = json.loads((folder / name).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(d, dict) and all(k in d for k in keys):
            return True
    return False


def claim(out: str | Path, key: str = "--out") -> Path:
    """``out`` as an absolute path, when it may become (or be replaced by) a folder of the
    toolkit: absent, empty, or marked as written by cladp-verify (:func:`mark`). Anything
    else is an :class:`InputError` and nothing is touched: a results folder never replaces
    a folder that holds the user's files."""
    from .errors import InputError
    out = Path(out).absolute()
    if not out.exists() and not out.is_symlink():
        return out
    if not out.is_dir():
        raise InputError("the output folder is an existing file", file=str(out), key=key)
    try:
        empty = next(out.iterdir(), None) is None
    except OSError as e:
        raise InputError(f"the output folder cannot be read ({e.strerror})", file=str(out), key=key) from None
    if not empty and not _ours(out):
        raise InputError("the folder holds files that cladp-verify did not write (it has no .cladp-verify "
                         "marker), so it is not replaced; give a new or empty folder", file=str(out), key=key)
    return out


def claim_file(path: str | Path, key: str) -> Path:
    """``path`` as an absolute path, when the toolkit may write a file of its own choosing
    there (``index.html``, ``summary.md``, ``history.jsonl``, ``plotly.min.js`` beside the
    results folders): absent, or a file the toolkit wrote (it starts as the toolkit's do).
    A file of the user's there is an :class:`InputError`, and nothing is touched."""
    from .errors import InputError
    path = output_file(path, key)
    if path.exists():
        try:
            with path.open("rb") as f:
                head = f.read(4096)
        except OSError as e:
            raise InputError(f"cannot be read ({e.strerror})", file=str(path), key=key) from None
        if _SIGNATURES.get(path.name, b"\0") not in head:
            raise InputError("a file that cladp-verify did not write is in the way; move it, or give another "
                             "folder", file=str(path), key=key)
    return path


def output_file(path: str | Path, key: str | None = None) -> Path:
    """``path`` as an absolute path, when a file may be written there: a folder, a FIFO,
    a device or a socket is an :class:`InputError` (a FIFO is not replaced by a file, nor
    written into)."""
    import stat

    from .errors import InputError
    path = Path(path).absolute()
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return path
    except OSError as e:
        raise InputError(f"cannot be written ({e.strerror})", file=str(path), key=key) from None
    if stat.S_ISDIR(mode):
        raise InputError("is an existing folder; give the file to write", file=str(path), key=key)
    if not stat.S_ISREG(mode):
        raise InputError("is not a regular file (a FIFO, device or socket); give an ordinary file",
                         file=str(path), key=key)
    return path


@contextlib.contextmanager
def fresh_folder(out: str | Path):
    """Yield a new, empty folder beside ``out`` (with the toolkit's marker); on success it
    replaces ``out`` whole, so a results folder holds one run's files or the earlier run's,
    never a mix. ``out`` must be absent, empty or the toolkit's (:func:`claim`). A kill
    leaves at most a hidden ``.<name>.partial-*`` folder beside it, which says what it is."""
    out = claim(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)              # mkdtemp makes 0700; a results folder is an ordinary folder
    try:
        mark(tmp, "results")
        yield tmp
        claim(out)                             # still ours: nobody put their files there meanwhile
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def check_writable(out: str | Path) -> None:
    """Raise :class:`InputError` before a run when ``out`` cannot become a results folder
    (a file, a folder of someone else's files, or not writable); nothing is touched."""
    from .errors import InputError
    out = claim(out)
    parent = out if out.exists() else next((p for p in out.parents if p.exists()), Path("."))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"the output folder cannot be written ({parent} is not writable)", file=str(out),
                         key="--out")
