"""Compile source-code FMUs with the system C compiler, cached by content hash.

An FMU (a ``.fmu`` archive or an unzipped folder) that has sources but no binary for this
platform is extracted into the cache, its C sources are compiled against the FMI headers
that fmpy ships, and the shared library is put where fmpy looks for it. The cache key is
the SHA-256 of the FMU's content, so the second load of the same FMU costs one hash.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import shlex
import shutil
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path

import fmpy
from fmpy.model_description import read_model_description

from ..errors import BuildError, FMUError

HEADERS = Path(fmpy.__file__).parent / "c-code"
MAX_ENTRIES = 20_000          # members of an FMU archive
MAX_UNPACKED = 2 ** 30        # bytes an FMU archive may unpack to (or an FMU folder may hold)
MAX_ARCHIVE = 2 ** 30         # bytes of a .fmu archive
MAX_DESCRIPTION = 64 * 2 ** 20  # bytes of a modelDescription.xml
_SUFFIX = {"linux": ".so", "darwin": ".dylib", "windows": ".dll"}[fmpy.system]


def cache_root() -> Path:
    """Folder of compiled FMUs: the toolkit's cache (:func:`cladp_verify.files.cache_root`)."""
    from ..files import cache_root
    return cache_root()


def checked_fmu(path: str | Path) -> list[Path] | None:
    """Refuse an FMU that cannot be read safely, before a byte of it is read whole: a
    ``.fmu`` that is not a regular file of at most :data:`MAX_ARCHIVE` bytes, an archive
    whose entries declare more than :data:`MAX_ENTRIES` members or :data:`MAX_UNPACKED`
    bytes (or a model description over :data:`MAX_DESCRIPTION`), a folder holding a
    symbolic link, a FIFO, a device or a socket, or more than :data:`MAX_UNPACKED` bytes.
    Returns the folder's files (None for an archive)."""
    from ..files import input_file, input_tree, special_kind
    path = Path(path)
    try:
        kind = special_kind(path.stat().st_mode)
    except FileNotFoundError:
        raise FMUError("FMU file not found", file=str(path)) from None
    except OSError as e:
        raise FMUError(f"the FMU cannot be read ({e.strerror})", file=str(path)) from None
    if kind == "a folder":
        files = input_tree(path, what="the FMU folder", limit=MAX_UNPACKED, error=FMUError, max_entries=MAX_ENTRIES)
        md = path / "modelDescription.xml"
        if md.is_file() and md.stat().st_size > MAX_DESCRIPTION:
            raise FMUError(f"modelDescription.xml has {md.stat().st_size} bytes, more than the limit of "
                           f"{MAX_DESCRIPTION}", file=str(path))
        return files
    if kind is not None:
        raise FMUError(f"the FMU is {kind}, neither a regular file nor a folder (an FMU is a .fmu archive or an "
                       "unzipped folder)", file=str(path))
    input_file(path, what="FMU archive", limit=MAX_ARCHIVE, error=FMUError)
    try:
        with zipfile.ZipFile(path) as z:
            _check_members(z.infolist(), path)
    except (zipfile.BadZipFile, OSError) as e:
        raise FMUError(f"not a valid FMU archive ({e})", file=str(path)) from None
    return None


def _check_members(members: list[zipfile.ZipInfo], archive: Path) -> None:
    """The limits on an archive's entries, from the sizes they declare."""
    if len(members) > MAX_ENTRIES:
        raise FMUError(f"the archive has {len(members)} entries, more than the limit of {MAX_ENTRIES}",
                       file=str(archive))
    total = sum(m.file_size for m in members)
    if total > MAX_UNPACKED:
        raise FMUError(f"the archive unpacks to {total / 2**30:.2f} GiB, more than the limit of "
                       f"{MAX_UNPACKED / 2**30:.0f} GiB", file=str(archive))
    for m in members:
        if m.filename == "modelDescription.xml" and m.file_size > MAX_DESCRIPTION:
            raise FMUError(f"modelDescription.xml unpacks to {m.file_size} bytes, more than the limit of "
                           f"{MAX_DESCRIPTION}", file=str(archive))


