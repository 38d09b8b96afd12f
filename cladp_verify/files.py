"""What the toolkit may read and write where, and how: nothing of a user's is ever replaced,
and nothing it reads can hang it.

Every file a user names (a scenario, an SSV parameter file, an FMU, a results folder's
files) is read through :func:`read_input` or checked by :func:`input_file` /
:func:`input_tree` first: a folder, a FIFO, a device or a socket where a file is expected
is refused in one line, as is a file larger than the limit of its kind, before a byte is
read (a FIFO is opened without blocking, so it cannot hang the check).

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
import stat
import tempfile
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .errors import InputError

MAX_INPUT_BYTES = 100 * 2 ** 20     # a text or JSON file a user gives (a scenario, an SSV file, a certificate)
# a FIFO opens without waiting for a writer, a terminal is not made the controlling one
_READ_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0)


def cache_root() -> Path:
    """The toolkit's cache: ``$CLADP_VERIFY_CACHE`` or ``~/.cache/cladp-verify`` (compiled
    FMUs and kernels, report parts, LQR solutions), each entry keyed by what it is made of."""
    env = os.environ.get("CLADP_VERIFY_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "cladp-verify"


def special_kind(mode: int) -> str | None:
    """What a file that is not a regular file is (``a folder``, ``a FIFO``, ...), or None."""
    for test, name in ((stat.S_ISREG, None), (stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _not_regular(path: Path, kind: str, what: str, key: str | None, error: type[InputError] | None):
    from .errors import InputError
    return (error or InputError)(f"{what} is {kind}, not a regular file", file=str(path), key=key)


def input_file(path: str | Path, key: str | None = None, what: str = "file", limit: int | None = None,
               error: type[InputError] | None = None) -> Path:
    """``path`` (made absolute) when it is an existing regular file (a symbolic link is
    followed) of at most ``limit`` bytes, for a library that opens it itself; a folder, a
    FIFO, a device or a socket is refused, as is a missing file (an :class:`InputError`, or
    ``error``, naming ``path`` and ``key``)."""
    from .errors import InputError
    path = Path(path).absolute()
    err = error or InputError
    try:
        st = path.stat()
    except FileNotFoundError:
        raise err(f"{what} not found", file=str(path), key=key) from None
    except OSError as e:
        raise err(f"{what} cannot be read ({e.strerror})", file=str(path), key=key) from None
    kind = special_kind(st.st_mode)
    if kind is not None:
        raise _not_regular(path, kind, what, key, error)
    if limit is not None and st.st_size > limit:
        raise err(f"{what} has {st.st_size} bytes, more than the limit of {limit}", file=str(path), key=key)
    return path


def read_input(path: str | Path, key: str | None = None, what: str = "file", limit: int = MAX_INPUT_BYTES,
               error: type[InputError] | None = None) -> bytes:
    """The bytes of the regular file ``path``, refused as :func:`input_file` refuses. The
    file is opened without blocking and checked on the open descriptor, so a FIFO (or a
    file swapped for one) cannot hang the read, and no more than ``limit`` bytes are read."""
    from .errors import InputError
    path = Path(path).absolute()
    err = error or InputError
    try:
        fd = os.open(path, _READ_FLAGS)
    except FileNotFoundError:
        raise err(f"{what} not found", file=str(path), key=key) from None
    except OSError as e:                           # a socket cannot be opened; a folder on some systems
        input_file(path, key, what, error=error)   # says what it is
        raise err(f"{what} cannot be read ({e.strerror})", file=str(path), key=key) from None
    st = os.fstat(fd)
    kind = special_kind(st.st_mode)
    if kind is not None:
        os.close(fd)
        raise _not_regular(path, kind, what, key, error)
    with os.fdopen(fd, "rb") as f:
        if st.st_size > limit:
            raise err(f"{what} has {st.st_size} bytes, more than the limit of {limit}", file=str(path), key=key)
        try:
            data = f.read(limit + 1)
        except OSError as e:
            raise err(f"{what} cannot be read ({e.strerror})", file=str(path), key=key) from None
    if len(data) > limit:                          # it grew while it was read
        raise err(f"{what} has more than the limit of {limit} bytes", file=str(path), key=key)
    return data


def input_tree(folder: str | Path, key: str | None = None, what: str = "folder", limit: int | None = None,
               error: type[InputError] | None = None, max_entries: int | None = None) -> list[Path]:
    """The regular files under ``folder`` (sorted), when it holds nothing else: a symbolic
    link, a FIFO, a device or a socket anywhere in it is refused (it would be followed,
    block or be read without end when the folder is copied or hashed), as are files of
    more than ``limit`` bytes together and more than ``max_entries`` files and folders."""
    from .errors import InputError
    folder = Path(folder).absolute()
    err = error or InputError
    files, total = [], 0

    def unreadable(e: OSError) -> None:
        raise err(f"{what} cannot be read ({e.strerror})", file=str(folder), key=key)
    entries = 0
    for root, dirs, names in os.walk(folder, onerror=unreadable):
        entries += len(dirs) + len(names)
        if max_entries is not None and entries > max_entries:
            raise err(f"{what} holds more than the limit of {max_entries} files and folders", file=str(folder),
                      key=key)
        for name in sorted(dirs) + sorted(names):
            p = Path(root) / name
            st = p.lstat()
            if stat.S_ISLNK(st.st_mode):
                raise err(f"{what} contains a symbolic link ({p.relative_to(folder)}); copy the files themselves",
                          file=str(folder), key=key)
            kind = special_kind(st.st_mode)
            if kind == "a folder":
                continue
            if kind is not None:
                raise err(f"{what} contains {kind} ({p.relative_to(folder)}); it holds only files and folders",
                          file=str(folder), key=key)
            files.append(p)
            total += st.st_size
            if limit is not None and total > limit:
                raise err(f"{what} holds more than the limit of {limit} bytes", file=str(folder), key=key)
    return sorted(files)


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
    if (folder / MARKER).is_file():            # is_file: a FIFO named so is not a marker
        return True
    from .errors import InputError
    for name, keys in (("results.json", ("scenario", "status", "settings")), ("sweep.json", ("spec",))):
        if not (folder / name).exists():
            continue
        try:
            d = json.loads(read_input(folder / name))
        except (InputError, ValueError):       # a FIFO or a folder of that name is not the toolkit's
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
    path = output_file(path, key)               # a folder, a FIFO or a device there is refused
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
