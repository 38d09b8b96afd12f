"""What the exported FMUs and SSP files share: the archive written beside its target and
moved into place, the FMU built from its model description and C sources (with a binary
for this platform), the GUID and the model-description rows."""
from __future__ import annotations

import hashlib
import shutil
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from .. import __version__
from ..errors import InputError


def write_zip(out, members: list, what: str) -> Path:
    """The archive ``out`` of ``(name, bytes or str or file)`` members, written beside it
    and moved into place, so a failed write leaves no partial file."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        part = out.with_name(out.name + ".part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            for name, data in members:
                if isinstance(data, (bytes, str)):
                    z.writestr(name, data)
                else:
                    z.write(data, name)
        shutil.move(part, out)
    except OSError as e:
        raise InputError(f"cannot write the {what} ({e.strerror})", file=str(out)) from None
    return out


def build_fmu(files: dict[str, bytes], out) -> Path:
    """The FMU ``out`` of ``files`` (``modelDescription.xml`` and ``sources/...``), with its
    binary compiled for this platform (the FMUs' compiler and flags, :mod:`..fmu.build`)."""
    from ..fmu import build
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "fmu"
        for name, data in files.items():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            (folder / name).write_bytes(data)
        md = build.read_model_description_checked(folder, Path(out))
        build.compile_binaries(folder, md)
        return write_zip(out, [(f.relative_to(folder).as_posix(), f)
                               for f in sorted(p for p in folder.rglob("*") if p.is_file())], "FMU")


def build_description(identifier: str) -> bytes:
    """``sources/buildDescription.xml`` of an FMI 3.0 FMU whose one C file is ``identifier.c``."""
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{identifier}">\n    <SourceFileSet language="C99">\n'
            f'      <SourceFile name="{identifier}.c"/>\n    </SourceFileSet>\n  </BuildConfiguration>\n'
            "</fmiBuildDescription>\n").encode()


def guid(*parts: str) -> str:
    """A GUID that changes with what the FMU was made from (and the toolkit's version)."""
    h = hashlib.sha256("\0".join([*parts, __version__]).encode()).hexdigest()
    return "{" + str(uuid.UUID(h[:32])) + "}"


def scalar(name: str, vr: int, attrs: str, inner: str, description: str | None = None, fmi: int = 2) -> str:
    """One variable of a model description: an FMI 2.0 ``ScalarVariable`` whose ``inner``
    is the type element (``<Real start="1"/>``), or, with ``fmi=3``, the FMI 3.0 element
    ``inner`` names (``Float64``) with ``attrs`` and ``start``."""
    desc = f" description={quoteattr(description)}" if description else ""
    if fmi == 3:
        return f"    <{inner} name={quoteattr(name)} valueReference=\"{vr}\" {attrs}{desc}/>"
    return f'    <ScalarVariable name={quoteattr(name)} valueReference="{vr}" {attrs}{desc}>{inner}</ScalarVariable>'


def c_array(name: str, values, kind: str = "double") -> str:
    """``static const double name[] = {...};`` with every value exact (``repr``), at least
    one entry (C has no empty arrays)."""
    vals = [float(v) for v in values]
    text = ", ".join(c_double(v) for v in vals) if vals else "0.0"
    return f"static const {kind} {name}[{max(len(vals), 1)}] = {{{text}}};"


def c_double(v: float) -> str:
    """A double as C source, exact: ``repr`` (shortest round trip), ``INFINITY`` for inf."""
    v = float(v)
    if v != v:
        return "NAN"
    if v in (float("inf"), float("-inf")):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    return repr(v)