def content_hash(path: Path) -> str:
    """SHA-256 over an FMU archive's bytes, or over a folder's relative paths and bytes
    (checked first, :func:`checked_fmu`; read in blocks, never whole)."""
    h = hashlib.sha256()
    files = checked_fmu(path)
    for f in files if files is not None else [Path(path)]:
        if files is not None:
            h.update(f.relative_to(Path(path).absolute()).as_posix().encode() + b"\0")
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(2 ** 20), b""):
                h.update(block)
    return h.hexdigest()


def safe_extract(archive: Path, target: Path) -> None:
    """Extract ``archive`` into ``target``, refusing members that would land outside it."""
    try:
        with zipfile.ZipFile(archive) as z:
            root = target.resolve()
            members = z.infolist()
            _check_members(members, archive)
            for member in members:
                dest = (target / member.filename).resolve()
                if not dest.is_relative_to(root):
                    raise FMUError(f"archive member {member.filename!r} would be written outside "
                                   "the extraction folder", file=str(archive))
            z.extractall(target)
    except zipfile.BadZipFile as e:
        raise FMUError(f"not a valid FMU archive ({e})", file=str(archive)) from None


def binary_dir(fmi_version: str) -> str:
    """Platform folder name of the FMI version (``linux64`` / ``x86_64-linux``)."""
    return fmpy.platform if fmi_version.startswith("2") else fmpy.platform_tuple


def _identifiers(md) -> list[str]:
    ids = []
    for kind in (md.modelExchange, md.coSimulation):
        if kind is not None and kind.modelIdentifier not in ids:
            ids.append(kind.modelIdentifier)
    return ids


def _source_files(md, unzipdir: Path, identifier: str) -> tuple[list[str], list[str]]:
    """C sources and preprocessor definitions for one model identifier."""
    if md.buildConfigurations:
        for bc in md.buildConfigurations:
            if bc.modelIdentifier == identifier:
                files, defs = [], []
                for sfs in bc.sourceFileSets:
                    files += sfs.sourceFiles
                    defs += [f"{d.name}={d.value}" if d.value else d.name for d in sfs.preprocessorDefinitions]
                return files, defs
    for kind in (md.modelExchange, md.coSimulation):
        listed = getattr(kind, "sourceFiles", None) if kind is not None else None
        if kind is not None and kind.modelIdentifier == identifier and listed:
            return list(listed), []
    sources = unzipdir / "sources"
    return (sorted(p.name for p in sources.glob("*.c")) if sources.is_dir() else []), []


def compile_binaries(unzipdir: Path, md, compiler: str | None = None) -> list[Path]:
    """Compile the shared library of every model identifier of an extracted FMU.

    Raises :class:`BuildError` with the full command and the compiler's output on failure.
    """
    cc = compiler or os.environ.get("CC", "cc")
    out_dir = unzipdir / "binaries" / binary_dir(md.fmiVersion)
    out_dir.mkdir(parents=True, exist_ok=True)
    sources = unzipdir / "sources"
    built = []
    for identifier in _identifiers(md):
        files, defs = _source_files(md, unzipdir, identifier)
        if not files:
            raise BuildError("the FMU has neither a binary for this platform nor C sources",
                             file=str(unzipdir))
        out = out_dir / (identifier + _SUFFIX)
        flags = ["-fPIC", "-O2", "-ffp-contract=off", "-fvisibility=default", f"-I{sources}", f"-I{HEADERS}",
                 *[f"-D{d}" for d in defs]]
        other = [f for f in files if not f.endswith((".c", ".h"))]
        if other:
            raise BuildError(f"the source file {other[0]!r} is not C: only C sources (.c) are compiled",
                             file=str(unzipdir))
        c_files = [str(_inside(sources, f)) for f in files if f.endswith(".c")]
        cmd = [cc, "-shared", *flags, *c_files, "-o", str(out), "-lm"]
        _check_sources(cmd, flags, c_files, sources, unzipdir)
        proc = _compiler(cmd, sources, unzipdir)
        if proc.returncode != 0:
            raise BuildError(f"compilation failed: {shlex.join(cmd)}\n{_own_lines(proc.stderr or proc.stdout, sources)}",
                             file=str(unzipdir))
        built.append(out)
    return built


