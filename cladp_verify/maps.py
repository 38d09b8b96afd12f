"""Value and policy maps on a slice of the state space, for the report.

On the plane of the first two states (the others at zero), over the box that holds the
extrapolation points and the trajectory, evaluate the learned value ``V_hat = Wc' sigma``,
the reference value, and the policy error ``|u_hat - u_ref|`` with ``u = -1/2 R^-1 g'
sigma' W`` (`eq:Vu`). Computed once after a run and saved beside the results, so a report
can be rebuilt without re-running.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import actor
from . import reference as reference_mod
from .model import sigma_g

if TYPE_CHECKING:
    from .reference import Reference
    from .scenario import Scenario

GRID = 61


def compute(scn: Scenario, final_Wc, final_Wa, ref: Reference, x_traj) -> dict[str, np.ndarray]:
    model = scn.model
    n = model.n
    pts = np.vstack([scn.points[:, :2], np.asarray(x_traj)[:, :2]]) if len(x_traj) else scn.points[:, :2]
    half = np.max(np.abs(pts), axis=0) * 1.05 + 1e-9
    a = np.linspace(-half[0], half[0], GRID)
    b = np.linspace(-half[1], half[1], GRID) if n > 1 else np.zeros(1)
    A, B = np.meshgrid(a, b, indexing="xy")
    X = np.zeros((A.size, n))
    X[:, 0] = A.ravel()
    if n > 1:
        X[:, 1] = B.ravel()
    sig = model.sigma_at(X)
    V_hat = sig @ np.asarray(final_Wc, float)
    V_ref = reference_mod.value(scn, ref, X)[0]
    ref_W = ref.critic_weights
    t = model.terms_at(X)
    Rinv = np.linalg.inv(scn.R)
    Bg = sigma_g(t)
    u_hat = actor.policy_at(Rinv, Bg, np.asarray(final_Wa, float))
    u_ref = actor.policy_at(Rinv, Bg, np.asarray(ref_W, float))
    shape = A.shape
    return {"axis1": a, "axis2": b, "V_hat": V_hat.reshape(shape), "V_ref": V_ref.reshape(shape),
            "policy_error": np.linalg.norm(u_hat - u_ref, axis=1).reshape(shape),
            "points": scn.points}
