"""Scenario files: TOML, validated by the schema (:mod:`cladp_verify.schema`) and built
into a ready-to-run :class:`Scenario`.

:func:`load` reads the TOML, applies ``--set`` overrides, validates (unknown keys with a
did-you-mean, types, shapes, definiteness, every cross-field rule) and builds the
controller's model from the whitelisted expressions. Every problem is one
:class:`~cladp_verify.errors.InputError` naming the file, the dotted key and, where it can
be found, the line. The extrapolation points are generated, or designed, when a run first
asks for them, not while loading.
"""
from __future__ import annotations

import copy
import difflib
import functools
import hashlib
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp
import tomli_w
from pydantic import BaseModel, ValidationError

from . import extrapolation
from .controller import Gains
from .errors import InputError
from .expressions import Size, check_total, parse, parse_definitions
from .model import ControlAffineModel
from .schema import CandidatesConfig, Expr, ScenarioConfig

if TYPE_CHECKING:
    from .fmu.info import FMUInfo, VariableInfo


IN_CODE = "<scenario built in code>"     # the file named by the errors of a scenario built from a dict

Overrides = list[str] | Mapping[str, Any] | None


@dataclass
class Scenario:
    """A validated scenario with everything a run needs built once.

    Made by :func:`cladp_verify.load` from a TOML file, or in code by
    :meth:`Scenario.from_dict` from the same keys as Python values; both go through the
    same schema and give the same one-line errors. :meth:`replace` makes a changed copy,
    :meth:`to_toml` the scenario file that loads as the same scenario.

    Attributes
    ----------
    config : cladp_verify.schema.ScenarioConfig
        The validated settings (the pydantic model of the scenario file).
    path : pathlib.Path
        The scenario file; for a scenario built in code, ``base_dir / "<name>.toml"``,
        which need not exist (relative paths such as ``plant.fmu`` are resolved from its folder).
    sha256 : str
        The SHA-256 of the file's bytes; of :meth:`to_toml`'s text for a scenario built in code.
    model : cladp_verify.model.ControlAffineModel
        The controller's model built from ``system``'s expressions.
    Q : numpy.ndarray
        The state cost matrix.
    R : numpy.ndarray
        The input cost matrix.
    gains : cladp_verify.controller.Gains
        The update laws' gains.
    Gamma0 : numpy.ndarray
        The initial least-squares gain matrix.
    fmu_path : pathlib.Path
        The plant FMU, resolved.
    state_vars : list of str
        The FMU variables of the states, in state order.
    input_vars : list of str
        The FMU variables of the control inputs.
    symbols : dict
        The states' SymPy symbols by name.
    definitions : dict
        ``system.definitions`` as SymPy expressions.
    warnings : list of str
        What the scenario's checks warn about (the basis at the origin, too few points).
    overrides : list of str
        The ``--set`` items applied when loading, as a run records them.
    loaded_config : str
        ``config`` as loaded (JSON), to refuse a config changed in memory afterwards.
    data : dict
        The scenario's keys and values (the TOML's, overrides applied) it was validated from.
    in_code : bool
        True for a scenario built by :meth:`from_dict` or :meth:`replace` (no file to read again).
    system : cladp_verify.fmu.system.SystemSpec or None
        The plant's system of FMUs (``plant.ssp`` or ``plant.components``); None for one FMU.
    """

    config: ScenarioConfig
    path: Path
    sha256: str
    model: ControlAffineModel
    Q: np.ndarray
    R: np.ndarray
    gains: Gains
    Gamma0: np.ndarray
    fmu_path: Path
    state_vars: list[str]
    input_vars: list[str]
    symbols: dict[str, sp.Symbol]
    definitions: dict[str, sp.Expr]
    warnings: list[str] = field(default_factory=list)
    overrides: list[str] = field(default_factory=list)     # the ``--set`` items :func:`load` applied
    loaded_config: str = ""            # ``config`` as loaded (JSON): :func:`check_unchanged` compares
    data: dict[str, Any] = field(default_factory=dict)
    in_code: bool = False
    system: Any = None                 # a plant of several FMUs: its :class:`~cladp_verify.fmu.system.SystemSpec`

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base_dir: str | Path = ".") -> Scenario:
        """Build and validate a scenario from Python values, without a file.

        ``data`` holds the keys of a scenario file as nested dicts and lists (numbers,
        strings, booleans; NumPy arrays and scalars are taken as lists and numbers). It is
        validated by the schema that validates TOML files, with the same one-line errors,
        which name ``<scenario built in code>`` and the dotted key.

        Parameters
        ----------
        data : mapping
            The scenario, e.g. ``{"name": "motor", "duration": 5, "dt": 0.001,
            "system": {...}, "plant": {"fmu": "motor.fmu"}, ...}``.
        base_dir : str or pathlib.Path, default "."
            The folder that relative paths (``plant.fmu``, ``plant.parameter_files``) are
            resolved from.

        Returns
        -------
        Scenario
            The validated scenario, ready for :func:`cladp_verify.run`.

        Raises
        ------
        cladp_verify.errors.InputError
            A key is unknown or out of range, a value has no TOML form (``None``, an
            object), or the FMU does not have the variables named.
        """
        plain = _plain(data, "")
        if not isinstance(plain, dict):
            raise InputError(f"a scenario is a dict of its keys, got {type(data).__name__}", file=IN_CODE)
        name = plain.get("name")
        path = Path(base_dir).resolve() / f"{name if isinstance(name, str) and name else 'scenario'}.toml"
        text = tomli_w.dumps(plain)
        return _validated(plain, IN_CODE, path, hashlib.sha256(text.encode()).hexdigest(), "", [], in_code=True)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some keys changed, validated again.

        A dict value is merged into the table of its key (``gains={"eta_c2": 2}`` changes
        that gain only); any other value replaces the key's. The copy is a scenario built
        in code (:meth:`from_dict`) with this scenario's folder as its ``base_dir``.

        Parameters
        ----------
        **changes : Any
            Top-level keys of the scenario and their new values, e.g. ``duration=1`` or
            ``initial={"Wc": [1, 0, 1]}``.

        Returns
        -------
        Scenario
            The changed scenario; this one is left as it was.

        Raises
        ------
        cladp_verify.errors.InputError
            A key is unknown or a value out of range, as for :meth:`from_dict`.
        """
        return Scenario.from_dict(_merged(self.data, changes), self.path.parent)

    def to_toml(self, path: str | Path | None = None) -> str:
        """The scenario as a scenario file's TOML text.

        Loading the text (from the scenario's folder, where its relative paths lead) gives
        a scenario with the same config.

        Parameters
        ----------
        path : str or pathlib.Path, optional
            Also write the text to this file.

        Returns
        -------
        str
            The TOML text.
        """
        text = tomli_w.dumps(self.data)
        if path is not None:
            Path(path).write_text(text, encoding="utf-8")
        return text

    @property
    def file(self) -> str:
        """The file that errors name: the scenario's path, or ``<scenario built in code>``."""
        return IN_CODE if self.in_code else str(self.path)

    @property
    def plant_source(self) -> Any:
        """What the plant is opened from (:func:`cladp_verify.fmu.system.open_plant`)."""
        return self.fmu_path if self.system is None else self.system

    @property
    def name(self) -> str:
        """The scenario's name (``name``)."""
        return self.config.name

    @functools.cached_property
    def _points_and_design(self) -> tuple[np.ndarray, dict[str, Any] | None]:
        e = self.config.extrapolation
        if e.kind == "e-optimal":
            return _design(self)
        return _points(e, self.model.n), None

    @property
    def points(self) -> np.ndarray:
        """The extrapolation points (N, n): generated, listed or E-optimal."""
        return self._points_and_design[0]

    @property
    def design(self) -> dict[str, Any] | None:
        """The E-optimal design's figures, for ``extrapolation.kind = "e-optimal"``."""
        return self._points_and_design[1]

    def describe(self) -> dict[str, Any]:
        """The scenario as a run's results record it.

        Returns
        -------
        dict
            ``name``, ``path``, ``sha256`` and ``description``.
        """
        return {"name": self.name, "path": str(self.path), "sha256": self.sha256,
                "description": self.config.description}


def _plain(value: Any, key: str) -> Any:
    """``value`` as TOML's Python types (NumPy arrays as lists, NumPy scalars as numbers,
    tuples as lists), or an :class:`InputError` naming the key of a value TOML cannot hold."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise InputError(f"a key must be a string, got {k!r}", file=IN_CODE, key=key or None)
            out[k] = _plain(v, f"{key}.{k}" if key else k)
        return out
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{key}.{i}") for i, v in enumerate(value)]
    if isinstance(value, (str, int, float, bool)):
        return value
    what = "None has no TOML form: leave the key out" if value is None else \
        f"a {type(value).__name__} has no TOML form (numbers, strings, booleans, lists and dicts)"
    raise InputError(what, file=IN_CODE, key=key or None)


def _merged(data: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with ``changes``: dicts merged key by key, other values replaced."""
    out = copy.deepcopy(dict(data))
    for k, v in changes.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merged(out[k], v)
        else:
            out[k] = v
    return out


def override_items(overrides: Overrides) -> list[str]:
    """``--set`` items from a list of them or a dict ``{"gains.eta_c2": 2.0}`` (dotted keys,
    Python values written as TOML), so that a run records either as ``--set`` items."""
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        return [f"{k}={_inline(_plain(v, str(k)))}" for k, v in overrides.items()]
    if isinstance(overrides, str):
        raise InputError(f"overrides are a list of 'KEY=VALUE' items or a dict, got the string {overrides!r}",
                         key="--set")
    return list(overrides)


def _inline(value: Any) -> str:
    """A plain value on one line of TOML (tables inline)."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_inline(k) if not re.fullmatch(r'[A-Za-z0-9_-]+', k) else k} = {_inline(v)}"
                               for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(_inline(v) for v in value) + "]"
    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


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


def _model_for(path: tuple[str | int, ...], root: type[BaseModel] = ScenarioConfig) -> type[BaseModel] | None:
    """The pydantic model class that owns the key at ``path`` (or None for free dicts)."""
    model: type[BaseModel] | None = root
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


MAX_DEPTH = 32             # tables and arrays nested in a scenario (the schema needs 4)
MAX_INT_BITS = 1000        # about 300 digits: beyond what any key of the schema can mean
MAX_SCENARIO_BYTES = 10 * 2 ** 20   # a scenario file (the shipped ones have 2 to 4 kB)


def _toml(text: str, key: str | None = None) -> dict[str, Any]:
    """``tomllib.loads``, with the inputs it cannot survive refused in one line: nesting
    deeper than Python's recursion (``RecursionError``) and integers past Python's
    digit limit for ``int(str)`` (``ValueError``); syntax errors pass through."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        raise
    except RecursionError:
        raise InputError(f"the TOML is nested too deeply (the limit is {MAX_DEPTH} levels)", key=key) from None
    except ValueError as e:                      # int('9' * 5000): "Exceeds the limit (4300 digits) ..."
        raise InputError(f"a number has too many digits ({str(e).split(':')[0].lower()})", key=key) from None


def check_limits(node: Any, key: str = "", depth: int = 0) -> None:
    """Refuse nesting deeper than :data:`MAX_DEPTH` and integers longer than
    :data:`MAX_INT_BITS` bits anywhere in the raw scenario, naming the key."""
    if depth > MAX_DEPTH:
        raise InputError(f"nested more than {MAX_DEPTH} levels deep", key=key or None)
    if isinstance(node, dict):
        for k, v in node.items():
            check_limits(v, f"{key}.{k}" if key else str(k), depth + 1)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            check_limits(v, f"{key}.{i}", depth + 1)
    elif isinstance(node, int) and not isinstance(node, bool) and node.bit_length() > MAX_INT_BITS:
        raise InputError(f"an integer of {len(str(abs(node)))} digits (at most about 300 are meaningful)",
                         key=key or None)


def parse_override(item: str) -> tuple[str, Any]:
    """``"gains.eta_c2=2.0"`` -> ``("gains.eta_c2", 2.0)``; the value is read as TOML,
    falling back to a plain string."""
    if "=" not in item:
        raise InputError(f"--set expects KEY=VALUE, got {item!r}", key="--set")
    key, value = (s.strip() for s in item.split("=", 1))
    try:
        return key, _toml(f"v = {value}", key=key)["v"]
    except tomllib.TOMLDecodeError:
        return key, value


def apply_override(data: dict[str, Any], key: str, value: Any) -> None:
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


def load(path: str | Path, overrides: Overrides = None) -> Scenario:
    """Read, validate and build the scenario at ``path`` (with ``--set`` overrides, a list
    of ``"KEY=VALUE"`` items or a dict of dotted keys and values)."""
    path = Path(path)
    file = str(path)
    from .files import read_input
    try:
        raw = read_input(path, what="scenario file", limit=MAX_SCENARIO_BYTES)
    except InputError as e:
        raise InputError(e.message, file=file) from None
    try:
        text = raw.decode("utf-8")
        data = _toml(text)
    except UnicodeDecodeError:
        raise InputError("the scenario is not UTF-8 text", file=file) from None
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise InputError(f"TOML syntax error: {e}", file=file, line=int(m.group(1)) if m else None) from None
    except InputError as e:
        raise InputError(e.message, file=file, key=e.key) from None
    try:
        items = override_items(overrides)
    except InputError as e:
        raise InputError(e.message, file=file, key=e.key) from None
    set_keys = _apply(data, items, file)
    _refuse_placeholders(text, set_keys, file)
    return _validated(data, file, path, hashlib.sha256(raw).hexdigest(), text, items)


def _apply(data: dict[str, Any], items: list[str], file: str) -> list[str]:
    """Apply the ``--set`` items to ``data``; the keys they set."""
    set_keys = []
    for item in items:
        try:
            key, value = parse_override(item)
            apply_override(data, key, value)
        except InputError as e:
            raise InputError(e.message, file=file, key=e.key) from None
        set_keys.append(key)
    return set_keys


def _validated(data: dict[str, Any], file: str, path: Path, sha256: str, text: str, items: list[str],
               in_code: bool = False) -> Scenario:
    """Validate the raw scenario ``data`` and build it; ``text`` (the TOML, or "" for a
    scenario built in code) gives the errors their lines."""
    kept = copy.deepcopy(data)
    try:
        check_limits(data)
    except InputError as e:
        raise InputError(e.message, file=file, key=e.key, line=_line_of(text, e.key or "")) from None
    try:
        cfg = ScenarioConfig.model_validate(data)
    except ValidationError as e:
        raise _validation_error(e, file, text) from None
    except InputError as e:                     # a cross-field rule of the schema
        raise InputError(e.message, file=file, key=e.key, line=_line_of(text, e.key or "")) from None
    try:
        scn = build(cfg, path, sha256, file)
    except InputError as e:
        if e.file is not None:
            raise
        raise InputError(e.message, file=file, key=e.key, line=_line_of(text, e.key or "")) from None
    scn.overrides, scn.loaded_config, scn.data, scn.in_code = list(items), cfg.model_dump_json(), kept, in_code
    return scn


def _refuse_placeholders(text: str, set_keys: list[str], file: str) -> None:
    """Refuse a scenario that still holds ``FILL IN`` markers (:mod:`cladp_verify.placeholders`)
    on keys no ``--set`` gives, naming each."""
    from .placeholders import MARKER, unfilled
    left = unfilled(text, set_keys)
    if left:
        first = left[0]
        raise InputError(f"the scenario still has {len(left)} {MARKER} marker{'s' if len(left) > 1 else ''} (from "
                         f"cladp-verify init): {', '.join(p.describe() for p in left)}; write each marked value and "
                         f"delete its '# {MARKER}' comment", file=file, key=first.key, line=first.line)


def check_unchanged(scn: Scenario) -> None:
    """Refuse a scenario whose ``config`` was changed in memory after :func:`load`: a run
    records the file, its hash and the overrides, which would not describe it (and parts
    of the config, such as the gains, were built into the scenario at load and would not
    even take effect)."""
    if scn.loaded_config and scn.config.model_dump_json() != scn.loaded_config:
        raise InputError("the scenario's config was changed after it was loaded: a run records the file, its hash and "
                         "its overrides, which would not describe it; give the change as an override instead "
                         "(cv.load(path, ['key=value']) or cv.run(scenario, ['key=value']))", file=str(scn.path))


def with_overrides(scn: Scenario, overrides: Overrides) -> Scenario:
    """``scn`` with further ``--set`` items applied: its file loaded again with its own
    overrides, then ``overrides``, through the same validation as ``--set``. Refused when
    the file is gone or changed since ``scn`` was loaded (the run would not be ``scn``'s).
    A scenario built in code has its data changed instead, and keeps its path and hash:
    ``scn.to_toml(scn.path)`` writes the file that the run's record (path, hash,
    overrides) then names, as :func:`cladp_verify.export_policy` needs."""
    check_unchanged(scn)
    items = override_items(overrides)
    if not items:
        return scn
    if scn.in_code:                 # its data changed; its path and hash still the scenario's, as a file's are
        data = copy.deepcopy(scn.data)
        _apply(data, items, IN_CODE)
        new = Scenario.from_dict(data, scn.path.parent)
        new.path, new.sha256, new.overrides = scn.path, scn.sha256, [*scn.overrides, *items]
        return new
    if not scn.path.is_file():
        raise InputError("overrides need the loaded scenario's file, which is not there any more; load the scenario "
                         "again", file=str(scn.path))
    new = load(scn.path, [*scn.overrides, *items])
    if new.sha256 != scn.sha256:
        raise InputError("the scenario file changed since it was loaded, so overrides cannot be applied to the loaded "
                         "scenario; load it again (cv.load) to run what the file says now", file=str(scn.path))
    return new


def _expressions(cfg: ScenarioConfig, file: str
                 ) -> tuple[dict[str, sp.Symbol], dict[str, sp.Expr], ControlAffineModel]:
    """The symbols, definitions and SymPy matrices of the system's expressions."""
    s = cfg.system
    symbols = {name: sp.Symbol(name, real=True) for name in s.states}
    size = Size()                       # every expression's tree size, definitions substituted
    defs = parse_definitions(s.definitions, symbols, file, size=size)
    scope = {**symbols, **defs}
    parsed: list[tuple[str, sp.Expr]] = []

    def one(v: Expr, key: str) -> sp.Expr:
        parsed.append((key, parse(v, scope, file, key, size=size)))
        return parsed[-1][1]

    def mat(rows: list[list[Expr]], key: str) -> sp.Matrix:
        return sp.Matrix([[one(v, f"{key}.{i}.{j}") for j, v in enumerate(r)] for i, r in enumerate(rows)])

    def vec(items: list[Expr], key: str) -> sp.Matrix:
        return sp.Matrix([one(v, f"{key}.{i}") for i, v in enumerate(items)])
    f0 = sp.zeros(len(s.states), 1) if s.f0 is None else vec(s.f0, "system.f0")
    Y, g, basis = mat(s.Y, "system.Y"), mat(s.g, "system.g"), vec(s.basis, "system.basis")
    check_total(parsed, size, file)     # before the model differentiates any of them
    return symbols, defs, ControlAffineModel(list(symbols.values()), f0, Y, g, basis)


def _basis_warnings(model: ControlAffineModel, file: str) -> list[str]:
    """The paper assumes sigma(0) = 0 and sigma'(0) = 0 (Assumption ass:ADPLearnCond's setting)."""
    origin = {sym: 0 for sym in model.symbols}
    out = []
    for i, term in enumerate(model.basis):
        grad = [sp.diff(term, sym).subs(origin) for sym in model.symbols]
        if term.subs(origin) != 0 or any(gv != 0 for gv in grad):
            out.append(f"{file} [system.basis.{i}]: {term} is nonzero or has a nonzero gradient at the "
                       "origin; the paper assumes sigma(0) = 0 and sigma'(0) = 0")
    return out


MAX_MODELS = 32
"""Models :func:`_model` keeps in a process: the runs of a sweep load one scenario with other
gains, initial states and plant parameters, and the same ``[system]``."""
_MODELS: dict[tuple[str, str], tuple[dict[str, sp.Symbol], dict[str, sp.Expr], ControlAffineModel, list[str]]] = {}


def _model(cfg: ScenarioConfig, file: str
           ) -> tuple[dict[str, sp.Symbol], dict[str, sp.Expr], ControlAffineModel, list[str]]:
    """:func:`_expressions` and :func:`_basis_warnings` of ``cfg.system``, built once per
    process for each ``[system]`` table (its validated form, as JSON, is the key: the model
    is a function of it alone). The model and its compiled programs are only read after
    they are built, so the scenarios of one ``[system]`` share them; each gets its own copy
    of the warnings."""
    key = (file, cfg.system.model_dump_json())
    if key not in _MODELS:
        symbols, defs, model = _expressions(cfg, file)
        if len(_MODELS) >= MAX_MODELS:
            _MODELS.clear()
        _MODELS[key] = symbols, defs, model, _basis_warnings(model, file)
    symbols, defs, model, warnings = _MODELS[key]
    return dict(symbols), dict(defs), model, list(warnings)


def build(cfg: ScenarioConfig, path: Path, sha256: str, file: str | None = None) -> Scenario:
    """Turn a validated config into a :class:`Scenario` (expressions, matrices, FMU names);
    ``file`` is what errors name (the path by default)."""
    file = str(path) if file is None else file
    symbols, defs, model, warnings = _model(cfg, file)
    gc, M = cfg.gains, cfg.matrices
    gains = Gains(eta_c1=gc.eta_c1, eta_c2=gc.eta_c2, eta_a1=gc.eta_a1, eta_a2=gc.eta_a2, beta=gc.beta,
                  nu=gc.nu, Gamma_bar=gc.Gamma_bar, k_theta=gc.k_theta, k_x=M["k_x"], Gamma_theta=M["Gamma_theta"])
    system = None
    if cfg.plant.fmu is None:
        fmu_path, system = _system(cfg, path)
    else:
        fmu_path = (path.parent / cfg.plant.fmu).resolve() if not Path(cfg.plant.fmu).is_absolute() else Path(cfg.plant.fmu)
        if not fmu_path.exists():
            raise InputError(f"FMU not found: {fmu_path}", key="plant.fmu")
        from .fmu.build import checked_fmu
        try:
            checked_fmu(fmu_path)           # a FIFO, a device, a huge archive, a folder holding a FIFO: refused
        except InputError as e:
            raise InputError(f"{e.file}: {e.message}", key="plant.fmu") from None
    if cfg.plant.parameter_files:
        from . import ssv
        merged: dict[str, float] = {}
        for i, f in enumerate(cfg.plant.parameter_files):
            merged.update(ssv.read(path.parent / f if not Path(f).is_absolute() else Path(f), f"plant.parameter_files.{i}"))
        cfg.plant.parameters = {**merged, **cfg.plant.parameters}
    state_vars = [cfg.plant.variables.get(x, x) for x in cfg.system.states]
    input_vars = [cfg.plant.variables.get(u, u) for u in cfg.system.inputs]
    _check_fmu_names(cfg, fmu_path, state_vars, input_vars, system)
    N = cfg.extrapolation.size()
    if N < model.L:
        warnings.append(f"{file} [extrapolation]: {N} points for {model.L} basis terms; the rank condition "
                        "eq:PEFreeCond cannot hold with fewer points than basis terms")
    return Scenario(cfg, path, sha256, model, np.asarray(cfg.system.Q, float), np.asarray(cfg.system.R, float),
                    gains, M["Gamma0"], fmu_path, state_vars, input_vars, symbols, defs, warnings, system=system)


def _system(cfg: ScenarioConfig, path: Path) -> tuple[Path, Any]:
    """``(path, SystemSpec)`` of a plant made of several FMUs: the SSP file, or the
    scenario's components and connections (path: the scenario file)."""
    from .fmu import system
    if cfg.plant.ssp is not None:
        ssp = (path.parent / cfg.plant.ssp).resolve()
        if not ssp.exists():
            raise InputError(f"SSP not found: {ssp}", key="plant.ssp")
        spec = system.read_ssp(ssp)
        spec.schedule = cfg.plant.schedule
        return ssp, system.with_kinds(spec, cfg.plant, dict(cfg.plant.kinds), "plant.kinds.{}".format)
    spec = system.from_scenario([(c.name, c.fmu) for c in cfg.plant.components], list(cfg.plant.connections),
                                path.parent, cfg.plant.schedule)
    spec.origin, spec.name = path, path.stem
    keys = {c.name: f"plant.components.{i}.kind" for i, c in enumerate(cfg.plant.components)}
    return path, system.with_kinds(spec, cfg.plant, {c.name: c.kind for c in cfg.plant.components if c.kind},
                                   keys.get)


def _check_fmu_names(cfg: ScenarioConfig, fmu_path: Path, state_vars: list[str], input_vars: list[str],
                     system: Any = None) -> None:
    """Every FMU variable the scenario names must exist and play the part the scenario
    gives it, checked from the model description alone (nothing is extracted or compiled):
    structural parameters, the kind, states, inputs, the initial state and parameters. A
    system is checked as a whole first (:func:`cladp_verify.fmu.system.facts`) and then
    as one FMU whose variables are ``component.variable``."""
    from .fmu.info import read_info
    if system is not None:
        from .fmu.system import facts
        system.parameters = {**system.parameters, **cfg.plant.parameters}
        system.inputs = tuple(input_vars)
        info = facts(system, cfg.plant.kind, tuple(input_vars)).info
    else:
        info = read_info(fmu_path, fmu_path)
    if cfg.plant.structural:
        _check_structural(cfg, info)
        info = read_info(fmu_path, fmu_path, cfg.plant.structural)
    if cfg.plant.kind not in info.kinds:
        kinds = " and ".join("Model Exchange" if k == "ME" else "Co-Simulation" for k in info.kinds)
        raise InputError(f"the FMU offers only {kinds}; set plant.kind = \"{info.kinds[0]}\"", key="plant.kind")
    _check_distinct(cfg, info, state_vars, input_vars)
    for ctrl_name, var in zip(cfg.system.states, state_vars):
        v = _resolve(info, var, f"plant.variables.{ctrl_name}")
        if var not in info.states and v.causality != "output":
            raise InputError(f"{var!r} is neither a continuous state nor an output of the FMU (causality "
                             f"{v.causality}); the controller measures its state there. Continuous states: "
                             f"{', '.join(info.states) or 'none'}; outputs: {', '.join(info.outputs) or 'none'}",
                             key=f"plant.variables.{ctrl_name}")
        if cfg.plant.x0 is not None:
            _check_initial(cfg, info, ctrl_name, var, v)
    for ctrl_name, var in zip(cfg.system.inputs, input_vars):
        v = _resolve(info, var, f"plant.variables.{ctrl_name}")
        if v.causality != "input":
            raise InputError(f"{var!r} has causality {v.causality!r}; a control input must be an input of the FMU "
                             f"(inputs: {', '.join(info.inputs) or 'none'})", key=f"plant.variables.{ctrl_name}")
    for name in cfg.plant.parameters:
        par = _resolve(info, name, f"plant.parameters.{name}")
        if not par.settable_before_init or par.causality == "structuralParameter":
            raise InputError(f"{name!r} cannot be set before initialization (causality {par.causality}, variability "
                             f"{par.variability}, initial {par.initial}); plant.parameters takes parameters, inputs "
                             "and variables with a start value", key=f"plant.parameters.{name}")


def _check_distinct(cfg: ScenarioConfig, info: FMUInfo, state_vars: list[str], input_vars: list[str]) -> None:
    """Every mapped state and input is its own FMU variable: two of them on one value
    reference (the same name, or aliases in the model description) would read one value
    as two states, or write two inputs into one. A parameter of ``plant.parameters`` may
    not share one with a mapped state when ``plant.x0`` sets that state, nor with another
    parameter given a different value."""
    claimed: dict[tuple[int, int | None], tuple[str, str]] = {}      # (vr, element) -> (role, name)

    def claim(name: str, role: str, key: str) -> None:
        var, element = _resolve(info, name, key), info.resolve(name)[1]
        ref = (var.vr, element)
        if ref in claimed:
            other_role, other = claimed[ref]
            same = "is" if other == name else f"and {other!r} (aliases in the FMU) are"
            raise InputError(f"{name!r} {same} one FMU variable (value reference {var.vr}"
                             f"{'' if element is None else f', element {element}'}), mapped to {other_role} and to "
                             f"{role}; each state and input needs its own variable", key=key)
        claimed[ref] = (role, name)
    for ctrl_name, var in zip(cfg.system.states, state_vars):
        claim(var, f"the state {ctrl_name}", f"plant.variables.{ctrl_name}")
    for ctrl_name, var in zip(cfg.system.inputs, input_vars):
        claim(var, f"the input {ctrl_name}", f"plant.variables.{ctrl_name}")
    _check_parameter_aliases(cfg, info, {ref: name for ref, (role, name) in claimed.items() if "state" in role})


def _check_parameter_aliases(cfg: ScenarioConfig, info: FMUInfo, states: dict[tuple[int, int | None], str]) -> None:
    """Parameters on one value reference with different values, or on a state ``plant.x0`` sets."""
    given: dict[tuple[int, int | None], tuple[str, float]] = {}
    for name, value in cfg.plant.parameters.items():
        key = f"plant.parameters.{name}"
        var, element = _resolve(info, name, key), info.resolve(name)[1]
        ref = (var.vr, element)
        if cfg.plant.x0 is not None and ref in states:
            raise InputError(f"{name!r} is the FMU variable of the state mapped to {states[ref]!r} (value reference "
                             f"{var.vr}), which plant.x0 sets too; leave one of them out", key=key)
        if ref in given and given[ref][1] != value:
            raise InputError(f"{name!r} and {given[ref][0]!r} are one FMU variable (value reference {var.vr}, aliases "
                             f"in the FMU) given two values, {value!r} and {given[ref][1]!r}", key=key)
        given[ref] = (name, value)


def _resolve(info: FMUInfo, name: str, key: str) -> VariableInfo:
    try:
        return info.resolve(name, key)[0]
    except InputError as e:
        raise InputError(e.message, key=key) from None


def _check_structural(cfg: ScenarioConfig, info: FMUInfo) -> None:
    for name in cfg.plant.structural:
        if name not in info.structural:
            have = ", ".join(info.structural) or "none (structural parameters are FMI 3.0)"
            raise InputError(f"{name!r} is not a structural parameter of the FMU (it has: {have})",
                             key=f"plant.structural.{name}")


def _check_initial(cfg: ScenarioConfig, info: FMUInfo, ctrl_name: str, var: str, v: VariableInfo) -> None:
    """``plant.x0`` goes in as start values where the FMU takes them, else (Model
    Exchange) with SetContinuousStates after initialization; Co-Simulation cannot."""
    if v.accepts_start or (cfg.plant.kind == "ME" and var in info.states):
        return
    if cfg.plant.kind == "CS":
        like = info.start_like_parameters(var)
        hint = (f"; the FMU's parameters {', '.join(like)} look like start values: set them in plant.parameters "
                "instead" if like else "")
        raise InputError(f"plant.x0 cannot start this Co-Simulation FMU at x0: {var!r} takes no start value "
                         f"(initial = {v.initial or 'calculated'}) and a Co-Simulation FMU's states cannot be set"
                         f"{hint}; or use plant.kind = \"ME\" where the FMU has it, or leave plant.x0 out",
                         key="plant.x0")
    raise InputError(f"plant.x0 cannot be written to {var!r} (initial = {v.initial or 'calculated'}, not a continuous "
                     f"state); map {ctrl_name} to a continuous state or a variable with a start value, or leave "
                     "plant.x0 out to start from the FMU's own start values", key="plant.x0")


def _design(scn: Scenario) -> tuple[np.ndarray, dict[str, Any]]:
    """E-optimal points from the candidate cloud at the initial estimates, with the
    relaxation bound and a grid of about the same size for comparison."""
    from . import design
    from .extrapolation import PointTerms
    e, n, cfg = scn.config.extrapolation, scn.model.n, scn.config
    assert e.candidates is not None and e.count is not None     # the schema's check: e-optimal needs both
    cand = _points(e.candidates, n)
    Rinv = np.linalg.inv(scn.R)
    ini = cfg.initial

    def info(X: np.ndarray) -> np.ndarray:
        return design.information(PointTerms.build(scn.model, X, scn.Q, Rinv), Rinv, np.asarray(ini.theta, float),
                                  np.asarray(ini.Wa, float), scn.Gamma0, scn.gains.nu)
    res = design.e_optimal(info(cand), e.count)
    chosen = cand[res["chosen"]]
    k = max(2, int(round(e.count ** (1.0 / n))))
    G = extrapolation.grid(cand.min(axis=0), cand.max(axis=0), k)
    res.update(candidates=len(cand), count=e.count, grid_points=len(G),
               grid_lambda_min=float(np.linalg.eigvalsh(info(G).sum(axis=0))[0]))
    return chosen, res


def _points(e: CandidatesConfig, n: int) -> np.ndarray:
    """The point set of ``e`` (its keys were checked by the schema)."""
    if e.kind == "grid":
        return extrapolation.grid(e.lower, e.upper, e.per_axis)
    if e.kind == "box":
        assert e.count is not None
        return extrapolation.box(e.lower, e.upper, e.count, e.seed)
    if e.kind == "ball":
        assert e.count is not None and e.radius is not None
        return extrapolation.ball(e.center if e.center is not None else [0.0] * n, e.radius, e.count, e.seed)
    return np.asarray(e.points, float).reshape(-1, n)