def _compiler(cmd: list[str], sources: Path, origin: Path) -> subprocess.CompletedProcess:
    """Run the compiler in ``sources`` with no input, for at most 300 s and (on Linux) 2 GiB
    of address space, set with ``prlimit`` right after it starts (``preexec_fn`` is not safe
    with threads, as in a Dask worker)."""
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                text=True, errors="replace", cwd=sources)
    except FileNotFoundError:
        raise BuildError(f"C compiler {cmd[0]!r} not found (set CC)", file=str(origin)) from None
    try:
        import resource
        resource.prlimit(proc.pid, resource.RLIMIT_AS, (MAX_COMPILER_MEMORY, MAX_COMPILER_MEMORY))
    except (ImportError, AttributeError, OSError, ValueError):
        pass                                       # no prlimit here (or it already ended): the time limit holds
    try:
        out, err = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise BuildError("the compiler ran for more than 300 s on the FMU's sources and was stopped",
                         file=str(origin)) from None
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


MAX_COMPILER_MEMORY = 2 * 2 ** 30
_HEADER = re.compile(r"^\.+ (.+)$")                  # a line of `cc -H`: dots (the depth), then the file
_LOCATION = re.compile(r"^(?:In file included from |\s+from )?(?P<file>[^:\s][^:]*):(?:\d+[:,]| In | At )")
_ASM_FILE = re.compile(r"\.(?:incbin|include|macro|irpc?|altmacro)\b", re.IGNORECASE)
_EMBED = re.compile(rb"(?:#|%:)[ \t]*(?:/\*.*?\*/[ \t]*)*embed\b|__has_embed", re.DOTALL)
_INCLUDE = re.compile(rb"^[ \t]*(?:#|%:)[ \t]*include(?:_next)?[ \t]*[<\"]([^>\"\n]*)[>\"]", re.MULTILINE)


def _check_sources(cmd: list[str], flags: list[str], c_files: list[str], sources: Path, origin: Path) -> None:
    """Compile nothing but the FMU's own files (``cmd`` is the build's command, of
    ``flags`` and ``c_files``). First the text: an ``#include`` by absolute path or with
    ``..`` (``/dev/zero`` would never end) and ``#embed`` are refused. Then each C file is
    compiled to assembly once with ``-H``, which lists every file the preprocessor read,
    and any file outside ``sources``, fmpy's FMI headers and the compiler's system include
    folders is refused (``<../../etc/x>`` through a system folder, a macro that expands to a
    path, an FMU header that includes one); so is assembly that reads a file (``.incbin``
    in an ``asm`` statement). Nothing of an outside file is printed: compiler messages keep
    only lines about the FMU's files."""
    cc = cmd[0]
    roots = (sources.resolve(), HEADERS.resolve(), *_system_include_dirs(cc))
    for f in sorted(p for p in sources.rglob("*") if p.is_file()):
        text = f.read_bytes().replace(b"\\\n", b"").replace(b"\\\r\n", b"")
        if _EMBED.search(text):
            raise BuildError(f"{f.relative_to(sources)} uses #embed or __has_embed, which the build "
                             "refuses (only the FMU's own sources and system headers are compiled)", file=str(origin))
        for m in _INCLUDE.finditer(text):
            name = m.group(1).decode(errors="replace")
            if name.startswith(("/", "\\")) or ".." in re.split(r"[/\\]", name):
                raise BuildError(f"{f.relative_to(sources)} includes {name!r}, by an absolute path or with '..'; "
                                 "only the FMU's own files and system headers are compiled", file=str(origin))
    for c in c_files:
        proc = _compiler([cc, *flags, "-O0", "-S", "-H", "-o", "-", c], sources, origin)   # -O0: fast, keeps every asm
        for line in proc.stderr.splitlines():
            h = _HEADER.match(line)
            if h and not any((sources / h.group(1)).resolve().is_relative_to(r) for r in roots):
                raise BuildError(f"{Path(c).relative_to(sources.resolve())} includes {h.group(1)!r}, a file outside "
                                 "the FMU's sources and the compiler's system headers; only the FMU's own files are "
                                 "compiled", file=str(origin))
        if proc.returncode != 0:
            raise BuildError(f"compilation failed: {shlex.join(cmd)}\n"
                             f"{_own_lines(proc.stderr, sources)}", file=str(origin))
        if _ASM_FILE.search(proc.stdout):
            raise BuildError(f"{Path(c).relative_to(sources.resolve())} has an asm statement with an assembler "
                             "directive that reads a file or defines macros (.incbin, .include, .macro, ...); "
                             "the build refuses it", file=str(origin))


