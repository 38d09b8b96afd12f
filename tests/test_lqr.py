"""The LQR reference without python-control (issue 29: a lighter install): lqr.lqr makes
the calls control.lqr makes without slycot, so the same bits; python-control stays the
oracle here, installed by the test extra."""
from __future__ import annotations

import control  # the test extra installs it; the package does not need it
import numpy as np
import pytest
from shipped import SCENARIOS

from cladp_verify import lqr, reference, scenario


def _pairs():
    rng = np.random.default_rng(29)
    out = []
    for name in ("dc_motor_lqr", "mass_spring_damper_lqr", "paper_two_state"):
        scn = scenario.load(SCENARIOS / f"{name}.toml")
        A, B, _, _ = reference._linearization(scn)
        out.append((name, A, B, scn.Q, scn.R))
    for k in range(5):                               # seeded random pairs, 1 to 5 states
        n, m = k + 1, 1 + k % 2
        Q = rng.normal(size=(n, n))
        out.append((f"random{k}", rng.normal(size=(n, n)), rng.normal(size=(n, m)), Q @ Q.T + np.eye(n), np.eye(m)))
    return out


@pytest.mark.parametrize("name, A, B, Q, R", _pairs(), ids=lambda v: v if isinstance(v, str) else "")
def test_the_lqr_is_python_controls_bit_for_bit(name, A, B, Q, R):
    assert not control.slycot_check()                # control.lqr's own path is then SciPy's
    K, P, E = control.lqr(A, B, Q, R)
    mine = lqr.lqr(A, B, Q, R)
    assert np.array_equal(mine.P, P) and np.array_equal(mine.K, K) and np.array_equal(mine.poles, E)
    assert lqr.are_residual(A, B, Q, R, mine.P) < 1e-9 and np.all(mine.poles.real < 0)


def test_no_solution_is_a_linalg_error():
    """A pair whose unstable mode no input moves has no stabilizing ARE solution: both
    refuse it with the same error."""
    A, B = np.diag([1.0, -1.0]), np.array([[0.0], [1.0]])
    for solve in (lqr.lqr, control.lqr):
        with pytest.raises(np.linalg.LinAlgError):
            solve(A, B, np.eye(2), np.eye(1))
