"""A package outside cladp_verify that registers a controller law through the entry point
group ``cladp_verify.laws`` (``cladp_lawpkg-1.0.dist-info/entry_points.txt``), as a user's
package does in its ``pyproject.toml``. Its declaration imports nothing of a run; the
implementation (:mod:`cladp_lawpkg.spectral`) is imported when a run builds it."""
from cladp_verify.laws import Law

LAW = Law(
    name="cl-spectral",
    summary="the concurrent-learning laws with the critic's normalization rho = 1 + nu ||Gamma|| omega'omega, an "
            "upper bound of the paper's 1 + nu omega'Gamma omega",
    equations=("eq:observer", "eq:ThetaUpdate", "eq:delta3", "eq:deltai1", "eq:criticupdate", "eq:actorupdate",
               "eq:Vu"),
    controller="cladp_lawpkg.spectral:SpectralNormalization",
    variants=("laws", "actor"),
    origin="cladp_lawpkg",
)
