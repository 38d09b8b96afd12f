"""Actor: the policy of `eq:Vu` and the actor update `eq:actorupdate` (pure functions)."""
from __future__ import annotations

import numpy as np


def policy(Rinv: np.ndarray, g: np.ndarray, dsigma: np.ndarray, Wa: np.ndarray) -> np.ndarray:
    """`eq:Vu`: ``u = -1/2 R^-1 g(x)' sigma'(x)' Wa``; with ``Wa = W*`` it is the policy
    `eq:u*NN` of the ideal weights (without the reconstruction error's ``eps'``)."""
    return -0.5 * Rinv @ (g.T @ (dsigma.T @ Wa))


def policy_at(Rinv: np.ndarray, Bg: np.ndarray, Wa: np.ndarray, BgT_flat: np.ndarray | None = None) -> np.ndarray:
    """`eq:Vu` at N points, with ``Bg_i = sigma'(x_i) g(x_i)`` (N, L, m) precomputed
    (``BgT_flat``, the (N m, L) stack of the ``Bg_i'``, makes it one BLAS product)."""
    N, L, m = Bg.shape
    BgT_Wa = (BgT_flat @ Wa).reshape(N, m) if BgT_flat is not None else np.einsum("ilm,l->im", Bg, Wa)
    return -0.5 * BgT_Wa @ Rinv.T


def actor_rate(Wa, Wc, eta_a1, eta_a2, eta_c1, eta_c2, G_Wa, omega, rho, G_Wa_i, omega_i, rho_i) -> np.ndarray:
    """`eq:actorupdate`:
    ``Wa_dot = -eta_a1 (Wa - Wc) - eta_a2 Wa + (eta_c1 G_sigma' Wa omega' / (4 rho)
    + sum_i eta_c2 G_sigma_i' Wa omega_i' / (4 N rho_i)) Wc``.

    Takes the products ``G_Wa = G_sigma' Wa`` (L,) and ``G_Wa_i`` (N, L) rather than the
    matrices: with ``G_sigma = sigma' g R^-1 g' sigma'`` (symmetric) and the policy
    ``u = -1/2 R^-1 g' sigma' Wa`` of `eq:Vu`, ``G_sigma Wa = -2 sigma' g u``, which the
    caller has already computed for the regressor (:func:`g_sigma_wa`).
    """
    N = len(rho_i)
    own = eta_c1 * G_Wa * (omega @ Wc) / (4.0 * rho)
    if N:
        coef = (omega_i @ Wc) / rho_i                         # (N,)
        own = own + eta_c2 / (4.0 * N) * (coef @ G_Wa_i)
    return -eta_a1 * (Wa - Wc) - eta_a2 * Wa + own


def g_sigma_wa(sigma_g_u: np.ndarray) -> np.ndarray:
    """``G_sigma Wa = -2 sigma' g u`` for ``u`` the policy of `eq:Vu` (rows: points)."""
    return -2.0 * sigma_g_u


def actor_rate_reduced(Wa, Wc, eta_a1) -> np.ndarray:
    """Reduced actor law of the published two-link robot code: ``Wa_dot = eta_a1 (Wc - Wa)``."""
    return eta_a1 * (Wc - Wa)
