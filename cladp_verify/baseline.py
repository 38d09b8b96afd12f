"""The persistence-of-excitation baseline: the online actor-critic of Vamvoudakis and Lewis
(Automatica 46, 2010), run on the same plants, scenarios, recordings and gates.

Its critic learns from the trajectory only (no extrapolation points), so it needs the
probing signal :class:`Probing` added to the control. For a fair comparison it uses the
same identifier as the concurrent-learning controller (observer and `eq:ThetaUpdate`), so
the two differ exactly in where the critic's data come from.

Critic:  ``W1_dot = -a1 s2 / (s2's2 + 1)^2 (s2'W1 + x'Qx + u'Ru)``, ``s2 = sigma'(f_hat + g u)``,
with ``u`` the actor's policy (the probing signal moves the state, it is not evaluated).
Actor:   ``W2_dot = -a2 (F2 (W2 - W1) - 1/4 D1 W2 m' W1)``, ``m = s2/(s2's2 + 1)^2``,
``D1 = sigma' g R^-1 g' sigma'``. The paper's tuning term ``F2 W2 - F1 s2_bar' W1`` is
taken as ``F2 (W2 - W1)`` with ``F2 = f2 I``, the form later presentations of the method use.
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


class PEActorCritic(Controller):
    """Right-hand side of the PE actor-critic (same interface as :class:`Controller`)."""

    f2: float = 1.0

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
        msig = s2 / den ** 2
        D1Wa = actor.g_sigma_wa(e.sgu_policy)             # D1 W2 = -2 sigma' g u_policy
        W2_dot = -k.eta_a1 * (self.f2 * (s.Wa - s.Wc) - 0.25 * D1Wa * (msig @ s.Wc))
        z_dot = np.concatenate([x_hat_dot, theta_dot, W1_dot, W2_dot, np.zeros(self.model.L ** 2)])
        return z_dot, e.u, e
