"""Scenario files: TOML, validated in one place into a ready-to-run :class:`Scenario`.

The schema (pydantic models below, every key documented in the README) rejects unknown
keys with a did-you-mean, checks types, shapes against the numbers of states, inputs,
parameters and basis terms, definiteness of Q and R and positivity of the gains the paper
requires positive. Every problem is one :class:`~cladp_verify.errors.InputError` naming the
file, the dotted key and, where it can be found, the line.
"""
from __future__ import annotations

import difflib
import hashlib
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import sympy as sp
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from . import extrapolation
from .controller import Gains
from .errors import InputError
from .expressions import parse, parse_definitions
from .model import ControlAffineModel

Expr = str | float | int
Matrixish = float | list[float] | list[list[float]]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False)


class SystemConfig(_Strict):
    """The controller's model: ``xdot = f0(x) + Y(x) theta + g(x) u``, cost, basis."""
    states: list[str] = Field(min_length=1)
    inputs: list[str] = Field(min_length=1)
    parameters: list[str] = Field(default_factory=list)
    definitions: dict[str, Expr] = Field(default_factory=dict)
    f0: list[Expr] | None = None
    Y: list[list[Expr]]
    g: list[list[Expr]]
    Q: list[list[float]]
    R: list[list[float]]
    basis: list[Expr] = Field(min_length=1)


class PlantConfig(_Strict):
    fmu: str
    kind: Literal["ME", "CS"] = "ME"
    integrator: Literal["euler", "imex", "rk4", "scipy", "radau", "bdf"] = "euler"
    rtol: float = Field(1e-8, gt=0)
    atol: float = Field(1e-10, gt=0)
    variables: dict[str, str] = Field(default_factory=dict)
    parameters: dict[str, float] = Field(default_factory=dict)
    x0: list[float] | None = None
    divergence_limit: float = Field(1e6, gt=0)


class ControllerConfig(_Strict):
    algorithm: Literal["cl", "pe-actor-critic"] = "cl"
    laws: Literal["paper", "published-code"] = "paper"
    actor: Literal["full", "reduced"] = "full"
    derivatives: Literal["savitzky-golay", "exact"] = "savitzky-golay"
    divergence_limit: float = Field(1e6, gt=0)


class GainsConfig(_Strict):
    eta_c1: float = Field(gt=0)
    eta_c2: float = Field(gt=0)
    eta_a1: float = Field(gt=0)
    eta_a2: float = Field(0.0, ge=0)
    beta: float = Field(gt=0)
    nu: float = Field(gt=0)
    Gamma_bar: float = Field(gt=0)
    Gamma0: Matrixish
    k_theta: float = Field(gt=0)
    Gamma_theta: Matrixish
    k_x: Matrixish
    f2: float = Field(1.0, gt=0)


class ProbingConfig(_Strict):
    amplitudes: list[float] = Field(min_length=1)
    frequencies: list[float] = Field(min_length=1)
    phases: list[float] | None = None
    decay: float | None = Field(None, gt=0)
    off_time: float | None = Field(None, ge=0)


class InitialConfig(_Strict):
    Wc: list[float]
    Wa: list[float]
    theta: list[float]
    x_hat: list[float] | None = None


class HistoryConfig(_Strict):
    size: int = Field(30, gt=0)
    savgol_window: int = Field(9, gt=2)
    savgol_order: int = Field(5, gt=0)


class CandidatesConfig(_Strict):
    """A generated point set: a grid, or seeded samples in a box or a ball."""
    kind: Literal["grid", "box", "ball"]
    lower: list[float] | None = None
    upper: list[float] | None = None
    per_axis: int | list[int] | None = None
    count: int | None = Field(None, gt=0)
    seed: int = 0
    center: list[float] | None = None
    radius: float | None = Field(None, gt=0)


