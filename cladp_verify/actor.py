"""Actor: the policy of `eq:Vu` and the actor update `eq:actorupdate` (pure functions)."""
from __future__ import annotations

import numpy as np


def policy(Rinv: np.ndarray, g: np.ndarray, dsigma: np.ndarray, Wa: np.ndarray) -> np.ndarray:
    """`eq:Vu`: ``u = -1/2 R^-1 g(x)' sigma'(x)' Wa``."""
    return -0.5 * Rinv @ (g.T @ (dsigma.T @ Wa))


def policy_at(Rinv: np.ndarray, Bg: np.ndarray, Wa: np.ndarray) -> np.ndarray:
    """`eq:Vu` at N points, with ``Bg_i = sigma'(x_i) g(x_i)`` (N, L, m) precomputed."""
    return -0.5 * np.einsum("ilm,l->im", Bg, Wa) @ Rinv.T


def actor_rate(Wa, Wc, eta_a1, eta_a2, eta_c1, eta_c2, G_sigma, omega, rho,
               G_sigma_i, omega_i, rho_i) -> np.ndarray:
    """`eq:actorupdate`:
    ``Wa_dot = -eta_a1 (Wa - Wc) - eta_a2 Wa + (eta_c1 G_sigma' Wa omega' / (4 rho)
    + sum_i eta_c2 G_sigma_i' Wa omega_i' / (4 N rho_i)) Wc``,
    with ``G_sigma = sigma' g R^-1 g' sigma'`` (symmetric, so ``G_sigma' = G_sigma``)."""
    N = len(rho_i)
    own = eta_c1 * (G_sigma @ Wa) * (omega @ Wc) / (4.0 * rho)
    if N:
        coef = (omega_i @ Wc) / rho_i                         # (N,)
        own = own + eta_c2 / (4.0 * N) * np.einsum("i,ilk,k->l", coef, G_sigma_i, Wa)
    return -eta_a1 * (Wa - Wc) - eta_a2 * Wa + own


def actor_rate_reduced(Wa, Wc, eta_a1) -> np.ndarray:
    """Reduced actor law of the published two-link robot code: ``Wa_dot = eta_a1 (Wc - Wa)``."""
    return eta_a1 * (Wc - Wa)
