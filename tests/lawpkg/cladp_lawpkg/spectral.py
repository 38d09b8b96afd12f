"""The law ``cl-spectral``: the paper's controller with the normalization of
`eq:criticupdate` taken as ``rho = 1 + nu ||Gamma|| omega'omega`` (at the trajectory and at
every extrapolation point). It bounds the paper's ``1 + nu omega'Gamma omega`` from above,
so ``omega / rho`` stays bounded and the Bellman errors vanish at the same weights: the
critic still converges to W*, along another path."""
from __future__ import annotations

import numpy as np

from cladp_verify.controller import Controller, Evaluation


class SpectralNormalization(Controller):
    """:class:`Controller` with ``rho`` and ``rho_i`` normalized by ``||Gamma||``."""

    def evaluate(self, x: np.ndarray, z: np.ndarray, time: float = 0.0) -> Evaluation:
        e = super().evaluate(x, z, time)
        scale = self.gains.nu * np.linalg.norm(e.s.Gamma, 2)
        return e._replace(rho=1.0 + scale * float(e.omega @ e.omega),
                          rho_i=1.0 + scale * np.einsum("il,il->i", e.omega_i, e.omega_i))