def _own_lines(output: str, sources: Path) -> str:
    """The compiler's messages about the FMU's own files (``file:line: ...`` inside
    ``sources``) and the tools' own lines (``cc1:``, the linker); source excerpts and
    messages about any other file are left out, so no line of an outside file is shown."""
    root, kept, dropped = sources.resolve(), [], 0
    for line in output.split("Multiple include guards may be useful for:")[0].splitlines():
        m = _LOCATION.match(line)
        if m and (sources / m.group("file").strip()).resolve().is_relative_to(root) or re.match(
                r"^(?:cc1\w*|collect2|\S*ld|clang|gcc|cc): ", line) and not m:
            kept.append(line)
        elif line.strip() and not _HEADER.match(line) and not re.match(r"^\s*\d*\s*\|", line):
            dropped += 1                           # not counted: source excerpts (` 12 | ...`) and -H lines
    if dropped:
        kept.append(f"({dropped} line(s) about files other than the FMU's left out)")
    return "\n".join(kept).strip()


@functools.lru_cache(maxsize=8)
def _system_include_dirs(cc: str) -> tuple[Path, ...]:
    """The folders ``cc`` searches for ``#include <...>`` by default (``cc -E -v``)."""
    try:
        proc = subprocess.run([cc, "-E", "-v", "-x", "c", "-", "-o", os.devnull], input="", capture_output=True,
                              text=True, timeout=60)
    except (FileNotFoundError, subprocess.TimeoutExpired):
        return ()
    dirs, inside = [], False
    for line in proc.stderr.splitlines():
        if line.startswith("#include <...> search starts here"):
            inside = True
        elif line.startswith("End of search list"):
            break
        elif inside and line.startswith(" "):
            dirs.append(Path(line.strip().removesuffix(" (framework directory)")).resolve())
    return tuple(dirs)


def _inside(sources: Path, name: str) -> Path:
    """The source file ``name`` of the FMU, which must lie inside its ``sources`` folder
    (a model description naming ``/etc/...`` or ``../x.c`` is refused, not compiled in)."""
    f = (sources / name).resolve()
    if not f.is_relative_to(sources.resolve()) or not f.is_file():
        raise BuildError(f"the source file {name!r} is not a file inside the FMU's sources", file=str(sources.parent))
    return f


def has_binary(unzipdir: Path, md) -> bool:
    bdir = unzipdir / "binaries" / binary_dir(md.fmiVersion)
    return all((bdir / (i + _SUFFIX)).is_file() for i in _identifiers(md))


