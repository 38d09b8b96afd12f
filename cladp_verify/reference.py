"""The reference a run is judged against: ideal critic weights, their source, and the true
parameters, from the scenario's ``[reference]`` table.

``lqr``: the FMU plant's own linearization at the origin (not the controller's model),
``control.lqr``, mapped onto the basis. ``analytic``: a V* expression projected onto the
basis. ``weights``: given explicitly.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import lqr as lqr_mod

if TYPE_CHECKING:
    from .expressions import Program
    from .scenario import Scenario


@dataclass
class Reference:
    critic_weights: np.ndarray
    source: str
    theta: np.ndarray | None = None
    detail: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"critic_weights": self.critic_weights.tolist(), "source": self.source,
                "parameters": None if self.theta is None else self.theta.tolist(), **self.detail}

    @classmethod
    def from_dict(cls, d: dict) -> Reference:
        """The inverse of :meth:`as_dict`."""
        detail = {k: v for k, v in d.items() if k not in ("critic_weights", "source", "parameters")}
        theta = d.get("parameters")
        return cls(np.asarray(d["critic_weights"], float), d["source"],
                   None if theta is None else np.asarray(theta, float), detail)


def analytic_program(scn: Scenario, gradient: bool = False) -> Program:
    """``V*`` of ``reference.value`` (and its gradient, as the next n outputs), compiled.
    (SymPy, through :mod:`expressions`, is imported here: a saved run's report, which
    reads a :class:`Reference`, does not need it.)"""
    value = scn.config.reference.value
    assert value is not None                    # the schema requires it for source = "analytic"
    return _analytic(value, tuple(scn.symbols.items()), tuple(scn.definitions.items()), scn.file, gradient)


@functools.lru_cache(maxsize=32)
def _analytic(value: str, symbols: tuple, definitions: tuple, file: str, gradient: bool) -> Program:
    """:func:`analytic_program`, compiled once per process for each expression and model
    (a sweep's runs share it; a :class:`Program` is only read once built)."""
    from .expressions import Program, parse
    expr = parse(value, dict(symbols + definitions), file, "reference.value")
    syms = [s for _, s in symbols]
    return Program([expr] + ([expr.diff(s) for s in syms] if gradient else []), syms)


def value(scn: Scenario, ref: Reference, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The reference value ``V*`` and its gradient at the rows of ``X``: the analytic
    expression where the scenario gives one (a solution of the HJB equation `eq:HJB`),
    else the reference weights on the basis (for ``lqr``, the ARE solution: the HJB
    equation of the linearization)."""
    X = np.atleast_2d(np.asarray(X, float))
    if ref.source == "analytic":
        vals = analytic_program(scn, gradient=True).vector(X)
        return vals[:, 0], vals[:, 1:]
    t = scn.model.terms_at(X)
    return scn.model.sigma_at(X) @ ref.critic_weights, np.einsum("iln,l->in", t.dsigma, ref.critic_weights)


def resolve(scn: Scenario) -> Reference:
    """Compute the reference of ``scn`` (linearizing the FMU for ``lqr``)."""
    r = scn.config.reference
    theta = None if r.theta is None else np.asarray(r.theta, float)
    model = scn.model
    X = lqr_mod.fit_points(model.n, r.fit_box)
    sig = model.sigma_at(X)
    if r.source == "weights":
        return Reference(np.asarray(r.weights, float), "weights", theta)
    if r.source == "analytic":
        V = analytic_program(scn).vector(X)[:, 0]
        W, resid = lqr_mod.project(sig, V)
        return Reference(W, "analytic", theta, {"expression": r.value, "fit_residual": resid,
                                                 "representable": resid < lqr_mod.EXACT})
    A, B, how, f0 = _linearization(scn)
    try:
        res: lqr_mod.LQR | None = lqr_mod.lqr(A, B, scn.Q, scn.R)
    except np.linalg.LinAlgError:
        res = None
    why = lqr_mod.refusal(A, B, scn.Q, scn.R, res)
    if why is not None or res is None:
        from .errors import InputError
        raise InputError(f"the LQR reference of the plant's linearization at the origin ({how}): {why}; "
                         f"A = {np.round(A, 6).tolist()}, B = {np.round(B, 6).tolist()}", file=scn.file,
                         key="reference.source")
    V = np.einsum("in,nk,ik->i", X, res.P, X)
    W, resid = lqr_mod.project(sig, V)
    return Reference(W, "lqr", theta, {
        "linearization": how, "derivative_at_origin": f0.tolist(), "equilibrium": bool(np.allclose(f0, 0, atol=1e-9)),
        "A": A.tolist(), "B": B.tolist(), "P": res.P.tolist(), "K": res.K.tolist(),
        "closed_loop_poles": [complex(p).real if abs(complex(p).imag) < 1e-14 else str(complex(p)) for p in res.poles],
        "are_residual": lqr_mod.are_residual(A, B, scn.Q, scn.R, res.P),
        "fit_residual": resid, "representable": resid < lqr_mod.EXACT})


FROM_FMU = "the FMU's Model Exchange derivatives (central differences)"
FROM_MODEL = "the scenario's model with reference.theta (the FMU has no Model Exchange side)"


def linearization(scn: Scenario) -> tuple[np.ndarray, np.ndarray, str]:
    """``(A, B, how)`` at the origin: from the FMU's own derivatives where it has a Model
    Exchange side, else from the scenario's true model ``f0 + Y theta* + g u`` (exact
    symbolic Jacobian), which needs ``reference.theta``."""
    return _linearization(scn)[:3]


def _linearization(scn: Scenario):
    """:func:`linearization` and the derivatives at the origin (zero at an equilibrium)."""
    from .errors import FMUError, InputError
    from .fmu.info import read_info
    cfg = scn.config
    if scn.system is not None:
        from .fmu.system import facts
        kinds = facts(scn.system).info.kinds
    else:
        kinds = read_info(scn.fmu_path, scn.fmu_path).kinds
    if "ME" not in kinds:
        if cfg.reference.theta is None:
            raise InputError("the FMU offers only Co-Simulation, so the LQR reference linearizes the scenario's "
                             "model with the true parameters: give reference.theta", file=scn.file,
                             key="reference.theta")
        A, B = model_linearization(scn.model, np.asarray(cfg.reference.theta, float))
        f0 = np.array(scn.model.f0.subs({s: 0 for s in scn.model.symbols}).evalf(), dtype=float).ravel()
        return A, B, FROM_MODEL, f0
    from .fmu.linearize import linearize
    try:
        lin = linearize(scn.plant_source, scn.input_vars, cfg.plant.parameters, states=scn.state_vars,
                        structural=cfg.plant.structural)
    except FMUError as e:
        raise InputError(f"the LQR reference linearizes the FMU itself: {e.message}; map every state in "
                         "plant.variables to a continuous state of the FMU, or use another reference.source",
                         file=scn.file, key="reference.source") from None
    return lin.A, lin.B, FROM_FMU, lin.f0


def model_linearization(model, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A = d(f0 + Y theta)/dx`` and ``B = g`` at the origin of the controller's model
    (`eq:dynamics` with the parameters ``theta``), from the symbolic Jacobian."""
    import sympy as sp
    f = model.f0 + model.Y * sp.Matrix(theta.tolist())
    origin = {s: 0 for s in model.symbols}
    A = np.array(f.jacobian(model.symbols).subs(origin).evalf(), dtype=float)
    B = np.array(model.g.subs(origin).evalf(), dtype=float)
    return A, B
