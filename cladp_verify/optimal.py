"""A numerical optimal-control reference for plants without a closed-form optimum: ``V*(x0)`` of `eq:V*def`.

``J*(x0) = min_u sum_k h (x_k'Q x_k + u_k'R u_k)`` subject to the scenario's true model
(``f0 + Y theta* + g u``, explicit-Euler mesh of step ``h``) over a long horizon ``T``: a
direct single-shooting method in the piecewise-constant controls, solved by iterative LQR
(Gauss-Newton / DDP-style backward passes with a line search). Jacobians come from central
differences of the model, evaluated for the whole horizon at once. The result is checked
under mesh refinement (``h``, ``h/2``, ``h/4``), and compared with the learned critic's
``V_hat(x0)`` and the realised cost of the learned policy from the same ``x0``.
"""
from __future__ import annotations

import numpy as np

from . import actor

FD_STEP = 1e-6


class TrueModel:
    """``xdot = f0(x) + Y(x) theta* + g(x) u`` of a scenario, batched over rows."""

    def __init__(self, model, theta):
        self.model, self.theta = model, np.asarray(theta, float)

    def f(self, X, U):
        t = self.model.terms_at(X)
        return t.f0 + np.einsum("inp,p->in", t.Y, self.theta) + np.einsum("inm,im->in", t.g, U)

    def jacobians(self, X, U):
        """``A_k = df/dx``, ``B_k = df/du`` at every row (central differences, one batch)."""
        K, n = X.shape
        E = np.eye(n) * FD_STEP
        Xp = (X[:, None, :] + E[None]).reshape(-1, n)
        Xm = (X[:, None, :] - E[None]).reshape(-1, n)
        Ur = np.repeat(U, n, axis=0)
        A = ((self.f(Xp, Ur) - self.f(Xm, Ur)) / (2 * FD_STEP)).reshape(K, n, n).transpose(0, 2, 1)
        t = self.model.terms_at(X)
        return A, t.g                                   # df/du = g(x): exact


def rollout(tm: TrueModel, x0, U, h):
    X = np.empty((len(U) + 1, len(x0)))
    X[0] = x0
    for k in range(len(U)):
        X[k + 1] = X[k] + h * tm.f(X[k:k + 1], U[k:k + 1])[0]
    return X


def cost(X, U, Q, R, h) -> float:
    return float(h * (np.einsum("kn,nj,kj->", X[:-1], Q, X[:-1]) + np.einsum("km,mj,kj->", U, R, U)))


def ilqr(tm: TrueModel, x0, Q, R, h, T, U0=None, iters=200, tol=1e-9) -> dict:
    """Minimize the discretized cost from ``x0``; returns the cost, trajectory and status."""
    n, m = len(x0), R.shape[0]
    K = int(round(T / h))
    U = np.zeros((K, m)) if U0 is None else np.array(U0, float)
    X = rollout(tm, x0, U, h)
    J = cost(X, U, Q, R, h)
    mu = 1e-6
    for it in range(iters):  # noqa: B007 - the count is reported after the loop
        A, G = tm.jacobians(X[:-1], U)
        Ad = np.eye(n)[None] + h * A
        Bd = h * G
        Vx, Vxx = np.zeros(n), np.zeros((n, n))
        kff = np.empty((K, m))
        Kfb = np.empty((K, m, n))
        for k in range(K - 1, -1, -1):
            lx, lu = 2 * h * Q @ X[k], 2 * h * R @ U[k]
            Qx = lx + Ad[k].T @ Vx
            Qu = lu + Bd[k].T @ Vx
            Qxx = 2 * h * Q + Ad[k].T @ Vxx @ Ad[k]
            Quu = 2 * h * R + Bd[k].T @ Vxx @ Bd[k] + mu * np.eye(m)
            Qux = Bd[k].T @ Vxx @ Ad[k]
            kff[k] = -np.linalg.solve(Quu, Qu)
            Kfb[k] = -np.linalg.solve(Quu, Qux)
            Vx = Qx + Kfb[k].T @ Quu @ kff[k] + Kfb[k].T @ Qu + Qux.T @ kff[k]
            Vxx = Qxx + Kfb[k].T @ Quu @ Kfb[k] + Kfb[k].T @ Qux + Qux.T @ Kfb[k]
            Vxx = (Vxx + Vxx.T) / 2
        improved = False
        for alpha in (1.0, 0.5, 0.25, 0.1, 0.03, 0.01):
            Xn, Un = np.empty_like(X), np.empty_like(U)
            Xn[0] = x0
            for k in range(K):
                Un[k] = U[k] + alpha * kff[k] + Kfb[k] @ (Xn[k] - X[k])
                Xn[k + 1] = Xn[k] + h * tm.f(Xn[k:k + 1], Un[k:k + 1])[0]
            if not np.all(np.isfinite(Xn)):
                continue
            Jn = cost(Xn, Un, Q, R, h)
            if Jn < J:
                improved = True
                break
        if not improved:
            mu *= 10
            if mu > 1e6:
                break
            continue
        mu = max(mu / 10, 1e-9)
        dJ = J - Jn
        X, U, J = Xn, Un, Jn
        if dJ < tol * max(J, 1e-12):
            break
    return {"J": J, "X": X, "U": U, "iterations": it + 1, "h": h, "T": T}


