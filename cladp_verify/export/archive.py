"""What the exported FMUs and SSP files share: the archive written beside its target and
moved into place, the FMU built from its model description and C sources (with a binary
for this platform), the GUID, the model description from its variables
(``templates/export_fmi{2,3}.xml.j2``) and the constants written as C."""
from __future__ import annotations

import hashlib
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..errors import InputError


def write_zip(out, members: list, what: str) -> Path:
    """The archive ``out`` of ``(name, bytes or str or file)`` members, written beside it
    and moved into place, so a failed write leaves no partial file."""
    from ..files import atomic_path
    out = Path(out)
    try:
        with atomic_path(out) as part, zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            for name, data in members:
                if isinstance(data, (bytes, str)):
                    z.writestr(name, data)
                else:
                    z.write(data, name)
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


def c_array(name: str, values) -> str:
    """``static const double name[] = {...};`` with every value exact (``repr``), at least
    one entry (C has no empty arrays)."""
    vals = [float(v) for v in values]
    text = ", ".join(c_double(v) for v in vals) if vals else "0.0"
    return f"static const double {name}[{max(len(vals), 1)}] = {{{text}}};"


def c_double(v: float) -> str:
    """A double as C source, exact: ``repr`` (shortest round trip), ``INFINITY`` for inf."""
    v = float(v)
    if v != v:
        return "NAN"
    if v in (float("inf"), float("-inf")):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    return repr(v)


@dataclass(frozen=True)
class Variable:
    """One variable of an exported FMU: a row of its model description and, through
    ``block``, of the value references its C is compiled with (:func:`c_value_references`),
    so that a value reference is written in one place. Float (Real) variables take value
    references 1, 2, ... in the order given (0 is time); Integer ones follow them in FMI
    3.0 (value references are unique across types) and start again at 1 in FMI 2.0."""

    name: str
    causality: str                  # "input", "output" or "parameter"
    variability: str                # "continuous", "discrete" or "fixed"
    start: float | None = None
    description: str | None = None
    feedthrough: bool | None = None  # an output: depends on the inputs (True), on none (False), unsaid (None)
    integer: bool = False
    block: str = ""                 # the C block it belongs to: VR_<BLOCK> is the first one's value reference


def numbered(fmi: int, variables: list[Variable]) -> list[dict]:
    """The rows of ``variables``, Float ones first, each with its ``vr`` in FMI ``fmi`` and
    its 1-based ``index`` among the model description's ScalarVariables (FMI 2.0)."""
    reals = [v for v in variables if not v.integer]
    ints = [v for v in variables if v.integer]
    first_int = len(reals) + 1 if fmi == 3 else 1
    rows = [dict(vars(v), index=i + 1, vr=i + 1) for i, v in enumerate(reals)]
    return rows + [dict(vars(v), index=len(reals) + j + 1, vr=first_int + j) for j, v in enumerate(ints)]


def c_value_references(fmi: int, variables: list[Variable]) -> str:
    """The value references of ``variables`` as the C ``#define`` lines of ``templates/model.h``:
    ``VR_<BLOCK>`` the first value reference of each block (whose rows must be
    consecutive), ``N_FLOAT`` (time and the Float variables), ``N_INT`` and ``VR_INT0``."""
    rows = numbered(fmi, variables)
    firsts: dict[str, int] = {}
    for k, r in enumerate(rows):
        if r["block"] and r["block"] not in firsts:
            firsts[r["block"]] = r["vr"]
        elif r["block"] and rows[k - 1]["block"] != r["block"]:
            raise ValueError(f"the rows of block {r['block']!r} are not consecutive")
    n_int = sum(r["integer"] for r in rows)
    return "\n".join(["/* value references, generated from the model description's rows (export.archive) */",
                      *[f"#define VR_{b.upper()} {vr}" for b, vr in firsts.items()],
                      f"#define N_FLOAT {len(rows) - n_int + 1}", f"#define N_INT {n_int}",
                      f"#define VR_INT0 {len(rows) - n_int + 1 if fmi == 3 else 1}", ""])


def fmu_files(fmi: int, variables: list[Variable], model_source: list[str], *, identifier: str, token: str,
              me: bool, **description) -> dict[str, bytes]:
    """The files of an exported FMU: its model description (:func:`model_description`) and
    its one C file, the generated value references and flags, ``templates/model.h``, the
    FMU's own ``model_source`` (ending with ``controller.c`` or ``policy.c``) and the FMI
    ``fmi`` layer (``templates/layer.c`` with ``fmi2.c`` or ``fmi3.c``), from the same rows
    and flags. Both exported FMUs can save, restore and serialize their FMU state (the
    layer's)."""
    from ..kernel import template
    flags = [f'#define CV_GUID "{token}"', f"#define MODEL_ME {int(me)}"]
    source = "\n".join([*flags, c_value_references(fmi, variables), template("model.h"), *model_source,
                        template("layer.c"), template(f"fmi{fmi}.c")])
    files = {"modelDescription.xml": model_description(fmi, variables, identifier=identifier, token=token, me=me,
                                                       **description).encode(),
             f"sources/{identifier}.c": source.encode()}
    if fmi == 3:
        files["sources/buildDescription.xml"] = build_description(identifier)
    return files


def model_description(fmi: int, variables: list[Variable], *, identifier: str, model_name: str, token: str,
                      description: str, tag: str, annotation: dict, me: bool, step: float | None = None,
                      stop: float | None = None) -> str:
    """The ``modelDescription.xml`` of an exported FMU (``templates/export_fmi{2,3}.xml.j2``):
    Co-Simulation, with Model Exchange when ``me``; with ``step`` a fixed communication
    step (and ``DefaultExperiment``); the toolkit's record (``tag`` with the attributes
    ``annotation``) in the vendor annotation."""
    import jinja2
    rows = numbered(fmi, variables)
    inputs = [r for r in rows if r["causality"] == "input"]
    d = dict(variables=rows, identifier=identifier, model_name=model_name, token=token, description=description,
             tool=f"cladp-verify {__version__}", tag=tag, annotation=annotation, me=me, step=step, stop=stop,
             input_indices=" ".join(str(r["index"]) for r in inputs),
             input_vrs=" ".join(str(r["vr"]) for r in inputs))
    env = jinja2.Environment(loader=jinja2.PackageLoader("cladp_verify", "templates"), keep_trailing_newline=True,
                             undefined=jinja2.StrictUndefined)
    return env.get_template(f"export_fmi{fmi}.xml.j2").render(d=d)


def overrides_note(scn) -> str:
    """``", with the overrides a=1, b=2"`` for a scenario loaded with ``--set`` items, else
    ``""``: an exported FMU's description names what it was built from, not only the file."""
    return f", with the overrides {', '.join(scn.overrides)}" if scn.overrides else ""


def overrides_annotation(scn) -> dict[str, str]:
    """``{"overrides": "[...]"}`` (JSON) for the vendor annotation when the scenario had overrides."""
    import json
    return {"overrides": json.dumps(list(scn.overrides))} if scn.overrides else {}