class ExtrapolationConfig(CandidatesConfig):
    """The extrapolation points: a generated set, an explicit list, or an E-optimal choice
    of ``count`` points from ``candidates``."""
    kind: Literal["grid", "box", "ball", "list", "e-optimal"]
    candidates: CandidatesConfig | None = None
    points: list[list[float]] | None = None


class ReferenceConfig(_Strict):
    source: Literal["analytic", "lqr", "weights"]
    value: str | None = None
    weights: list[float] | None = None
    theta: list[float] | None = None
    fit_box: float = Field(1.0, gt=0)


class GateConfig(_Strict):
    expect: Literal["converges", "does_not_converge"] = "converges"
    within: float = Field(0.02, gt=0)
    kind: Literal["convergence_time", "critic_weights", "actor_weights", "parameters", "final_state_norm",
                  "history_rank", "extrapolation_rank", "completed", "gain_conditions",
                  "decay_rate", "region_of_attraction", "optimality_gap"]
    name: str | None = None
    tol: float | None = Field(None, gt=0)
    metric: Literal["max_abs", "rel_norm"] = "max_abs"
    after: float = Field(0.0, ge=0)


class VerificationConfig(_Strict):
    enabled: bool = False
    chi: Literal["ball", "box"] = "ball"
    radius: float | None = Field(None, gt=0)
    lower: list[float] | None = None
    upper: list[float] | None = None
    samples: int = Field(20000, gt=0, le=1_000_000)
    seed: int = 0
    warmup: float = Field(1.0, ge=0)


class OptimalControlConfig(_Strict):
    enabled: bool = False
    initial_states: list[list[float]] = Field(default_factory=list)
    horizon: float = Field(20.0, gt=0)
    mesh: float = Field(0.04, gt=0)
    refinements: int = Field(2, ge=1, le=5)


class SweepConfig(_Strict):
    runs: int = Field(20, gt=0)
    seed: int = 0
    vary: dict[str, str] = Field(default_factory=dict)
    time_limit: float | None = Field(None, gt=0)


class OutputConfig(_Strict):
    record_every: int | None = Field(None, gt=0)
    format: Literal["npz", "csv"] = "npz"


class ScenarioConfig(_Strict):
    name: str
    description: str = ""
    duration: float = Field(gt=0)
    dt: float = Field(gt=0)
    system: SystemConfig
    plant: PlantConfig
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    gains: GainsConfig
    initial: InitialConfig
    history: HistoryConfig = Field(default_factory=HistoryConfig)
    probing: ProbingConfig | None = None
    extrapolation: ExtrapolationConfig
    reference: ReferenceConfig
    gates: list[GateConfig] = Field(default_factory=list)
    verification: VerificationConfig = Field(default_factory=VerificationConfig)
    sweep: SweepConfig = Field(default_factory=SweepConfig)
    optimal_control: OptimalControlConfig = Field(default_factory=OptimalControlConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)


@dataclass
class Scenario:
    """A validated scenario with everything a run needs built once."""

    config: ScenarioConfig
    path: Path
    sha256: str
    model: ControlAffineModel
    Q: np.ndarray
    R: np.ndarray
    gains: Gains
    Gamma0: np.ndarray
    points: np.ndarray
    fmu_path: Path
    state_vars: list[str]
    input_vars: list[str]
    symbols: dict[str, sp.Symbol]
    definitions: dict[str, sp.Expr]
    warnings: list[str] = field(default_factory=list)
    design: dict | None = None

    @property
    def name(self) -> str:
        return self.config.name

    def describe(self) -> dict:
        return {"name": self.name, "path": str(self.path), "sha256": self.sha256,
                "description": self.config.description}


# ---- loading -----------------------------------------------------------------