def learned_cost(tm: TrueModel, model, Rinv, Wa, x0, Q, R, h, T) -> float:
    """Realised cost of the learned policy ``u = -1/2 R^-1 g' sigma' Wa`` from ``x0`` on the
    same mesh and horizon (the cost the learned controller incurs once learning stops)."""
    K = int(round(T / h))
    x = np.asarray(x0, float).copy()
    J = 0.0
    for _ in range(K):
        t = model.terms(x)
        u = actor.policy(Rinv, t.g, t.dsigma, Wa)
        J += h * float(x @ Q @ x + u @ R @ u)
        x = x + h * tm.f(x[None], u[None])[0]
        if not np.all(np.isfinite(x)):
            return float("inf")
    return J


def reference_table(scn, Wc, Wa, theta_star, initial_states, horizon, h, refinements=2) -> dict:
    """``J*``, ``V_hat`` and the learned policy's realised cost for each initial state, with
    ``J*`` re-solved on ``h/2, h/4, ...`` to check convergence under mesh refinement."""
    tm = TrueModel(scn.model, theta_star)
    Rinv = np.linalg.inv(scn.R)
    rows = []
    for x0 in np.asarray(initial_states, float):
        meshes = []
        U0 = None
        for r in range(refinements + 1):
            hr = h / 2 ** r
            if U0 is not None:
                U0 = np.repeat(U0, 2, axis=0)
            sol = ilqr(tm, x0, scn.Q, scn.R, hr, horizon, U0=U0)
            U0 = sol["U"]
            meshes.append({"h": hr, "J": sol["J"], "iterations": sol["iterations"]})
        J_star = meshes[-1]["J"]
        V_hat = float((scn.model.sigma_at(x0[None]) @ np.asarray(Wc, float))[0])
        J_learned = learned_cost(tm, scn.model, Rinv, np.asarray(Wa, float), x0, scn.Q, scn.R, meshes[-1]["h"], horizon)
        diffs = [abs(meshes[i + 1]["J"] - meshes[i]["J"]) for i in range(len(meshes) - 1)]
        rows.append({"x0": x0.tolist(), "J_star": J_star, "V_hat": V_hat, "J_learned": J_learned,
                     "gap_learned": (J_learned - J_star) / J_star, "meshes": meshes,
                     "mesh_differences": diffs, "mesh_converged": bool(len(diffs) < 2 or diffs[-1] < diffs[0])})
    return {"method": "direct single shooting, piecewise-constant controls, iLQR (explicit-Euler mesh)",
            "model": "the scenario's model with the true parameters", "horizon": horizon, "rows": rows}
