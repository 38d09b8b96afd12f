"""The reference a run is judged against: ideal critic weights, their source, and the true
parameters, from the scenario's ``[reference]`` table.

``lqr``: the FMU plant's own linearization at the origin (not the controller's model),
``control.lqr``, mapped onto the basis. ``analytic``: a V* expression projected onto the
basis. ``weights``: given explicitly.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import lqr as lqr_mod
from .expressions import Program, parse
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
        expr = parse(r.value, {**scn.symbols, **scn.definitions}, str(scn.path), "reference.value")
        V = Program([expr], list(scn.symbols.values())).vector(X)[:, 0]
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