def prepare(path: str | Path) -> tuple[Path, bool]:
    """Return an unzipped folder of ``path`` with a binary for this platform.

    FMUs that already carry a binary are extracted once into the cache; source-only FMUs
    are compiled there. Returns ``(folder, compiled_now)``.
    """
    path = Path(path)
    checked_fmu(path)                   # before it is hashed, copied or extracted
    key = build_key(path)
    target = cache_root() / "fmus" / key
    _clean_stale(target.parent)
    if (target / ".complete").is_file():
        if _intact(target):
            return target, False
        shutil.rmtree(target, ignore_errors=True)          # a damaged entry: rebuilt below
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=key[:12] + ".", dir=target.parent))
    try:
        if path.is_dir():
            shutil.copytree(path, tmp, dirs_exist_ok=True)
        else:
            safe_extract(path, tmp)
        md = read_model_description_checked(tmp, path)
        compiled = False
        if not has_binary(tmp, md):
            try:
                compile_binaries(tmp, md)
            except BuildError as e:                   # named by the FMU the user gave, not the cache folder
                raise BuildError(e.message, file=str(path)) from None
            compiled = True
        (tmp / ".complete").write_text(json.dumps({"origin": str(path), "binaries": _binaries_hash(tmp)}))
        try:
            tmp.rename(target)
        except OSError:          # another process finished first: use its copy
            shutil.rmtree(tmp, ignore_errors=True)
        return target, compiled
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


STALE_SECONDS = 3600


def build_key(path: Path) -> str:
    """The cache key: the FMU's content and every other input of a build (the compiler,
    the FMI headers' fmpy version, the toolkit's version)."""
    from .. import __version__
    h = hashlib.sha256(content_hash(path).encode())
    h.update(f"\0{os.environ.get('CC', 'cc')}\0{fmpy.__version__}\0{__version__}".encode())
    return h.hexdigest()