def _line_of(text: str, key: str) -> int | None:
    """Best-effort line of a dotted key in TOML text (table header, then the key)."""
    parts = [p for p in key.split(".") if not p.isdigit()]
    if not parts:
        return None
    lines = text.splitlines()
    start = 0
    for depth in range(len(parts) - 1, 0, -1):
        header = re.compile(r"^\s*\[+\s*" + re.escape(".".join(parts[:depth])) + r"\s*\]+")
        hit = next((i for i, l in enumerate(lines) if header.match(l)), None)
        if hit is not None:
            start = hit
            break
    pat = re.compile(r"^\s*" + re.escape(parts[-1]) + r"\s*=")
    for i in range(start, len(lines)):
        if pat.match(lines[i]):
            return i + 1
    return None


def _model_for(path: tuple, root=ScenarioConfig):
    """The pydantic model class that owns the key at ``path`` (or None for free dicts)."""
    model = root
    for part in path:
        if isinstance(part, int) or (isinstance(part, str) and part.isdigit()):
            continue
        if model is None or part not in model.model_fields:
            return None
        ann = model.model_fields[part].annotation
        args = getattr(ann, "__args__", ())
        candidates = [a for a in (ann, *args) if isinstance(a, type) and issubclass(a, BaseModel)]
        for a in args:
            candidates += [b for b in getattr(a, "__args__", ()) if isinstance(b, type) and issubclass(b, BaseModel)]
        model = candidates[0] if candidates else None
    return model


def _validation_error(e: ValidationError, file: str, text: str) -> InputError:
    # an unknown key is usually the typo behind a "missing" one: report it first
    errors = sorted(e.errors(), key=lambda x: x["type"] != "extra_forbidden")
    err = errors[0]
    loc = tuple(err["loc"])
    key = ".".join(str(p) for p in loc)
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        owner = _model_for(loc[:-1])
        fields = list(owner.model_fields) if owner else []
        near = difflib.get_close_matches(str(loc[-1]), fields, n=1)
        msg = f"unknown key {loc[-1]!r}" + (f" (did you mean {near[0]!r}?)" if near else "") + \
              (f"; allowed: {', '.join(fields)}" if fields else "")
    elif err["type"] == "missing":
        msg = "required key is missing"
    else:
        msg = f"{msg} (got {err.get('input')!r})" if "input" in err and not isinstance(err["input"], dict) else msg
    extra = len(e.errors()) - 1
    if extra:
        msg += f" (and {extra} more problem{'s' if extra > 1 else ''})"
    return InputError(msg, file=file, key=key, line=_line_of(text, key))


def parse_override(item: str) -> tuple[str, Any]:
    """``"gains.eta_c2=2.0"`` -> ``("gains.eta_c2", 2.0)``; the value is read as TOML,
    falling back to a plain string."""
    if "=" not in item:
        raise InputError(f"--set expects KEY=VALUE, got {item!r}", key="--set")
    key, value = (s.strip() for s in item.split("=", 1))
    try:
        return key, tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return key, value


def apply_override(data: dict, key: str, value: Any) -> None:
    """Set dotted ``key`` in the raw scenario ``data``; the key must exist in the schema."""
    parts = key.split(".")
    model: Any = ScenarioConfig
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise InputError(f"--set: {'.'.join(parts[:i + 1])!r} is not an index of the list",
                                 key=key)
            if last:
                node[int(part)] = value
                return
            node = node[int(part)]
            continue
        if model is not None:
            fields = model.model_fields
            if part not in fields:
                near = difflib.get_close_matches(part, list(fields), n=1)
                raise InputError(f"--set: unknown key {part!r}" + (f" (did you mean {near[0]!r}?)" if near else ""),
                                 key=key)
            model = _model_for((part,), model)
        if last:
            node[part] = value
            return
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        node = nxt


