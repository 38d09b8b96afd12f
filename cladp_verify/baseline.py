"""The persistence-of-excitation baseline: the online actor-critic of Vamvoudakis and Lewis
(Automatica 46, 2010), run on the same plants, scenarios, recordings and gates.

Its critic learns from the trajectory only (no extrapolation points), so it needs the
probing signal :class:`Probing` added to the control. For a fair comparison it uses the
same identifier as the concurrent-learning controller (observer and `eq:ThetaUpdate`), so
the two differ exactly in where the critic's data come from.

Critic:  ``W1_dot = -a1 s2 / (s2's2 + 1)^2 (s2'W1 + x'Qx + u'Ru)``, ``s2 = sigma'(f_hat + g u)``,
with ``u`` the actor's policy (the probing signal moves the state, it is not evaluated).
Actor (``controller.algorithm = "pe-actor-critic"``, the published law):
``W2_dot = -a2 (F2 W2 - F1 s2_bar' W1 - 1/4 D1 W2 m' W1)`` with ``s2_bar = s2/(s2's2 + 1)``,
``m = s2/(s2's2 + 1)^2``, ``D1 = sigma' g R^-1 g' sigma'``, ``F2 = f2 I`` and ``F1 = f1 1``
(a vector of ones). The variant ``"pe-actor-critic-simplified"`` takes the tuning term as
``F2 (W2 - W1)``, the form some later presentations use; it is not the published law.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import actor
from .controller import Controller


@dataclass(frozen=True)
class Probing:
    """``sum_k a_k sin(w_k t + phi_k)`` on every input, times ``exp(-t/decay)`` when
    ``decay`` is set, and zero from ``off_time`` on when that is set."""

    amplitudes: tuple
    frequencies: tuple
    phases: tuple = ()
    decay: float | None = None
    off_time: float | None = None

    def __call__(self, t: float, m: int) -> np.ndarray:
        if self.off_time is not None and t >= self.off_time:
            return np.zeros(m)
        phases = self.phases or (0.0,) * len(self.amplitudes)
        out = np.zeros(m)
        for j in range(m):                      # a different phase per input keeps them independent
            out[j] = sum(a * np.sin(w * t + p + 0.7 * j) for a, w, p in zip(self.amplitudes, self.frequencies, phases))
        if self.decay is not None:
            out *= np.exp(-t / self.decay)
        return out


def actor_rate_published(W1, W2, s2, D1W2, a2, f1, f2) -> np.ndarray:
    """Vamvoudakis and Lewis (2010), the actor law:
    ``W2_dot = -a2 (F2 W2 - F1 s2_bar' W1 - 1/4 D1 W2 m' W1)`` with ``F2 = f2 I``,
    ``F1 = f1 1``, ``s2_bar = s2/(s2's2 + 1)`` and ``m = s2/(s2's2 + 1)^2``; ``D1W2`` is
    ``D1 W2``."""
    den = s2 @ s2 + 1.0
    return -a2 * (f2 * W2 - f1 * np.ones_like(W2) * ((s2 / den) @ W1) - 0.25 * D1W2 * ((s2 / den ** 2) @ W1))


def actor_rate_simplified(W1, W2, s2, D1W2, a2, f2) -> np.ndarray:
    """The simplified variant: ``W2_dot = -a2 (F2 (W2 - W1) - 1/4 D1 W2 m' W1)``."""
    den = s2 @ s2 + 1.0
    return -a2 * (f2 * (W2 - W1) - 0.25 * D1W2 * ((s2 / den ** 2) @ W1))


class PEActorCritic(Controller):
    """Right-hand side of the PE actor-critic (same interface as :class:`Controller`), with
    the actor's tuning gains ``f1``, ``f2`` and its published law (``published``) or the
    simplified one."""

    def __init__(self, *args, f1: float = 1.0, f2: float = 1.0, published: bool = True, **kwargs):
        super().__init__(*args, **kwargs)
        self.f1, self.f2, self.published = f1, f2, published

    def rates(self, x, z, t: float = 0.0):
        e = self.evaluate(x, z, t)
        s, tt, k = e.s, e.t, self.gains
        x_hat_dot, theta_dot = self.identifier_rates(x, e)       # probing included in u
        # Bellman residual of the actor's policy (without the probing signal) along the
        # probed trajectory: the probing excites x, it is not part of the evaluated policy
        u_pol = e.u_policy
        s2 = tt.dsigma @ e.f_hat + e.sgu_policy
        den = s2 @ s2 + 1.0
        delta = s2 @ s.Wc + x @ self.Q @ x + u_pol @ self.R @ u_pol
        W1_dot = -k.eta_c1 * s2 / den ** 2 * delta
        D1Wa = actor.g_sigma_wa(e.sgu_policy)             # D1 W2 = -2 sigma' g u_policy
        W2_dot = (actor_rate_published(s.Wc, s.Wa, s2, D1Wa, k.eta_a1, self.f1, self.f2) if self.published
                  else actor_rate_simplified(s.Wc, s.Wa, s2, D1Wa, k.eta_a1, self.f2))
        z_dot = np.concatenate([x_hat_dot, theta_dot, W1_dot, W2_dot, np.zeros(self.model.L ** 2)])
        return z_dot, e.u, e
