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

from .errors import InputError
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
                  structural: dict[str, int] | None = None, control: list[str] | None = None) -> str:
    """The TOML of a starting scenario for ``fmu``, to be written at ``out`` (paths in it
    are relative to ``out``'s folder). ``control``: the FMU inputs that are the control
    (default: the inputs that start at 0, :func:`split_inputs`); the other inputs are held
    at their start values (``plant.parameters``) and the FMU is linearized there. An FMU
    with no input, or no state (none listed, and no output to take as one on a
    Co-Simulation-only FMU), is refused (:class:`InputError`, one line)."""
    fmu, out = Path(fmu), Path(out)
    if fmu.suffix == ".ssp":
        info = _system_info(fmu)
    else:
        folder, _ = build.prepare(fmu)
        info = read_info(folder, fmu, structural)
    kind = kind or ("ME" if "ME" in info.kinds else "CS")
    _refuse_without_input_or_state(info, fmu)
    fmu_states = list(info.states) if info.states else info.expanded(info.outputs)
    inputs, held = split_inputs(info, fmu, control)
    taken: set[str] = set()
    x = [identifier(state_name(s, info), taken) for s in fmu_states]
    u = [identifier(s, taken) for s in inputs]
    lin = _linearization(fmu, info, fmu_states, inputs, structural, held)
    n = len(x)
    basis = [f"{x[i]}*{x[j]}" if i != j else f"{x[i]}^2" for i in range(n) for j in range(i, n)]
    ctx = dict(name=identifier(info.model_name, set()).lower(), info=info, kind=kind, structural=structural or {},
               fmu=_relative(fmu, out), states=x, inputs=u, fmu_states=fmu_states, fmu_inputs=inputs,
               mapping={a: b for a, b in zip(x + u, fmu_states + inputs) if a != b}, held=held,
               basis=basis, design=point_design(n, len(basis)), x0=[1.0] + [0.0] * (n - 1), lin=lin, num=_num,
               eye=_eye, placeholder_Y=[[x[i] if i == j else 0 for j in range(n)] for i in range(n)],
               unreferenced=None, system=fmu.suffix == ".ssp")
    unusable = _degenerate(lin[0], lin[1], structural) if lin is not None else None
    if unusable:                                # placeholders marked FILL IN, as without a linearization
        lin = ctx["lin"] = None
    ctx["why"] = unusable or ("the FMU has no Model Exchange side" if "ME" not in info.kinds else
                              "the FMU has no continuous states") + ", so init cannot linearize it"
    if lin is not None:
        A, B, f0 = lin
        entries = [(i, j) for i in range(n) for j in range(n) if abs(A[i, j]) > TOL]
        ctx.update(params=[f"a_{i + 1}_{j + 1}" for i, j in entries], theta=[A[i, j] for i, j in entries],
                   Y=[[x[j] if i == r else 0 for (r, j) in entries] for i in range(n)],
                   g=[[_num(B[i, k]) for k in range(len(u))] for i in range(n)],
                   f0=[_num(v) for v in f0] if _off_equilibrium(A, f0) else None,
                   unreferenced=_off_equilibrium(A, f0) or _no_lqr_reference(A, B))
    return _ENV.get_template("scenario.toml.j2").render(**ctx)


def _system_info(ssp: Path) -> FMUInfo:
    """An SSP system's facts as one FMU's (:mod:`cladp_verify.fmu.system`), its inputs the
    components' inputs that no connection and no parameter binding drives."""
    from dataclasses import replace

    from .fmu import system
    f = system.load_facts(ssp, driven=False)
    wired = {f"{c.end}.{c.end_var}" for c in f.spec.connections}
    return replace(f.info, inputs=tuple(v for v in f.info.inputs if v not in wired and v not in f.spec.parameters))


GRID_STATES = 4     # up to this many states the extrapolation points are a grid (5 per axis to 3, 3 at 4)


def point_design(n: int, p: int) -> dict[str, object]:
    """The extrapolation points init writes for ``n`` states and ``p`` basis terms, within
    :data:`~cladp_verify.schema.MAX_POINTS`: a grid up to :data:`GRID_STATES` states (125 or
    81 points), beyond that ``max(4 p, 100)`` seeded uniform samples of the box [-1, 1]^n
    (a full 3^n grid is 531 441 points at n = 12; Assumption ass:ADPLearnCond needs the
    points' sigma sigma' sum to have rank p, which a few times p random points give)."""
    from .schema import MAX_POINTS
    if n <= GRID_STATES:
        return {"kind": "grid", "per_axis": 5 if n <= 3 else 3}
    return {"kind": "box", "count": min(MAX_POINTS, max(4 * p, 100)), "seed": 0}


def _start(info: FMUInfo, name: str, fmu: Path) -> list[float]:
    """The start values of input ``name`` (one per element; 0 where it has none)."""
    var = info.variables[name]
    words = (var.start or "").replace(",", " ").split()
    try:
        values = [float(w) for w in words] if words else [0.0]
    except ValueError:
        raise InputError(comment(f"input {name}'s start value {var.start!r} is not a number"), file=str(fmu)) from None
    return values if len(values) == var.size else [values[0]] * var.size