def _binaries_hash(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted((folder / "binaries").rglob("*")) if (folder / "binaries").is_dir() else []:
        if f.is_file():
            h.update(f.relative_to(folder).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def _intact(target: Path) -> bool:
    """Whether a cache entry's binaries are those it was completed with."""
    try:
        return json.loads((target / ".complete").read_text()).get("binaries") == _binaries_hash(target)
    except (ValueError, OSError):
        return False


def _clean_stale(root: Path) -> None:
    """Remove the temporary folders of builds killed more than an hour ago."""
    if not root.is_dir():
        return
    now = time.time()
    for p in root.iterdir():
        if "." in p.name and p.is_dir() and not (p / ".complete").exists():
            try:
                if now - p.stat().st_mtime > STALE_SECONDS:
                    shutil.rmtree(p, ignore_errors=True)
            except OSError:
                pass


def read_model_description_checked(fmu: Path, origin: Path):
    """Read and validate the model description of an unzipped folder or a ``.fmu``
    archive (read in place, nothing extracted); any problem is an :class:`FMUError`."""
    fmu = Path(fmu)
    if fmu.is_dir():
        if not (fmu / "modelDescription.xml").is_file():
            raise FMUError("no modelDescription.xml in the FMU", file=str(origin))
        from ..files import input_file
        input_file(fmu / "modelDescription.xml", what="modelDescription.xml", limit=MAX_DESCRIPTION, error=FMUError)
    else:
        try:
            checked_fmu(fmu)
        except FMUError as e:
            raise FMUError(e.message, file=str(origin), key=e.key) from None
        try:
            with zipfile.ZipFile(fmu) as z:
                if "modelDescription.xml" not in z.namelist():
                    raise FMUError("no modelDescription.xml in the FMU", file=str(origin))
        except (zipfile.BadZipFile, OSError) as e:
            raise FMUError(f"not a valid FMU archive ({e})", file=str(origin)) from None
    version = _fmi_version(fmu, origin)
    if version not in ("2.0", "3.0"):
        raise FMUError(f"FMI version {version} is not supported (2.0 and 3.0 are)", file=str(origin))
    try:
        md = read_model_description(str(fmu), validate=True)
    except Exception as e:  # fmpy raises plain Exceptions with the validation messages
        raise FMUError(f"invalid model description: {e}".replace("\n", " "), file=str(origin)) from None
    if md.fmiVersion not in ("2.0", "3.0"):
        raise FMUError(f"FMI version {md.fmiVersion} is not supported (2.0 and 3.0 are)", file=str(origin))
    _check_identifiers(md, origin)
    return md


_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,199}")


def _check_identifiers(md, origin: Path) -> None:
    """Every ``modelIdentifier`` (Model Exchange, Co-Simulation, Scheduled Execution and
    the build configurations) must be a C identifier, as FMI requires: it names the shared
    library and its functions, so ``../x`` or ``/abs`` would load or write a library
    outside the FMU. Checked before anything is compiled or loaded."""
    kinds = [("ModelExchange", md.modelExchange), ("CoSimulation", md.coSimulation),
             ("ScheduledExecution", getattr(md, "scheduledExecution", None))]
    found = [(f"{tag}.modelIdentifier", kind.modelIdentifier) for tag, kind in kinds if kind is not None]
    found += [("BuildConfiguration.modelIdentifier", bc.modelIdentifier) for bc in md.buildConfigurations or []]
    for key, ident in found:
        if not isinstance(ident, str) or not _IDENTIFIER.fullmatch(ident):
            raise FMUError(f"modelIdentifier {ident!r} is not a plain name (FMI requires a C identifier: "
                           "letters, digits and _, at most 200 characters); the FMU is not loaded",
                           file=str(origin), key=key)


def _fmi_version(fmu: Path, origin: Path) -> str | None:
    """The ``fmiVersion`` attribute of the model description, read before validation."""
    import xml.etree.ElementTree as ET
    try:
        if fmu.is_dir():
            root = ET.parse(fmu / "modelDescription.xml").getroot()
        else:
            with zipfile.ZipFile(fmu) as z:
                root = ET.fromstring(z.read("modelDescription.xml"))
    except ET.ParseError as e:
        raise FMUError(f"modelDescription.xml is not well-formed XML ({e})", file=str(origin)) from None
    return root.get("fmiVersion")


def build_fmu(path: str | Path, out: str | Path | None = None) -> Path:
    """Compile a source FMU and write a ``.fmu`` archive that carries the binary."""
    path = Path(path)
    folder, _ = prepare(path)
    from ..files import atomic_path
    out = Path(out) if out else path.with_name(path.stem + ".binary.fmu" if path.suffix == ".fmu" else path.name + ".fmu")
    if not out.parent.is_dir():
        raise FMUError(f"cannot write the FMU (no folder {out.parent})", file=str(out))
    try:
        with atomic_path(out) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for f in sorted(p for p in folder.rglob("*") if p.is_file() and p.name != ".complete"):
                z.write(f, f.relative_to(folder).as_posix())
    except OSError as e:
        raise FMUError(f"cannot write the FMU ({e.strerror})", file=str(out)) from None
    return out


KERNEL_FLAGS = ("-shared", "-fPIC", "-O2", "-ffp-contract=off")   # IEEE operations as written, on every target


def compile_library(make_source, key: str, name: str) -> Path:
    """A shared library built from generated C source, cached under ``kernels/`` by
    ``key`` (with the compiler and flags folded in): compiled once per machine, then
    loaded from the cache. ``make_source`` is called only on a cache miss. Several
    processes may compile the same key at once: each writes its own temporary file and
    renames it into place, which is atomic, so a reader never sees a partial library."""
    cc = os.environ.get("CC", "cc")
    h = hashlib.sha256(f"{key}\0{cc}\0{' '.join(KERNEL_FLAGS)}".encode()).hexdigest()
    folder = cache_root() / "kernels"
    lib = folder / f"{name}-{h[:32]}{_SUFFIX}"
    if lib.is_file():
        return lib
    folder.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=h[:12] + ".", dir=folder))
    try:
        src = tmp / f"{name}.c"
        src.write_text(make_source())
        out = tmp / lib.name
        cmd = [cc, *KERNEL_FLAGS, str(src), "-o", str(out), "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except FileNotFoundError:
            raise BuildError(f"C compiler {cc!r} not found (set CC, or controller.kernel = \"numpy\")") from None
        if proc.returncode != 0:
            raise BuildError(f"compilation of the controller kernel failed: {shlex.join(cmd)}\n"
                             f"{(proc.stderr or proc.stdout).strip()}")
        shutil.copy2(src, tmp / "keep.c")
        os.replace(tmp / "keep.c", folder / f"{name}-{h[:32]}.c")     # kept beside it, for reading
        os.replace(out, lib)
        return lib
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