def _matrix(value, n: int, file: str, key: str, what: str = "") -> np.ndarray:
    """A scalar (times I), a list (the diagonal) or an n x n matrix."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return float(a) * np.eye(n)
    if a.ndim == 1 and a.shape == (n,):
        return np.diag(a)
    if a.shape == (n, n):
        return a
    raise InputError(f"expected a scalar, {n} diagonal entries or a {n}x{n} matrix{what}, got shape {a.shape}",
                     file=file, key=key)


def _check_spd(M: np.ndarray, file: str, key: str) -> None:
    if not np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())):
        raise InputError("must be symmetric", file=file, key=key)
    if np.linalg.eigvalsh(M)[0] <= 0:
        raise InputError(f"must be positive definite (smallest eigenvalue {np.linalg.eigvalsh(M)[0]:.3g})",
                         file=file, key=key)


def _vector(value, n: int, file: str, key: str, what: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (n,):
        raise InputError(f"expected {n} values ({what}), got {a.size}", file=file, key=key)
    return a


def load(path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Read, validate and build the scenario at ``path`` (with ``--set`` overrides)."""
    path = Path(path)
    file = str(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError("scenario file not found", file=file) from None
    except OSError as e:
        raise InputError(f"cannot read the scenario ({e.strerror})", file=file) from None
    try:
        text = raw.decode("utf-8")
        data = tomllib.loads(text)
    except UnicodeDecodeError:
        raise InputError("the scenario is not UTF-8 text", file=file) from None
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise InputError(f"TOML syntax error: {e}", file=file, line=int(m.group(1)) if m else None) from None
    for item in overrides or []:
        try:
            key, value = parse_override(item)
            apply_override(data, key, value)
        except InputError as e:
            raise InputError(e.message, file=file, key=e.key) from None
    try:
        cfg = ScenarioConfig.model_validate(data)
    except ValidationError as e:
        raise _validation_error(e, file, text) from None
    return build(cfg, path, hashlib.sha256(raw).hexdigest(), text)


def build(cfg: ScenarioConfig, path: Path, sha256: str, text: str = "") -> Scenario:
    """Turn a validated config into a :class:`Scenario` (shapes, expressions, matrices)."""
    file = str(path)
    err = lambda msg, key: InputError(msg, file=file, key=key, line=_line_of(text, key))
    s = cfg.system
    names = s.states + s.inputs + s.parameters
    for name in names:
        if not name.isidentifier():
            raise err(f"{name!r} is not a valid name", "system.states")
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise err(f"names used twice: {', '.join(sorted(dup))}", "system")
    n, m, p = len(s.states), len(s.inputs), len(s.parameters)
    symbols = {name: sp.Symbol(name, real=True) for name in s.states}
    defs = parse_definitions(s.definitions, symbols, file)
    scope = {**symbols, **defs}

    def matrix(rows, shape, key):
        if len(rows) != shape[0] or any(len(r) != shape[1] for r in rows):
            got = f"{len(rows)}x{len(rows[0]) if rows else 0}"
            raise err(f"expected a {shape[0]}x{shape[1]} matrix (states x {key.split('.')[-1] == 'Y' and 'parameters' or 'inputs'}), got {got}", key)
        return sp.Matrix([[parse(v, scope, file, f"{key}.{i}.{j}") for j, v in enumerate(r)]
                          for i, r in enumerate(rows)])

    if p == 0:
        raise err("at least one unknown parameter is needed for the identifier", "system.parameters")
    Y = matrix(s.Y, (n, p), "system.Y")
    g = matrix(s.g, (n, m), "system.g")
    if s.f0 is None:
        f0 = sp.zeros(n, 1)
    else:
        if len(s.f0) != n:
            raise err(f"expected {n} entries (one per state), got {len(s.f0)}", "system.f0")
        f0 = sp.Matrix([parse(v, scope, file, f"system.f0.{i}") for i, v in enumerate(s.f0)])
    basis = sp.Matrix([parse(v, scope, file, f"system.basis.{i}") for i, v in enumerate(s.basis)])
    L = len(s.basis)
    Q = np.asarray(s.Q, float)
    R = np.asarray(s.R, float)
    if Q.shape != (n, n):
        raise err(f"expected {n}x{n}, got {Q.shape[0]}x{Q.shape[1] if Q.ndim > 1 else 0}", "system.Q")
    if R.shape != (m, m):
        raise err(f"expected {m}x{m}, got {R.shape[0]}x{R.shape[1] if R.ndim > 1 else 0}", "system.R")
    _check_spd(Q, file, "system.Q")
    _check_spd(R, file, "system.R")
    model = ControlAffineModel(list(symbols.values()), f0, Y, g, basis)

    warnings = []
    origin = {sym: 0 for sym in symbols.values()}
    for i, term in enumerate(basis):
        value = term.subs(origin)
        grad = [sp.diff(term, sym).subs(origin) for sym in symbols.values()]
        if value != 0 or any(gv != 0 for gv in grad):
            warnings.append(f"{file} [system.basis.{i}]: {term} is nonzero or has a nonzero gradient at the "
                            "origin; the paper assumes sigma(0) = 0 and sigma'(0) = 0")

    gc = cfg.gains
    if cfg.controller.actor == "full" and gc.eta_a2 <= 0:
        raise err("must be positive for the paper's actor law (controller.actor = \"full\")", "gains.eta_a2")
    gains = Gains(eta_c1=gc.eta_c1, eta_c2=gc.eta_c2, eta_a1=gc.eta_a1, eta_a2=gc.eta_a2, beta=gc.beta,
                  nu=gc.nu, Gamma_bar=gc.Gamma_bar, k_theta=gc.k_theta,
                  k_x=_matrix(gc.k_x, n, file, "gains.k_x"),
                  Gamma_theta=_matrix(gc.Gamma_theta, p, file, "gains.Gamma_theta"))
    _check_spd(gains.Gamma_theta, file, "gains.Gamma_theta")
    _check_spd(gains.k_x, file, "gains.k_x")
    Gamma0 = _matrix(gc.Gamma0, L, file, "gains.Gamma0")
    _check_spd(Gamma0, file, "gains.Gamma0")
    if np.linalg.eigvalsh(Gamma0)[-1] > gc.Gamma_bar:
        raise err("||Gamma0|| must not exceed Gamma_bar (eq:criticupdate)", "gains.Gamma0")

    ini = cfg.initial
    _vector(ini.Wc, L, file, "initial.Wc", "one per basis term")
    _vector(ini.Wa, L, file, "initial.Wa", "one per basis term")
    _vector(ini.theta, p, file, "initial.theta", "one per parameter")
    if ini.x_hat is not None:
        _vector(ini.x_hat, n, file, "initial.x_hat", "one per state")
    if cfg.plant.x0 is not None:
        _vector(cfg.plant.x0, n, file, "plant.x0", "one per state")

    h = cfg.history
    if h.savgol_window % 2 == 0 or h.savgol_window <= h.savgol_order:
        raise err("must be odd and larger than history.savgol_order", "history.savgol_window")
    if cfg.controller.derivatives == "exact" and cfg.plant.kind != "ME":
        raise err("exact derivatives come from the FMU's Model Exchange derivatives; use plant.kind = \"ME\"",
                  "controller.derivatives")

    design = None
    if cfg.extrapolation.kind == "e-optimal":
        points, design = _design(cfg, model, Q, R, gains, Gamma0, n, file, text)
    else:
        points = _points(cfg.extrapolation, n, file, text)
    if len(points) < L:
        warnings.append(f"{file} [extrapolation]: {len(points)} points for {L} basis terms; the rank "
                        "condition eq:PEFreeCond cannot hold with fewer points than basis terms")

    r = cfg.reference
    if r.source == "analytic" and not r.value:
        raise err("reference.source = \"analytic\" needs reference.value (an expression for V*)", "reference.value")
    if r.source == "weights":
        if r.weights is None:
            raise err("reference.source = \"weights\" needs reference.weights", "reference.weights")
        _vector(r.weights, L, file, "reference.weights", "one per basis term")
    if r.theta is not None:
        _vector(r.theta, p, file, "reference.theta", "one per parameter")
    if cfg.probing is not None:
        pr = cfg.probing
        if len(pr.frequencies) != len(pr.amplitudes) or (pr.phases is not None and len(pr.phases) != len(pr.amplitudes)):
            raise err("amplitudes, frequencies (and phases) need the same length", "probing.frequencies")
    oc = cfg.optimal_control
    if oc.enabled:
        if not oc.initial_states:
            raise err("optimal_control.enabled needs initial_states", "optimal_control.initial_states")
        for j, x in enumerate(oc.initial_states):
            _vector(x, n, file, f"optimal_control.initial_states.{j}", "one per state")
        if r.theta is None:
            raise err("the optimal-control reference needs reference.theta (the true parameters)", "reference.theta")
    vc = cfg.verification
    if vc.chi == "box":
        if vc.lower is None or vc.upper is None:
            raise err("verification.chi = \"box\" needs lower and upper", "verification.chi")
        _vector(vc.lower, n, file, "verification.lower", "one per state")
        _vector(vc.upper, n, file, "verification.upper", "one per state")
    for i, gate in enumerate(cfg.gates):
        if gate.kind in ("critic_weights", "actor_weights", "parameters", "final_state_norm") and gate.tol is None:
            raise err(f"a {gate.kind} gate needs tol", f"gates.{i}.tol")
        if gate.kind == "parameters" and r.theta is None:
            raise err("a parameters gate needs reference.theta (the true parameters)", f"gates.{i}.kind")
        if gate.kind in ("gain_conditions", "decay_rate", "region_of_attraction") and not vc.enabled:
            raise err(f"a {gate.kind} gate needs verification.enabled = true", f"gates.{i}.kind")
        if gate.kind == "convergence_time" and gate.expect == "converges" and gate.tol is None:
            raise err("a convergence_time gate needs tol (the latest allowed convergence time, s)", f"gates.{i}.tol")
        if gate.kind == "optimality_gap" and (not cfg.optimal_control.enabled or gate.tol is None):
            raise err("an optimality_gap gate needs optimal_control.enabled = true and tol", f"gates.{i}.kind")
        if gate.kind == "decay_rate" and gate.tol is None:
            raise err("a decay_rate gate needs tol (allowed relative difference from LQR's)", f"gates.{i}.tol")

    fmu_path = (path.parent / cfg.plant.fmu).resolve() if not Path(cfg.plant.fmu).is_absolute() else Path(cfg.plant.fmu)
    if not fmu_path.exists():
        raise err(f"FMU not found: {fmu_path}", "plant.fmu")
    unknown = [k for k in cfg.plant.variables if k not in s.states + s.inputs]
    if unknown:
        raise err(f"{unknown[0]!r} is neither a state nor an input of system", f"plant.variables.{unknown[0]}")
    state_vars = [cfg.plant.variables.get(x, x) for x in s.states]
    input_vars = [cfg.plant.variables.get(u, u) for u in s.inputs]
    _check_fmu_names(cfg, fmu_path, state_vars, input_vars, file, text)
    return Scenario(cfg, path, sha256, model, Q, R, gains, Gamma0, points, fmu_path, state_vars,
                    input_vars, symbols, defs, warnings, design)


def _check_fmu_names(cfg: ScenarioConfig, fmu_path: Path, state_vars, input_vars, file: str, text: str) -> None:
    """Every FMU variable the scenario names must exist (read from the model description
    alone; nothing is extracted or compiled here)."""
    from .fmu.info import read_info
    info = read_info(fmu_path, fmu_path)
    names = list(zip(cfg.system.states, state_vars)) + list(zip(cfg.system.inputs, input_vars))
    for ctrl_name, var in names:
        key = f"plant.variables.{ctrl_name}"
        try:
            v, _ = info.resolve(var, key)
        except InputError as e:
            raise InputError(e.message, file=file, key=key, line=_line_of(text, key)) from None
        if cfg.plant.x0 is not None and ctrl_name in cfg.system.states and not v.accepts_start:
            raise InputError(f"plant.x0 cannot be written to {var!r} (initial = {v.initial}); map {ctrl_name} to a "
                             "variable with a start value, or leave plant.x0 out to start from the FMU's own "
                             "start values", file=file, key="plant.x0", line=_line_of(text, "plant.x0"))
    for name in cfg.plant.parameters:
        key = f"plant.parameters.{name}"
        try:
            var, _ = info.resolve(name, key)
        except InputError as e:
            raise InputError(e.message, file=file, key=key, line=_line_of(text, "plant.parameters")) from None
        if var.causality not in ("parameter", "input") and var.variability != "continuous":
            raise InputError(f"{name!r} is not a parameter of the FMU", file=file, key=key)


def _design(cfg, model, Q, R, gains, Gamma0, n, file, text):
    """E-optimal points from the candidate cloud at the initial estimates, with the
    relaxation bound and a grid of about the same size for comparison."""
    from . import design
    from .extrapolation import PointTerms
    e = cfg.extrapolation
    if e.candidates is None or e.count is None:
        raise InputError("extrapolation.kind = \"e-optimal\" needs candidates (a grid, box or ball) and count",
                         file=file, key="extrapolation.candidates", line=_line_of(text, "extrapolation.kind"))
    cand = _points(ExtrapolationConfig(**e.candidates.model_dump()), n, file, text)
    if e.count > len(cand):
        raise InputError(f"count {e.count} exceeds the {len(cand)} candidates", file=file, key="extrapolation.count")
    Rinv = np.linalg.inv(R)
    ini = cfg.initial
    info = lambda X: design.information(PointTerms.build(model, X, Q, Rinv), Rinv, np.asarray(ini.theta, float),
                                        np.asarray(ini.Wa, float), Gamma0, gains.nu)
    res = design.e_optimal(info(cand), e.count)
    chosen = cand[res["chosen"]]
    lo = cand.min(axis=0)
    hi = cand.max(axis=0)
    k = max(2, int(round(e.count ** (1.0 / n))))
    G = extrapolation.grid(lo, hi, k)
    res.update(candidates=len(cand), count=e.count, grid_points=len(G),
               grid_lambda_min=float(np.linalg.eigvalsh(info(G).sum(axis=0))[0]))
    return chosen, res


def _points(e: ExtrapolationConfig, n: int, file: str, text: str) -> np.ndarray:
    def need(*keys):
        for k in keys:
            if getattr(e, k) is None:
                raise InputError(f"extrapolation.kind = {e.kind!r} needs {k}", file=file,
                                 key=f"extrapolation.{k}", line=_line_of(text, "extrapolation.kind"))
    if e.kind == "grid":
        need("lower", "upper", "per_axis")
        _vector(e.lower, n, file, "extrapolation.lower", "one per state")
        _vector(e.upper, n, file, "extrapolation.upper", "one per state")
        return extrapolation.grid(e.lower, e.upper, e.per_axis)
    if e.kind == "box":
        need("lower", "upper", "count")
        _vector(e.lower, n, file, "extrapolation.lower", "one per state")
        _vector(e.upper, n, file, "extrapolation.upper", "one per state")
        return extrapolation.box(e.lower, e.upper, e.count, e.seed)
    if e.kind == "ball":
        need("radius", "count")
        center = e.center if e.center is not None else [0.0] * n
        _vector(center, n, file, "extrapolation.center", "one per state")
        return extrapolation.ball(center, e.radius, e.count, e.seed)
    need("points")
    if len(e.points) == 0:
        return np.zeros((0, n))
    pts = np.asarray(e.points, float)
    if pts.ndim != 2 or pts.shape[1] != n:
        raise InputError(f"each point needs {n} coordinates", file=file, key="extrapolation.points")
    return pts
