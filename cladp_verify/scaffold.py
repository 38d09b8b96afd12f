"""``cladp-verify init FMU``: a starting scenario written from an FMU.

The scenario maps the FMU's continuous states and inputs (names made into identifiers,
``plant.variables`` mapping them back), takes a quadratic basis and a grid of extrapolation
points, and, where the FMU has a Model Exchange side, its linearization at the origin:
the controller's model is then ``xdot = Y(x) theta + B u`` with one unknown parameter per
nonzero entry of ``A`` (``Y`` picks the state each entry multiplies), ``reference.theta``
those entries and an LQR reference. For a linear FMU that scenario is complete and runs
unedited; comments say what a user must replace for a nonlinear plant or a
Co-Simulation-only FMU. The TOML is rendered from a jinja2 template that keeps the
comments; every value in it is written by tomli-w (:func:`toml_value`: an FMU's names and
descriptions, quotes, newlines, ``]`` or triple quotes in them included, stay inside their
strings), every key that is not a bare TOML key is quoted (:func:`toml_key`), and FMU text
in a comment is one line of printable characters (:func:`comment`).
"""
from __future__ import annotations

import keyword
import re
from pathlib import Path

import jinja2
import numpy as np
import tomli_w

from .expressions import CONSTANTS, FUNCTIONS
from .fmu import build
from .fmu.info import FMUInfo, read_info
from .text import printable

TOL = 1e-12
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def toml_value(value: object) -> str:
    """``value`` (a string, a number, a list of them) as TOML on one line, each string and
    number written by tomli-w."""
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


def toml_key(key: str) -> str:
    """``key`` bare where TOML allows it, else a quoted key."""
    return key if _BARE_KEY.fullmatch(key) else toml_value(key)


def comment(text: object) -> str:
    """FMU text for a ``#`` comment: one line, control characters escaped."""
    return printable(text)


_ENV = jinja2.Environment(loader=jinja2.PackageLoader("cladp_verify", "templates"), autoescape=False,
                          keep_trailing_newline=True, trim_blocks=True, lstrip_blocks=True)
_ENV.filters.update(toml=toml_value, key=toml_key, comment=comment)


def identifier(name: str, taken: set[str]) -> str:
    """``x[1]`` -> ``x_1``, ``damper.s_rel`` -> ``damper_s_rel``; unique among ``taken``. A
    Python keyword or a function or constant of the expressions (``lambda``, ``sin``, ``pi``)
    gets a ``_``: the scenario's expressions could not use it as a name."""
    base = re.sub(r"\W+", "_", name).strip("_") or "v"
    base = base if not base[0].isdigit() else f"v_{base}"
    if keyword.iskeyword(base) or base in FUNCTIONS or base in CONSTANTS:
        base += "_"
    out, k = base, 2
    while out in taken:
        out, k = f"{base}_{k}", k + 1
    taken.add(out)
    return out


def _eye(n: int) -> str:
    return "[" + ", ".join("[" + ", ".join("1.0" if i == j else "0.0" for j in range(n)) + "]" for i in range(n)) + "]"


def _num(v: float) -> str:
    return repr(float(np.round(v, 12)))


def scenario_text(fmu: str | Path, out: str | Path, kind: str | None = None,
                  structural: dict[str, int] | None = None) -> str:
    """The TOML of a starting scenario for ``fmu``, to be written at ``out`` (paths in it
    are relative to ``out``'s folder)."""
    fmu, out = Path(fmu), Path(out)
    folder, _ = build.prepare(fmu)
    info = read_info(folder, fmu, structural)
    kind = kind or ("ME" if "ME" in info.kinds else "CS")
    fmu_states = list(info.states) if info.states else info.expanded(info.outputs)
    inputs = info.expanded(info.inputs)
    taken: set[str] = set()
    x = [identifier(s, taken) for s in fmu_states]
    u = [identifier(s, taken) for s in inputs]
    lin = _linearization(fmu, info, fmu_states, inputs, structural)
    n = len(x)
    ctx = dict(name=identifier(info.model_name, set()).lower(), info=info, kind=kind, structural=structural or {},
               fmu=_relative(fmu, out), states=x, inputs=u, fmu_states=fmu_states, fmu_inputs=inputs,
               mapping={a: b for a, b in zip(x + u, fmu_states + inputs) if a != b},
               basis=[f"{x[i]}*{x[j]}" if i != j else f"{x[i]}^2" for i in range(n) for j in range(i, n)],
               per_axis=5 if n <= 3 else 3, x0=[1.0] + [0.0] * (n - 1), lin=lin, num=_num, eye=_eye,
               placeholder_Y=[[x[i] if i == j else 0 for j in range(n)] for i in range(n)])
    unusable = _degenerate(lin[0], lin[1], structural) if lin is not None else None
    if unusable:                                # placeholders marked FILL IN, as without a linearization
        lin = ctx["lin"] = None
    ctx["why"] = unusable or ("the FMU has no Model Exchange side" if "ME" not in info.kinds else
                              "the FMU has no continuous states") + ", so init cannot linearize it"
    if lin is not None:
        A, B = lin
        entries = [(i, j) for i in range(n) for j in range(n) if abs(A[i, j]) > TOL]
        ctx.update(params=[f"a_{i + 1}_{j + 1}" for i, j in entries], theta=[A[i, j] for i, j in entries],
                   Y=[[x[j] if i == r else 0 for (r, j) in entries] for i in range(n)],
                   g=[[_num(B[i, k]) for k in range(len(u))] for i in range(n)])
    return _ENV.get_template("scenario.toml.j2").render(**ctx)


def _degenerate(A: np.ndarray, B: np.ndarray, structural: dict[str, int] | None) -> str | None:
    """Why a linearization gives no model to start from (A = 0: no unknown parameter for
    the identifier; B = 0: no input reaches the states), or None."""
    zero = {name: what for name, M, what in (("A", A, "no unknown parameter for the identifier"),
                                               ("B", B, "no input reaches the states")) if not np.any(np.abs(M) > TOL)}
    if not zero:
        return None
    given = f" with {', '.join(f'{k} = {v}' for k, v in structural.items())}" if structural else ""
    why = (f"the FMU's linearization at the origin{given} (and its own start values) has {' and '.join(zero)} = 0: "
           f"{' and '.join(zero.values())}; set the FMU's parameters in plant.parameters, or write the model")
    return re.sub(r"[\x00-\x1f\x7f]", "?", why)      # one comment line: no name can start a TOML line


def _linearization(fmu: Path, info: FMUInfo, states, inputs, structural):
    """``(A, B)`` from the FMU's derivatives at the origin, or None without Model Exchange."""
    if "ME" not in info.kinds or not info.states:
        return None
    from .fmu.linearize import linearize
    lin = linearize(fmu, inputs, states=states, structural=structural)
    return lin.A, lin.B


def _relative(fmu: Path, out: Path) -> str:
    import os
    return Path(os.path.relpath(fmu.resolve(), out.resolve().parent)).as_posix()
