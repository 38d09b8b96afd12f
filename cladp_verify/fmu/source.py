"""Source-code FMUs of the shipped plants, generated from a model folder.

A model folder (``fmus/src/<name>/``) holds ``model.toml`` (variables, start values, FMI
version), ``model.c`` (the equations, one function) and ``readme.md``. :func:`pack` turns
it, with the shared FMI layer in ``fmus/src/common``, into a source-only ``.fmu``: the
model description and ``config.h`` are rendered from ``model.toml``, so the value
references in the XML and in the C code cannot disagree. The archive is byte-for-byte
reproducible (fixed timestamps, a token derived from the content).
"""
from __future__ import annotations

import hashlib
import tomllib
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import jinja2

from .. import __version__

COMMON = ("model.h", "layer.h")
LAYER = {"2.0": "fmi2.c", "3.0": "fmi3.c"}
_ZIP_DATE = (2024, 1, 1, 0, 0, 0)
_env = jinja2.Environment(loader=jinja2.PackageLoader("cladp_verify.fmu", "templates"),
                          autoescape=jinja2.select_autoescape(["xml.j2"]),
                          keep_trailing_newline=True, trim_blocks=False)


@dataclass
class _Var:
    name: str
    vr: int
    index: int
    offset: int
    causality: str
    variability: str
    description: str = ""
    initial: str | None = None
    start: object = None
    derivative: int | None = None
    unit: str | None = None
    size: int = 1


@dataclass
class _Layout:
    variables: list[_Var] = field(default_factory=list)
    start_values: list[float] = field(default_factory=lambda: [0.0])
    p_index: list[tuple[str, int]] = field(default_factory=list)

    def add(self, size: int, start, **kw) -> _Var:
        v = _Var(vr=len(self.variables) + 1, index=len(self.variables) + 1,
                 offset=len(self.start_values), size=size, **kw)
        starts = start if isinstance(start, list) else [0.0 if start is None else start] * size
        self.start_values.extend(float(s) for s in starts)
        self.variables.append(v)
        return v


def _fmt(value) -> str | None:
    if value is None:
        return None
    if isinstance(value, list):
        return " ".join(repr(float(v)) for v in value)
    return repr(float(value))


def render(model_dir: str | Path) -> dict[str, bytes]:
    """Render the files of the source FMU for one model folder.

    Returns a mapping from archive path to content.
    """
    model_dir = Path(model_dir)
    common = model_dir.parent / "common"
    m = tomllib.loads((model_dir / "model.toml").read_text())
    version = m["fmi_version"]
    model_c = (model_dir / "model.c").read_bytes()
    digest = hashlib.sha256((model_dir / "model.toml").read_bytes() + model_c).hexdigest()
    token = "{" + str(uuid.UUID(digest[:32])) + "}"

    lay = _Layout()
    states = [lay.add(1, s["start"], name=s["name"], causality="output", variability="continuous",
                      initial=s.get("initial", "exact"), unit=s.get("unit"), description=s.get("description", ""))
              for s in m["states"]]
    x_off = states[0].offset
    derivs = [lay.add(1, None, name=f"der({s.name})", causality="local", variability="continuous",
                      initial="calculated" if version == "2.0" else None, derivative=s.vr,
                      unit=None, description=f"time derivative of {s.name}")
              for s in states]
    u_vars = [lay.add(1, u["start"], name=u["name"], causality="input", variability="continuous",
                      unit=u.get("unit"), description=u.get("description", ""))
              for u in m["inputs"]]
    p_off = len(lay.start_values)
    for p in m.get("parameters", []):
        v = lay.add(1, p["start"], name=p["name"], causality="parameter", variability="fixed",
                    initial="exact", unit=p.get("unit"), description=p.get("description", ""))
        lay.p_index.append((v.name, v.offset - p_off))
    for p in m.get("array_parameters", []):
        if version != "3.0":
            raise ValueError(f"{model_dir}: array parameters need FMI 3.0")
        v = lay.add(len(p["start"]), list(p["start"]), name=p["name"], causality="parameter",
                    variability="fixed", initial="exact", description=p.get("description", ""))
        lay.p_index.append((v.name, v.offset - p_off))
    x_start = []                    # a state with initial = "calculated" starts from the parameter <name>_start
    for s in m["states"]:
        if s.get("initial") == "calculated":
            v = lay.add(1, s["start"], name=f"{s['name']}_start", causality="parameter", variability="fixed",
                        initial="exact", unit=s.get("unit"), description=f"initial value of {s['name']}")
            lay.p_index.append((v.name, v.offset - p_off))
            x_start.append(v.offset)
        else:
            x_start.append(-1)
    np_ = len(lay.start_values) - p_off
    y_off = -1
    if "state_array_output" in m:
        y = m["state_array_output"]
        v = lay.add(len(states), None, name=y["name"], causality="output", variability="continuous",
                    initial="calculated", description=y.get("description", ""))
        y_off = v.offset
    _set_starts(lay)

    units = sorted({v.unit for v in lay.variables if v.unit})
    sources = [LAYER[version], "model.c"]
    ctx = dict(m=_Meta(m), token=token, tool=f"cladp-verify {__version__}", variables=lay.variables,
               units=units, sources=sources, nx=len(states), nu=len(u_vars), np=np_,
               nv=len(lay.start_values), x_off=x_off, dx_off=derivs[0].offset,
               u_off=u_vars[0].offset if u_vars else p_off, p_off=p_off, y_off=y_off,
               p_index=lay.p_index or [("none", 0)],
               start_values=[repr(s) for s in lay.start_values], x_start=x_start,
               kinds=m.get("kinds", ["ME", "CS"]), nz=int(m.get("event_indicators", 0)),
               time_events=int(bool(m.get("time_events", False))))
    if (ctx["nz"] or ctx["time_events"]) and version != "2.0":
        raise ValueError(f"{model_dir}: events are supported in FMI 2.0 models only")
    xml = _env.get_template("fmi2.xml.j2" if version == "2.0" else "fmi3.xml.j2").render(**ctx)
    files = {
        "modelDescription.xml": xml.encode(),
        "sources/config.h": _env.get_template("config.h.j2").render(**ctx).encode(),
        "sources/model.c": model_c,
        f"sources/{LAYER[version]}": (common / LAYER[version]).read_bytes(),
        "documentation/readme.md": (model_dir / "readme.md").read_bytes(),
    }
    for name in COMMON:
        files[f"sources/{name}"] = (common / name).read_bytes()
    if version == "3.0":
        files["sources/buildDescription.xml"] = _env.get_template("buildDescription.xml.j2").render(**ctx).encode()
    return files


def _set_starts(lay: _Layout) -> None:
    """Attach the printed start attribute to the variables that carry one."""
    for v in lay.variables:
        has_start = v.causality in ("input", "parameter") or (v.causality == "output" and v.initial in ("exact", "approx"))
        if not has_start:
            v.start = None
            continue
        values = lay.start_values[v.offset:v.offset + v.size]
        v.start = _fmt(values if v.size > 1 else values[0])


@dataclass
class _Meta:
    raw: dict

    def __getattr__(self, key):
        try:
            return self.raw[key]
        except KeyError:
            raise AttributeError(key) from None

    @property
    def states(self):
        return [_Meta(s) for s in self.raw["states"]]

    @property
    def inputs(self):
        return [_Meta(s) for s in self.raw["inputs"]]


def pack(model_dir: str | Path, out: str | Path) -> Path:
    """Write the source FMU of ``model_dir`` to ``out`` (a ``.fmu`` file) and return ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    files = render(model_dir)
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, files[name])
    return out