_ALIAS = "_D_outputAlias_"      # OpenModelica's name for a state that is also an output


def state_name(state: str, info: FMUInfo) -> str:
    """The name a state gets in the scenario: OpenModelica's ``_D_outputAlias_v1``, a local
    state whose value is the output ``v1``, is named ``v1`` (``plant.variables`` maps it
    back to the state)."""
    rest = state[len(_ALIAS):] if state.startswith(_ALIAS) else None
    return rest if rest and rest in info.outputs else state


def split_inputs(info: FMUInfo, fmu: Path, control: list[str] | None) -> tuple[list[str], dict[str, float]]:
    """The control (the FMU input elements, ``system.inputs``) and the inputs held at their
    start values (name -> value, for ``plant.parameters``). Without ``control``, the
    control is every input that starts at 0: OpenModelica exports a model's parameters
    (a mass ``m1 = 1``) as inputs, and setting those to 0 to linearize divides by zero."""
    starts = {e: v for name in info.inputs for e, v in zip(info.expanded([name]), _start(info, name, fmu))}
    if control:
        unknown = [c for c in control if c not in starts and c not in info.inputs]
        if unknown:
            raise InputError(f"{', '.join(unknown)} is not an input of the FMU (inputs: {', '.join(info.inputs)})",
                             file=str(fmu), key="--control")
        chosen = info.expanded([c for c in control if c in info.inputs]) + [c for c in control if c not in info.inputs]
    else:
        chosen = [e for e, v in starts.items() if v == 0.0]
    if not chosen:
        looks = ", ".join(f"{e} = {v:g}" for e, v in starts.items())
        raise InputError(comment(f"every input of the FMU has a nonzero start value ({looks}), as the parameters "
                                 "OpenModelica exports as inputs have, and init takes as the control only inputs "
                                 "that start at 0; name the control with --control INPUT"), file=str(fmu))
    return chosen, {e: v for e, v in starts.items() if e not in chosen}


def _refuse_without_input_or_state(info: FMUInfo, fmu: Path) -> None:
    """An FMU with no input has nothing for a controller to drive; one with no state
    (a Model Exchange side with none, or a Co-Simulation-only FMU without states or outputs)
    nothing for it to regulate."""
    if not info.inputs:
        raise InputError("the FMU has no input: a controller has nothing to drive (init needs at least one input "
                         "for system.inputs)", file=str(fmu))
    if not info.states and ("ME" in info.kinds or not info.outputs):
        raise InputError("the FMU has no continuous state" + (" (its Model Exchange side lists none)" if "ME" in
                         info.kinds else " and no output to take as one") + ": a controller has nothing to regulate",
                         file=str(fmu))


def _off_equilibrium(A: np.ndarray, f0: np.ndarray) -> str | None:
    """Why the origin is not the plant's equilibrium (its derivatives there are not 0, the
    control at 0): regulating to it, and the LQR of the linearization, then describe
    another problem. None at an equilibrium."""
    if not np.any(np.abs(f0) > 1e-9 * max(1.0, float(np.abs(A).max(initial=0.0)))):
        return None
    return (f"the origin is not an equilibrium of the FMU (its derivatives there are "
            f"{toml_value([float(_num(v)) for v in f0])} with the control at 0), so regulating to it has no "
            "optimal cost; write states whose origin is one, or the reference")


def _no_lqr_reference(A: np.ndarray, B: np.ndarray) -> str | None:
    """Why the LQR of the linearization (Q = I, R = I, as init writes) is no reference,
    or None (:func:`cladp_verify.lqr.refusal`: not stabilizable, no stabilizing solution,
    P indefinite, a large ARE residual)."""
    from . import lqr
    n, m = B.shape
    Q, R = np.eye(n), np.eye(m)
    if lqr.unstabilizable_modes(A, B):
        return comment(lqr.refusal(A, B, Q, R, None))
    try:
        solution = lqr.lqr(A, B, Q, R)
    except Exception:                       # python-control raises on a pair it cannot solve
        solution = None
    why = lqr.refusal(A, B, Q, R, solution)
    return comment(why) if why else None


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


def _linearization(fmu: Path, info: FMUInfo, states, inputs, structural, held: dict[str, float]):
    """``(A, B, f0)`` from the FMU's derivatives at the origin (the control at 0, the other
    inputs at their start values ``held``), or None without Model Exchange."""
    if "ME" not in info.kinds or not info.states:
        return None
    from .fmu.linearize import linearize
    lin = linearize(fmu, inputs, values=held, states=states, structural=structural)
    return lin.A, lin.B, lin.f0


def _relative(fmu: Path, out: Path) -> str:
    import os
    return Path(os.path.relpath(fmu.resolve(), out.resolve().parent)).as_posix()
