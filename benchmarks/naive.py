"""A straightforward implementation of the same laws, kept as the benchmark's reference.

Every quantity at the extrapolation points is computed point by point in Python loops,
with the model terms re-evaluated at each point on every call: what a first MATLAB or
Python script of the paper's laws does. It has the interface of
:class:`cladp_verify.controller.Controller`, so the same master loop and the same FMU run
it; the benchmark checks that it gives the same weights as the toolkit to 1e-9.
"""
from __future__ import annotations

import numpy as np

from cladp_verify.controller import Controller, Evaluation


class NaiveController(Controller):
    def evaluate(self, x, z, time=0.0):
        s = self.layout.unpack(z)
        k = self.gains
        Rinv, R, Q = self.Rinv, self.R, self.Q
        t = self.model.terms(x)
        u = -0.5 * Rinv @ t.g.T @ t.dsigma.T @ s.Wa
        f_hat = t.f0 + t.Y @ s.theta
        omega = t.dsigma @ (f_hat + t.g @ u)
        rho = 1.0 + k.nu * omega @ s.Gamma @ omega
        delta = omega @ s.Wc + x @ Q @ x + u @ R @ u
        omega_i, rho_i, delta_i, sgu_i = [], [], [], []
        for xi in self.points.X:
            ti = self.model.terms(xi)
            ui = -0.5 * Rinv @ ti.g.T @ ti.dsigma.T @ s.Wa
            wi = ti.dsigma @ (ti.f0 + ti.Y @ s.theta + ti.g @ ui)
            omega_i.append(wi)
            sgu_i.append(ti.dsigma @ ti.g @ ui)
            rho_i.append(1.0 + k.nu * wi @ s.Gamma @ wi)
            delta_i.append(wi @ s.Wc + xi @ Q @ xi + ui @ R @ ui)
        N, L = len(self.points.X), self.model.L
        return Evaluation(s, t, u, u, f_hat, t.dsigma @ t.g @ u, omega, rho, delta,
                          np.array(omega_i).reshape(N, L), np.array(rho_i), np.array(delta_i),
                          np.array(sgu_i).reshape(N, L))

    def rates(self, x, z, time=0.0):
        e = self.evaluate(x, z)._asdict()
        s, t, k, H = e["s"], e["t"], self.gains, self.history
        N = len(self.points.X)
        x_tilde = x - s.x_hat
        x_hat_dot = e["f_hat"] + t.g @ e["u"] + k.k_x @ x_tilde
        gamma_norm = np.linalg.norm(s.Gamma, 2)
        active = 1.0 if gamma_norm <= k.Gamma_bar else 0.0
        w, rho = e["omega"], e["rho"]
        if self.laws == "paper":
            theta_dot = k.Gamma_theta @ t.Y.T @ x_tilde + k.k_theta * k.Gamma_theta @ (H.b - H.S @ s.theta)
            Gamma_dot = active * (k.beta * s.Gamma - k.eta_c1 * s.Gamma @ np.outer(w, w) @ s.Gamma / rho)
        else:
            theta_dot = (k.k_theta / max(H.count, 1)) * k.Gamma_theta @ (H.b - H.S @ s.theta) if H.count else 0 * s.theta
            Gamma_dot = active * (k.beta * s.Gamma - s.Gamma @ np.outer(w, w) @ s.Gamma / rho ** 2)
        Wc_dot = -k.eta_c1 * s.Gamma @ w * e["delta"] / rho
        for i in range(N):
            Wc_dot = Wc_dot - k.eta_c2 / N * s.Gamma @ e["omega_i"][i] * e["delta_i"][i] / e["rho_i"][i]
        if self.actor_law == "full":
            G_sigma = t.dsigma @ t.g @ self.Rinv @ t.g.T @ t.dsigma.T
            Wa_dot = -k.eta_a1 * (s.Wa - s.Wc) - k.eta_a2 * s.Wa
            Wa_dot = Wa_dot + k.eta_c1 * np.outer(G_sigma.T @ s.Wa, w) @ s.Wc / (4 * rho)
            for i in range(N):
                ti = self.model.terms(self.points.X[i])
                Gi = ti.dsigma @ ti.g @ self.Rinv @ ti.g.T @ ti.dsigma.T
                Wa_dot = Wa_dot + k.eta_c2 * np.outer(Gi.T @ s.Wa, e["omega_i"][i]) @ s.Wc / (4 * N * e["rho_i"][i])
        else:
            Wa_dot = k.eta_a1 * (s.Wc - s.Wa)
        return (np.concatenate([x_hat_dot, theta_dot, Wc_dot, Wa_dot, Gamma_dot.ravel()]), e["u"],
                Evaluation(**e))
