"""The reference a run is judged against: ideal critic weights, their source, and the true
parameters, from the scenario's ``[reference]`` table.

``lqr``: the FMU plant's own linearization at the origin (not the controller's model),
``control.lqr``, mapped onto the basis. ``analytic``: a V* expression projected onto the
basis. ``weights``: given explicitly.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from . import lqr as lqr_mod
from .expressions import Program, parse

if TYPE_CHECKING:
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
    """``V*`` of ``reference.value`` (and its gradient, as the next n outputs), compiled."""
    expr = parse(scn.config.reference.value, {**scn.symbols, **scn.definitions}, str(scn.path), "reference.value")
    syms = list(scn.symbols.values())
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
    from .errors import FMUError, InputError
    from .fmu.linearize import linearize
    try:
        lin = linearize(scn.fmu_path, scn.input_vars, scn.config.plant.parameters, states=scn.state_vars)
    except FMUError as e:
        raise InputError(f"the LQR reference linearizes the FMU itself: {e.message}; map every state in "
                         "plant.variables to a continuous state of the FMU, or use another reference.source",
                         file=str(scn.path), key="reference.source") from None
    res = lqr_mod.lqr(lin.A, lin.B, scn.Q, scn.R)
    V = np.einsum("in,nk,ik->i", X, res.P, X)
    W, resid = lqr_mod.project(sig, V)
    return Reference(W, "lqr", theta, {
        "A": lin.A.tolist(), "B": lin.B.tolist(), "P": res.P.tolist(), "K": res.K.tolist(),
        "closed_loop_poles": [complex(p).real if abs(complex(p).imag) < 1e-14 else str(complex(p)) for p in res.poles],
        "are_residual": lqr_mod.are_residual(lin.A, lin.B, scn.Q, scn.R, res.P),
        "fit_residual": resid, "representable": resid < lqr_mod.EXACT})
