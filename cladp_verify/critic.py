"""Critic: approximate Bellman errors and the least-squares critic update.

Pure functions on arrays. Functions ending in ``_at`` take stacked quantities at the N
extrapolation points (leading axis N).
"""
from __future__ import annotations

import numpy as np


def regressor(dsigma: np.ndarray, f_hat: np.ndarray, g: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``omega = sigma'(x) (f_hat(x, theta_hat) + g(x) u)``, the regressor of `eq:delta3`."""
    return dsigma @ (f_hat + g @ u)


def bellman_error(omega: np.ndarray, Wc: np.ndarray, xQx: float, uRu: float) -> float:
    """`eq:delta3`: ``delta = omega' Wc + x'Qx + u'Ru``: the Bellman error `eq:delta1`
    with ``grad V_hat = sigma' Wc`` and the identified drift in place of ``f``
    (`eq:delta2`, here with the known part ``f0`` as well)."""
    return float(omega @ Wc + xQx + uRu)


def normalization(omega: np.ndarray, Gamma: np.ndarray, nu: float) -> float:
    """``rho = 1 + nu omega' Gamma omega`` (defined with `eq:PEFreeCond`)."""
    return float(1.0 + nu * omega @ Gamma @ omega)


def bellman_error_at(omega: np.ndarray, Wc: np.ndarray, xQx: np.ndarray, uRu: np.ndarray) -> np.ndarray:
    """`eq:deltai1` at N points: ``delta_i = omega_i' Wc + x_i'Qx_i + u_i'Ru_i``."""
    return omega @ Wc + xQx + uRu


def normalization_at(omega: np.ndarray, Gamma: np.ndarray, nu: float) -> np.ndarray:
    """``rho_i = 1 + nu omega_i' Gamma omega_i`` for the N rows of ``omega``."""
    return 1.0 + nu * np.einsum("il,il->i", omega @ Gamma, omega)


def critic_rate(Gamma, omega, rho, delta, omega_i, rho_i, delta_i, eta_c1, eta_c2) -> np.ndarray:
    """Critic weights of `eq:criticupdate`:
    ``Wc_dot = -eta_c1 Gamma omega delta / rho - (eta_c2/N) Gamma sum_i omega_i delta_i / rho_i``."""
    N = len(rho_i)
    extrap = ((delta_i / rho_i) @ omega_i) / N if N else 0.0
    return -Gamma @ (eta_c1 * omega * (delta / rho) + eta_c2 * extrap)


def gamma_rate(Gamma, omega, rho, beta, eta_c1, Gamma_bar, gamma_norm) -> np.ndarray:
    """Least-squares gain of `eq:criticupdate`:
    ``Gamma_dot = (beta Gamma - eta_c1 Gamma omega omega' Gamma / rho) 1{||Gamma|| <= Gamma_bar}``."""
    if gamma_norm > Gamma_bar:
        return np.zeros_like(Gamma)
    Go = Gamma @ omega
    return beta * Gamma - eta_c1 * np.outer(Go, Go) / rho


def gamma_rate_published(Gamma, omega, rho, beta, Gamma_bar, gamma_norm) -> np.ndarray:
    """Published-code variant of the gain law:
    ``Gamma_dot = (beta Gamma - Gamma omega omega' Gamma / rho^2) 1{||Gamma|| <= Gamma_bar}``."""
    if gamma_norm > Gamma_bar:
        return np.zeros_like(Gamma)
    Go = Gamma @ omega
    return beta * Gamma - np.outer(Go, Go) / rho ** 2


def gamma_norm(Gamma: np.ndarray, Gamma_bar: float) -> float:
    """``||Gamma||`` (spectral norm) as far as the saturation test of `eq:criticupdate` needs
    it (the saturation keeps ``||Gamma|| <= Gamma_bar``, `eq:Gammabound`): the Frobenius norm bounds it from above, so the eigenvalues are computed only when
    that bound exceeds ``Gamma_bar``."""
    fro = float(np.sqrt(np.einsum("ij,ij->", Gamma, Gamma)))
    if fro <= Gamma_bar or not np.isfinite(fro):
        return fro
    return float(np.abs(np.linalg.eigvalsh(Gamma)).max())


def excitation_matrix(omega_i: np.ndarray, rho_i: np.ndarray) -> np.ndarray:
    """``sum_i omega_i omega_i' / rho_i / N``, whose smallest eigenvalue is the inner
    quantity of `eq:cbar` (positive exactly when the rank condition `eq:PEFreeCond` holds)."""
    N, L = omega_i.shape
    if N == 0:
        return np.zeros((L, L))
    return np.einsum("il,ik->lk", omega_i / rho_i[:, None], omega_i) / N


def eigenvalue_range(M: np.ndarray) -> np.ndarray:
    """``(lambda_min, lambda_max)`` of each matrix in a stack of symmetric matrices, in one
    batched call; NaN for a matrix with a non-finite entry."""
    out = np.full((len(M), 2), np.nan)
    if not len(M):
        return out
    ok = np.all(np.isfinite(M.reshape(len(M), -1)), axis=1)
    if ok.any():
        eig = np.linalg.eigvalsh(M[ok])
        out[ok, 0], out[ok, 1] = eig[:, 0], eig[:, -1]
    return out
