"""The scenario schema: pydantic models, one per TOML table, each key described.

Type, range and unknown-key checks are pydantic's; every cross-field rule is a validator on
the model it belongs to (a table's own rules on that table, rules that relate tables on
:class:`ScenarioConfig`). A rule raises :class:`~cladp_verify.errors.InputError` with the
dotted key, and :func:`cladp_verify.scenario.load` adds the file and line. The scenario-key
reference of the docs is generated from this module (:func:`reference_markdown`).
"""
from __future__ import annotations

import re
import typing
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, field_validator, model_validator

from . import integrators
from . import laws as law_registry
from .errors import InputError
from .gatekinds import GateConfig, requirement_error

Expr = str | float | int
Matrixish = float | list[float] | list[list[float]]


MAX_STEPS = 100_000_000        # duration / dt
MAX_POINTS = 100_000           # extrapolation points and candidates
MAX_HISTORY = 10_000           # history.size
MAX_INTEGRAL_STEPS = 10_000    # history.integral_window / dt
MAX_MESH_STEPS = 2_000_000     # optimal_control: horizon / mesh * 2^refinements


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False, allow_inf_nan=False)


def _vector(value, n: int, key: str, what: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != (n,):
        raise InputError(f"expected {n} values ({what}), got {a.size}", key=key)
    return a


def matrix(value, n: int, key: str) -> np.ndarray:
    """A scalar (times I), a list (the diagonal) or an n x n matrix."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return float(a) * np.eye(n)
    if a.ndim == 1 and a.shape == (n,):
        return np.diag(a)
    if a.shape == (n, n):
        return a
    raise InputError(f"expected a scalar, {n} diagonal entries or a {n}x{n} matrix, got shape {a.shape}", key=key)


def check_spd(M: np.ndarray, key: str) -> None:
    if not np.allclose(M, M.T, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max())):
        raise InputError("must be symmetric", key=key)
    lam = np.linalg.eigvalsh(M)[0]
    if lam <= 0:
        raise InputError(f"must be positive definite (smallest eigenvalue {lam:.3g})", key=key)


class SystemConfig(_Strict):
    """The controller's model ``xdot = f0(x) + Y(x) theta + g(x) u``, its cost and basis."""

    states: list[str] = Field(min_length=1, description="names of the controller's states, in order")
    inputs: list[str] = Field(min_length=1, description="names of the control inputs")
    parameters: list[str] = Field(default_factory=list, description="names of the unknown drift parameters theta")
    definitions: dict[str, Expr] = Field(default_factory=dict, description="named intermediate expressions, "
                                         "usable in the expressions below")
    f0: list[Expr] | None = Field(None, description="known part of the drift, one expression per state "
                                  "(default 0)")
    Y: list[list[Expr]] = Field(description="regressor, states x parameters, expressions")
    g: list[list[Expr]] = Field(description="input matrix, states x inputs, expressions")
    Q: list[list[float]] = Field(description="state cost, symmetric positive definite, states x states")
    R: list[list[float]] = Field(description="input cost, symmetric positive definite, inputs x inputs")
    basis: list[Expr] = Field(min_length=1, description="value-function basis sigma(x) of eq:V*NN, "
                              "one expression per term")

    @model_validator(mode="after")
    def _rules(self):
        names = self.states + self.inputs + self.parameters
        for name in names:
            if not name.isidentifier():
                raise InputError(f"{name!r} is not a valid name", key="system.states")
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise InputError(f"names used twice: {', '.join(sorted(dup))}", key="system")
        if not self.parameters:
            raise InputError("at least one unknown parameter is needed for the identifier", key="system.parameters")
        n, m, p = len(self.states), len(self.inputs), len(self.parameters)
        for key, rows, shape, cols in (("Y", self.Y, (n, p), "parameters"), ("g", self.g, (n, m), "inputs")):
            if len(rows) != shape[0] or any(len(r) != shape[1] for r in rows):
                got = f"{len(rows)}x{len(rows[0]) if rows else 0}"
                raise InputError(f"expected a {shape[0]}x{shape[1]} matrix (states x {cols}), got {got}",
                                 key=f"system.{key}")
        if self.f0 is not None and len(self.f0) != n:
            raise InputError(f"expected {n} entries (one per state), got {len(self.f0)}", key="system.f0")
        for key, M, k in (("Q", self.Q, n), ("R", self.R, m)):
            a = np.asarray(M, float) if M and all(len(r) == len(M[0]) for r in M) else np.zeros((0, 0))
            if a.shape != (k, k):
                raise InputError(f"expected {k}x{k}, got {a.shape[0]}x{a.shape[1] if a.ndim > 1 else 0}",
                                 key=f"system.{key}")
            check_spd(a, f"system.{key}")
            lam = np.linalg.eigvalsh(a)
            if lam[0] < 1e-12 * lam[-1] or lam[0] < 1e-100:
                raise InputError(f"is too badly conditioned (eigenvalues from {lam[0]:.3g} to {lam[-1]:.3g}): its "
                                 "inverse is not finite in double precision", key=f"system.{key}")
        return self


class ComponentConfig(_Strict):
    """One FMU of a plant made of several (``[[plant.components]]``)."""

    name: str = Field(description="the component's name, an identifier: its variables are `name.variable`")
    fmu: str = Field(description="path of its .fmu (or unzipped folder), relative to the scenario file")
    kind: Literal["ME", "CS"] | None = Field(None, description="with plant.kind = \"CS\": `\"ME\"` integrates "
                                             "this component's states inside each master step (a mixed system), "
                                             "`\"CS\"` (the default) steps it")


class PlantConfig(_Strict):
    """The plant: an FMU, or a system of FMUs (an SSP file, or components and connections), how it is driven,
    and which of its variables are the system's."""

    fmu: str | None = Field(None, description="path of the .fmu (or unzipped folder), relative to the scenario "
                            "file; or give `ssp`, or `components` and `connections`")
    ssp: str | None = Field(None, description="a system of FMUs: path of an SSP 1.0 file (its components, "
                            "connections and parameter bindings), relative to the scenario file; variables are named "
                            "`component.variable`")
    components: list[ComponentConfig] = Field(default_factory=list, description="a system of FMUs given here: "
                                              "`[[plant.components]]` tables of `name` (an identifier; its variables "
                                              "are `name.variable`), `fmu` (relative to the scenario file) and, "
                                              "optionally, `kind`: `\"ME\"` in a system run in Co-Simulation "
                                              "integrates that component inside each master step (a mixed system)")
    connections: list[tuple[str, str]] = Field(default_factory=list, description="the components' connections, "
                                               "each `[\"component.output\", \"component.input\"]`")
    schedule: Literal["gauss-seidel", "jacobi"] = Field("gauss-seidel", description="a system in Co-Simulation: "
                                                        "`gauss-seidel`, the components stepped in dependency order, "
                                                        "each from its predecessors' outputs at the end of the step; "
                                                        "`jacobi`, all from the outputs at its start")
    kind: Literal["ME", "CS"] = Field("ME", description="Model Exchange (the master integrates) or Co-Simulation "
                                      "(the FMU steps itself)")
    kinds: dict[str, Literal["ME", "CS"]] = Field(default_factory=dict, description="an SSP's components that "
                                                  "run in another kind than plant.kind, `{ name = \"ME\" }`: as "
                                                  "`kind` of `[[plant.components]]`")
    # the registry's names, a Literal pydantic builds at import; mypy takes no computed Literal
    integrator: Literal[integrators.NAMES] = Field(  # type: ignore[valid-type]
        "euler", description="master integrator: " + "; ".join(
            f"`{k}` ({c.summary})" for k, c in integrators.INTEGRATORS.items()))
    rtol: float = Field(1e-8, gt=0, description="relative tolerance of the scipy integrators")
    atol: float = Field(1e-10, gt=0, description="absolute tolerance of the scipy integrators")
    variables: dict[str, str] = Field(default_factory=dict, description="system name -> FMU variable "
                                      "(`name` or `name[k]`), where they differ")
    parameters: dict[str, float] = Field(default_factory=dict, description="FMU parameters set before "
                                         "initialization (the true plant); array elements as `name[k]`")
    parameter_files: list[str] = Field(default_factory=list, description="SSV parameter files (SSP 1.0 "
                                       "ssv:ParameterSet), relative to the scenario; plant.parameters override them")
    structural: dict[str, int] = Field(default_factory=dict, description="FMI 3.0 structural parameters (array "
                                       "sizes such as `n`), set in Configuration Mode before anything else")
    x0: list[float] | None = Field(None, description="initial state, one per system state (default: the FMU's "
                                   "start values): written as start values, or for states without one (initial = "
                                   "calculated) with SetContinuousStates after initialization (Model Exchange)")
    divergence_limit: float = Field(1e6, gt=0, description="a run stops as diverged when ||x|| exceeds this")

    @model_validator(mode="after")
    def _one_plant(self):
        given = [k for k, v in (("fmu", self.fmu), ("ssp", self.ssp), ("components", self.components)) if v]
        if len(given) != 1:
            raise InputError("give exactly one of plant.fmu, plant.ssp and plant.components" +
                             (f", not {' and '.join(given)}" if given else ""), key=f"plant.{(given or ['fmu'])[-1]}")
        if self.kinds and not self.ssp:
            raise InputError("plant.kinds names an SSP's components; give each [[plant.components]] its kind",
                             key="plant.kinds")
        if self.connections and not self.components:
            raise InputError("connections wire plant.components; an SSP file has its own", key="plant.connections")
        if self.structural and not self.fmu:
            raise InputError("structural parameters are set on one FMU, not on a system", key="plant.structural")
        return self


def _variants(key: str) -> str:
    return "; ".join(f"`{v.name}`, {v.summary}" for v in law_registry.VARIANTS[key].values())


class ControllerConfig(_Strict):
    """Which laws the controller runs."""

    algorithm: str = Field(
        "cl", json_schema_extra={"choices": list(law_registry.BUILTIN), "or": "a registered law"},
        description="the controller law: one of the [controller laws](#controller-laws) below, or a law a package "
        f"registers with an entry point of the group `{law_registry.GROUP}`")
    laws: Literal[law_registry.variant_names("laws")] = Field(  # type: ignore[valid-type]
        "paper", description="the identifier and gain laws: " + _variants("laws"))
    actor: Literal[law_registry.variant_names("actor")] = Field(  # type: ignore[valid-type]
        "full", description="the actor law: " + _variants("actor"))
    derivatives: Literal["savitzky-golay", "exact"] = Field("savitzky-golay", description="state derivatives "
                                                            "for the history stack: filtered, or the FMU's (ME only)")
    identifier: Literal["derivative", "integral"] = Field(
        "derivative", description="what the history stack of eq:ThetaUpdate stores: `derivative`, samples "
        "xdot - f0 - g u = Y theta with xdot from controller.derivatives (a Savitzky-Golay estimate is paired with "
        "f0, Y and g u filtered as the loop held them over each step, the published-code laws excepted); "
        "`integral`, integral concurrent learning (Parikh, Kamalapurkar and Dixon, 2019): means over "
        "history.integral_window of Y, f0 and g u and (x(t) - x(t - Delta)) / Delta, no state derivatives")
    divergence_limit: float = Field(1e6, gt=0, description="a run stops as diverged when a weight or parameter "
                                    "estimate exceeds this in magnitude")
    learning: bool = Field(True, description="false: a frozen policy, u = the policy of eq:Vu with initial.Wa (plus "
                           "the probe), nothing adapting; how a learned policy (cladp-verify export) is checked on "
                           "the plant, and verified, on its own")
    kernel: Literal["c", "numpy"] = Field("c", description="the controller's right-hand side, history stack and "
                                          "sampler compiled from the scenario's expressions (C, cached; used when a "
                                          "C compiler is found and the law has a compiled kernel, else numpy with a "
                                          "warning), or the NumPy reference")

    @field_validator("algorithm")
    @classmethod
    def _known_law(cls, name: str) -> str:
        law_registry.get(name)           # an unknown name, or an entry point that is not a well-formed Law
        return name


class GainsConfig(_Strict):
    """Gains of eq:observer, eq:ThetaUpdate, eq:criticupdate and eq:actorupdate."""

    eta_c1: float = Field(gt=0, description="critic gain on the trajectory's Bellman error")
    eta_c2: float = Field(gt=0, description="critic gain on the extrapolated Bellman errors")
    eta_a1: float = Field(gt=0, description="actor gain towards the critic")
    eta_a2: float = Field(0.0, ge=0, description="actor leakage (positive for the full actor law)")
    beta: float = Field(gt=0, description="forgetting factor of the least-squares gain Gamma")
    nu: float = Field(gt=0, description="normalization gain of rho = 1 + nu omega' Gamma omega")
    Gamma_bar: float = Field(gt=0, description="saturation bound of ||Gamma||")
    Gamma0: Matrixish = Field(description="initial Gamma: scalar, diagonal or L x L")
    k_theta: float = Field(gt=0, description="concurrent-learning gain of the parameter update")
    Gamma_theta: Matrixish = Field(description="parameter adaptation gain: scalar, diagonal or p x p")
    k_x: Matrixish = Field(description="observer gain: scalar, diagonal or n x n")
    f1: float = Field(1.0, ge=0, description="PE baseline: actor tuning gain F1 = f1 (1, ..., 1) (published law)")
    f2: float = Field(1.0, gt=0, description="PE baseline: actor tuning gain F2 = f2 I")


class ProbingConfig(_Strict):
    """A probing signal ``sum_k a_k sin(w_k t + phi_k)`` added to every input."""

    amplitudes: list[float] = Field(min_length=1, description="a_k")
    frequencies: list[float] = Field(min_length=1, description="w_k, rad/s")
    phases: list[float] | None = Field(None, description="phi_k (default 0)")
    decay: float | None = Field(None, gt=0, description="multiply by exp(-t/decay)")
    off_time: float | None = Field(None, ge=0, description="zero from this time on")

    @model_validator(mode="after")
    def _lengths(self):
        if len(self.frequencies) != len(self.amplitudes) or (
                self.phases is not None and len(self.phases) != len(self.amplitudes)):
            raise InputError("amplitudes, frequencies (and phases) need the same length", key="probing.frequencies")
        return self


class InitialConfig(_Strict):
    """Initial estimates."""

    Wc: list[float] = Field(description="critic weights, one per basis term")
    Wa: list[float] = Field(description="actor weights, one per basis term")
    theta: list[float] = Field(description="parameter estimates, one per parameter")
    x_hat: list[float] | None = Field(None, description="observer state (default 0)")


class HistoryConfig(_Strict):
    """The history stack of eq:RankCond and its derivative estimate."""

    size: int = Field(30, gt=0, le=MAX_HISTORY, description="number of stored samples M")
    savgol_window: int = Field(9, gt=2, description="Savitzky-Golay window (odd)")
    savgol_order: int = Field(5, gt=0, description="Savitzky-Golay polynomial order")
    integral_window: float = Field(0.1, gt=0, description="controller.identifier = \"integral\": the window "
                                   "Delta (s), whole master steps (rounded, at least one, at most "
                                   f"{MAX_INTEGRAL_STEPS} samples)")
    start: float = Field(0.0, ge=0, description="the stack takes samples from this time on (s); the "
                         "Savitzky-Golay window fills from then, so that measurements before it (a settling "
                         "sensor, the zero input an FMI master gives before its first exchange) never reach "
                         "eq:RankCond")

    @model_validator(mode="after")
    def _window(self):
        if self.savgol_window % 2 == 0 or self.savgol_window <= self.savgol_order:
            raise InputError("must be odd and larger than history.savgol_order", key="history.savgol_window")
        return self


class CandidatesConfig(_Strict):
    """A generated point set: a grid, or seeded samples in a box or a ball."""

    kind: Literal["grid", "box", "ball"] = Field(description="grid, uniform in a box, or uniform in a ball")
    lower: list[float] | None = Field(None, description="grid, box: lower corner")
    upper: list[float] | None = Field(None, description="grid, box: upper corner")
    per_axis: int | list[int] | None = Field(None, description="grid: points per axis (one number or one per axis)")
    count: int | None = Field(None, gt=0, description="box, ball: number of points; e-optimal: points chosen")
    seed: int = Field(0, description="box, ball: seed of the samples")
    center: list[float] | None = Field(None, description="ball: center (default the origin)")
    radius: float | None = Field(None, gt=0, description="ball: radius")

    _NEEDS: typing.ClassVar[dict] = {"grid": ("lower", "upper", "per_axis"), "box": ("lower", "upper", "count"),
                                     "ball": ("radius", "count"), "list": ("points",),
                                     "e-optimal": ("candidates", "count")}

    def size(self) -> int:
        """How many points the set has."""
        if self.kind == "grid":
            assert self.lower is not None               # each kind's keys are required (check)
            return int(np.prod(np.broadcast_to(np.asarray(self.per_axis, int), (len(self.lower),))))
        if self.kind == "list":
            return len(self.points)
        assert self.count is not None
        return int(self.count)

    def check(self, n: int, key: str) -> None:
        """Required keys of the kind, one coordinate per state, and at most MAX_POINTS points."""
        for k in self._NEEDS[self.kind]:
            if getattr(self, k) is None:
                raise InputError(f"{key}.kind = {self.kind!r} needs {k}", key=f"{key}.{k}")
        if self.kind == "grid" and isinstance(self.per_axis, list) and len(self.per_axis) != n:
            raise InputError(f"expected {n} values (one per state), got {len(self.per_axis)}", key=f"{key}.per_axis")
        if self.kind in ("grid", "box", "ball", "list"):
            size = self.size() if self.kind != "grid" else int(np.prod(np.broadcast_to(
                np.asarray(self.per_axis, float), (n,))))
            if size > MAX_POINTS:
                raise InputError(f"{size} points is more than the limit of {MAX_POINTS}",
                                 key=f"{key}.{'per_axis' if self.kind == 'grid' else 'count'}")
        for k in ("lower", "upper", "center"):
            if getattr(self, k, None) is not None:
                _vector(getattr(self, k), n, f"{key}.{k}", "one per state")
        if self.kind == "grid" and isinstance(self.per_axis, list):
            _vector(self.per_axis, n, f"{key}.per_axis", "one per state")


class ExtrapolationConfig(CandidatesConfig):
    """The extrapolation points of Assumption ass:ADPLearnCond: a generated set, an
    explicit list, or an E-optimal choice of `count` points from `candidates`."""

    # two kinds more than a candidate set (pydantic allows the wider field; mypy does not)
    kind: Literal["grid", "box", "ball", "list", "e-optimal"] = Field(  # type: ignore[assignment]
        description="grid, box, ball, an explicit list, or e-optimal (count points chosen from candidates)")
    candidates: CandidatesConfig | None = Field(None, description="e-optimal: the candidate set")
    points: list[list[float]] | None = Field(None, description="list: the points, one row per point")

    def check(self, n: int, key: str) -> None:
        super().check(n, key)
        if self.kind == "list" and any(len(p) != n for p in self.points or []):
            raise InputError(f"each point needs {n} coordinates", key=f"{key}.points")
        if self.kind == "e-optimal":
            assert self.candidates is not None and self.count is not None     # required (super().check)
            self.candidates.check(n, f"{key}.candidates")
            if self.count > self.candidates.size():
                raise InputError(f"count {self.count} exceeds the {self.candidates.size()} candidates",
                                 key=f"{key}.count")


class ReferenceConfig(_Strict):
    """What the run is judged against."""

    source: Literal["analytic", "lqr", "weights"] = Field(description="an expression for V*, the LQR solution of "
                                                          "the FMU's linearization, or given weights")
    value: str | None = Field(None, description="analytic: V*(x) as an expression")
    weights: list[float] | None = Field(None, description="weights: one per basis term")
    theta: list[float] | None = Field(None, description="the true parameters, one per parameter")
    fit_box: float = Field(1.0, gt=0, description="half-width of the box where V* is projected onto the basis")

    @model_validator(mode="after")
    def _needs(self):
        if self.source == "analytic" and not self.value:
            raise InputError('reference.source = "analytic" needs reference.value (an expression for V*)',
                             key="reference.value")
        if self.source == "weights" and self.weights is None:
            raise InputError('reference.source = "weights" needs reference.weights', key="reference.weights")
        return self


class VerificationConfig(_Strict):
    """The verification engine (conditions, certificates) after the run."""

    enabled: bool = Field(False, description="run the verification engine")
    chi: Literal["ball", "box"] = Field("ball", description="shape of the compact set chi of the analysis")
    radius: float | None = Field(None, gt=0, description="ball: radius (default 1.05 x the trajectory's largest "
                                 "||x||)")
    lower: list[float] | None = Field(None, description="box: lower corner")
    upper: list[float] | None = Field(None, description="box: upper corner")
    samples: int = Field(20000, gt=0, le=1_000_000, description="samples of chi for the sampled suprema")
    seed: int = Field(0, description="seed of the samples")
    warmup: float = Field(1.0, ge=0, description="the constants are taken over t >= warmup")
    time_limit: float = Field(60.0, gt=0, le=86400, description="seconds of wall-clock time the region-of-attraction "
                              "certificate may take; past it the search stops and says 'not certified within N s', "
                              "keeping the largest level proven by then")

    @model_validator(mode="after")
    def _box(self):
        if self.chi == "box" and (self.lower is None or self.upper is None):
            raise InputError('verification.chi = "box" needs lower and upper', key="verification.chi")
        return self


class OptimalControlConfig(_Strict):
    """The optimal-control reference J*(x0) by direct shooting on the true model."""

    enabled: bool = Field(False, description="compute J*(x0) and the learned policy's realised cost")
    initial_states: list[list[float]] = Field(default_factory=list, description="the x0 rows")
    horizon: float = Field(20.0, gt=0, description="horizon T, s")
    mesh: float = Field(0.04, gt=0, description="control mesh h, s")
    refinements: int = Field(2, ge=1, le=5, description="re-solves on h/2, h/4, ... to check convergence")

    @model_validator(mode="after")
    def _states(self):
        if self.enabled and not self.initial_states:
            raise InputError("optimal_control.enabled needs initial_states", key="optimal_control.initial_states")
        return self


class SweepConfig(_Strict):
    """Defaults of `cladp-verify sweep`."""

    runs: int = Field(20, gt=0, description="number of runs")
    seed: int = Field(0, description="seed of the draws")
    vary: dict[str, str] = Field(default_factory=dict, description="KEY -> SPEC, as --vary")
    time_limit: float | None = Field(None, gt=0, description="seconds after which a run is stopped")


class OutputConfig(_Strict):
    """What a run writes."""

    record_every: int | None = Field(None, gt=0, description="record every k-th step (default: at most 5000 rows)")
    format: Literal["npz", "csv"] = Field("npz", description="time-series format")


class ScenarioConfig(_Strict):
    """A scenario file."""

    name: str = Field(description="the scenario's name (results go to reports/<name>)")
    description: str = Field("", description="one line for reports")
    duration: float = Field(gt=0, description="simulated time, s")
    dt: float = Field(gt=0, description="master step, s")
    time_limit: float | None = Field(None, gt=0, description="wall-clock seconds after which a run is stopped "
                                     "(supervised, as with --time-limit)")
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

    _matrices: dict = PrivateAttr(default_factory=dict)

    @property
    def dims(self) -> tuple[int, int, int, int]:
        """``(n, m, p, L)``: states, inputs, parameters, basis terms."""
        s = self.system
        return len(s.states), len(s.inputs), len(s.parameters), len(s.basis)

    @property
    def matrices(self) -> dict[str, np.ndarray]:
        """``k_x``, ``Gamma_theta`` and ``Gamma0`` as arrays (checked by the validator)."""
        return self._matrices

    @model_validator(mode="after")
    def _gains(self):
        n, _, p, L = self.dims
        g = self.gains
        if self.controller.actor == "full" and g.eta_a2 <= 0:
            raise InputError('must be positive for the paper\'s actor law (controller.actor = "full")',
                             key="gains.eta_a2")
        M = {"k_x": matrix(g.k_x, n, "gains.k_x"), "Gamma_theta": matrix(g.Gamma_theta, p, "gains.Gamma_theta"),
             "Gamma0": matrix(g.Gamma0, L, "gains.Gamma0")}
        for key in ("Gamma_theta", "k_x", "Gamma0"):
            check_spd(M[key], f"gains.{key}")
        if np.linalg.eigvalsh(M["Gamma0"])[-1] > g.Gamma_bar:
            raise InputError("||Gamma0|| must not exceed Gamma_bar (eq:criticupdate)", key="gains.Gamma0")
        self._matrices = M
        return self

    @model_validator(mode="after")
    def _shapes(self):
        n, _, p, L = self.dims
        ini = self.initial
        for key, value, k, what in (("initial.Wc", ini.Wc, L, "one per basis term"),
                                    ("initial.Wa", ini.Wa, L, "one per basis term"),
                                    ("initial.theta", ini.theta, p, "one per parameter"),
                                    ("initial.x_hat", ini.x_hat, n, "one per state"),
                                    ("plant.x0", self.plant.x0, n, "one per state"),
                                    ("reference.weights", self.reference.weights, L, "one per basis term"),
                                    ("reference.theta", self.reference.theta, p, "one per parameter"),
                                    ("verification.lower", self.verification.lower, n, "one per state"),
                                    ("verification.upper", self.verification.upper, n, "one per state")):
            if value is not None:
                _vector(value, k, key, what)
        for j, x in enumerate(self.optimal_control.initial_states):
            _vector(x, n, f"optimal_control.initial_states.{j}", "one per state")
        self.extrapolation.check(n, "extrapolation")
        return self

    @model_validator(mode="after")
    def _limits(self):
        if self.dt > self.duration:
            raise InputError(f"dt = {self.dt:g} is longer than duration = {self.duration:g}: the run would have no "
                             "step", key="dt")
        steps = self.duration / self.dt
        if steps > MAX_STEPS:
            raise InputError(f"duration / dt = {steps:.3g} steps is more than the limit of {MAX_STEPS:.0e}",
                             key="duration")
        oc = self.optimal_control
        if oc.enabled and oc.horizon / oc.mesh * 2 ** oc.refinements > MAX_MESH_STEPS:
            raise InputError(f"horizon / mesh * 2^refinements = {oc.horizon / oc.mesh * 2 ** oc.refinements:.3g} "
                             f"steps is more than the limit of {MAX_MESH_STEPS:.0e}", key="optimal_control.mesh")
        return self

    @model_validator(mode="after")
    def _law(self):
        """What the law of ``controller.algorithm`` needs: its gains, its
        :data:`~cladp_verify.laws.NEEDS`, and for a frozen policy a law that runs as one."""
        law = law_registry.get(self.controller.algorithm)
        for gain in law.gains:
            if gain not in GainsConfig.model_fields:
                raise InputError(f"the law {law.name!r} takes the gain {gain!r}, which is not a key of [gains]",
                                 key="controller.algorithm")
        has = {"probing": self.probing is not None, "exact-derivatives": self.controller.derivatives == "exact",
               "model-exchange": self.plant.kind == "ME"}
        for need in law.needs:
            if not has[need]:
                raise InputError(f"the law {law.name!r} needs {law_registry.NEEDS[need]}", key="controller.algorithm")
        if not self.controller.learning and not law.frozen:
            frozen = " or ".join(f'"{name}"' for name, other in law_registry.BUILTIN.items() if other.frozen)
            raise InputError(f"a frozen policy (controller.learning = false) is the policy of eq:Vu with initial.Wa, "
                             f"which the law {law.name!r} does not run; use controller.algorithm = "
                             f"{frozen}", key="controller.learning")
        return self

    @model_validator(mode="after")
    def _cross(self):
        if self.controller.derivatives == "exact" and self.plant.kind != "ME":
            raise InputError('exact derivatives come from the FMU\'s Model Exchange derivatives; use plant.kind = "ME"',
                             key="controller.derivatives")
        if self.controller.identifier == "integral":
            if self.controller.derivatives == "exact":
                raise InputError('the integral identifier uses no state derivatives; remove controller.derivatives = '
                                 '"exact" or use controller.identifier = "derivative"', key="controller.derivatives")
            steps = self.history.integral_window / self.dt
            if not 0.5 <= steps <= MAX_INTEGRAL_STEPS:
                raise InputError(f"is {steps:.4g} master steps (dt = {self.dt:g}); it must be between one step and "
                                 f"{MAX_INTEGRAL_STEPS}", key="history.integral_window")
        if self.optimal_control.enabled and self.reference.theta is None:
            raise InputError("the optimal-control reference needs reference.theta (the true parameters)",
                             key="reference.theta")
        unknown = [k for k in self.plant.variables if k not in self.system.states + self.system.inputs]
        if unknown:
            raise InputError(f"{unknown[0]!r} is neither a state nor an input of system",
                             key=f"plant.variables.{unknown[0]}")
        has = {"verification": self.verification.enabled, "optimal_control": self.optimal_control.enabled,
               "theta": self.reference.theta is not None}
        for i, gate in enumerate(self.gates):
            problem = requirement_error(gate, has)
            if problem is not None:
                raise InputError(problem[1], key=f"gates.{i}.{problem[0]}")
        return self


TABLES: dict[str, type[BaseModel]] = {
    "": ScenarioConfig, "system": SystemConfig, "plant": PlantConfig, "controller": ControllerConfig,
    "gains": GainsConfig, "initial": InitialConfig, "history": HistoryConfig, "probing": ProbingConfig,
    "extrapolation": ExtrapolationConfig, "extrapolation.candidates": CandidatesConfig,
    "reference": ReferenceConfig, "[gates]": GateConfig, "verification": VerificationConfig,
    "sweep": SweepConfig, "optimal_control": OptimalControlConfig, "output": OutputConfig}


def _type_name(ann) -> str:
    if isinstance(ann, type):
        return f"`{ann.__name__}`"
    text = re.sub(r"\b(?:[A-Za-z_]\w*\.)+(\w+)", r"\1", repr(ann)).replace("NoneType", "None")
    if typing.get_origin(ann) is Literal:
        return " \\| ".join(f'`"{a}"`' for a in typing.get_args(ann))
    return f"`{text}`".replace("|", "\\|")


def reference_markdown() -> str:
    """The scenario-key reference (docs/scenario-reference.md), generated from the schema."""
    out = ["# Scenario reference", "",
           "Generated from `cladp_verify/schema.py` by `python -m cladp_verify.schema`; a test fails when this "
           "page and the schema differ. Unknown keys are errors (with a did-you-mean).", ""]
    for table, model in TABLES.items():
        title = "Top level" if table == "" else ("[[gates]]" if table == "[gates]" else f"[{table}]")
        out += [f"## {title}", "", (model.__doc__ or "").strip().replace("\n    ", " "), "",
                "| key | type | default | meaning |", "|---|---|---|---|"]
        for name, f in model.model_fields.items():
            if isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel) and name in TABLES:
                continue
            if name in ("probing", "candidates") and f.description is None:
                continue
            value = f.get_default(call_default_factory=True)
            default = "required" if f.is_required() else f"`{value!r}`".replace("|", "\\|")
            desc = (f.description or "").replace("|", "\\|")
            extra = f.json_schema_extra if isinstance(f.json_schema_extra, dict) else {}
            choices = extra.get("choices")           # a str key whose values come from a registry
            kind = " \\| ".join([f'`"{c}"`' for c in choices] + [str(extra.get("or", ""))]) \
                if isinstance(choices, list) else _type_name(f.annotation)
            out.append(f"| `{name}` | {kind} | {default} | {desc} |")
        out.append("")
    return "\n".join(out + law_registry.reference_markdown())


if __name__ == "__main__":
    print(reference_markdown(), end="")
