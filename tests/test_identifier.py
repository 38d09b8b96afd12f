"""The history stack's samples (issue 27): each derivative estimate paired with the state and
input of its instant, and the integral form of concurrent learning, against independent
oracles (hand-computed sums, the FMU's exact derivatives, the true parameters)."""
from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from shipped import ROOT, SCENARIOS

from cladp_verify import controllers, scenario, simulation
from cladp_verify.identifier import integral_coeffs, savgol_derivative_coeffs, window
from cladp_verify.stepper import Sampler

TRUE = np.array([4.0, -0.2])

# A linear inverted pendulum whose stabilizing input is fast: x1' = x2, x2' = 4 x1 - 0.2 x2 + 2 u,
# theta = [4, -0.2] unknown in Y = [[0, 0], [x1, x2]] (the plant of issue 27).
PENDULUM = """
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    (void)t; (void)p;
    dx[X_pos] = x[X_vel];
    dx[X_vel] = 4.0 * x[X_pos] - 0.2 * x[X_vel] + 2.0 * u[U_u];
    return 0;
}
"""


@pytest.fixture
def pendulum(make_fmu, tmp_path):
    """``scenario(kind, integrator, dt, **controller)``: the pendulum's scenario (the shipped
    mass-spring-damper's gains, initial critic far from the LQR's), 6 s."""
    fmu = make_fmu("mass_spring_damper", "pendulum", PENDULUM)

    def make(kind="CS", integrator="euler", dt=1e-3, name="pendulum", **controller) -> Path:
        data = tomllib.loads((SCENARIOS / "mass_spring_damper_lqr.toml").read_text())
        data.update(name=name, duration=6.0, dt=dt)
        data["system"].update(parameters=["a", "c"], f0=["x2", 0], Y=[[0, 0], ["x1", "x2"]], g=[[0], [2]])
        data["plant"].update(fmu=str(fmu), kind=kind, integrator=integrator)
        data["controller"].update(controller)
        data["initial"].update(Wc=[10, 5, 3], Wa=[10, 5, 3])
        data["reference"]["theta"] = TRUE.tolist()
        data["verification"]["enabled"] = False
        data["gates"] = [{"kind": "parameters", "tol": 0.005}]
        path = tmp_path / f"{name}.toml"
        path.write_text(tomli_w.dumps(data))
        return path
    return make


def _theta(path: Path, *overrides: str) -> np.ndarray:
    res = simulation.simulate(scenario.load(path, list(overrides)))
    assert res.status == "completed", res.failure
    return np.asarray(res.final.parameters)


# ---- the weights, by hand ----------------------------------------------------------------

def test_the_filtered_sample_of_an_euler_trajectory_is_exact():
    """Explicit Euler: x_(k+1) = x_k + dt h_k, so sum_k c_k x_k = sum_k a_k h_k with
    a_k = dt sum_(j>k) c_j, whatever the rates h_k (a random sequence here): the window of
    hold "rate" reproduces the sum to rounding, and the centred pairing does not."""
    rng = np.random.default_rng(7)
    dt = 1e-3
    for c in (savgol_derivative_coeffs(9, 5, dt), integral_coeffs(40, dt)):
        h = rng.normal(size=len(c))
        x = np.concatenate([[0.3], 0.3 + dt * np.cumsum(h[:-1])])
        w = window(c, dt, "rate")
        assert c @ x == pytest.approx(w.b @ h, abs=1e-11)
        assert w.b @ h == pytest.approx(sum(dt * c[j] * h[i] for i in range(len(c)) for j in range(i + 1, len(c))),
                                        abs=1e-11)
        if len(c) == 9:          # the centred pairing takes the centre's rate instead, which is not the sum
            centred = window(c, dt, "rate", centred=True)
            assert abs(centred.b @ h - c @ x) > 0.1


def test_the_integral_window_is_the_mean_of_the_steps():
    """integral_coeffs: (x(t) - x(t - Delta)) / Delta; its step weights are dt / Delta each."""
    c = integral_coeffs(4, 0.25)
    assert c.tolist() == [-1.0, 0.0, 0.0, 0.0, 1.0]
    w = window(c, 0.25, "rate")
    assert w.b.tolist() == [0.25, 0.25, 0.25, 0.25, 0.0]
    trap = window(c, 0.25, "none")
    assert trap.b.tolist() == [0.125, 0.25, 0.25, 0.25, 0.125] == trap.now.tolist()
    held = window(c, 0.25, "input")
    assert held.b.tolist() == trap.b.tolist()
    assert held.now.tolist() == [0.125, 0.125, 0.125, 0.125, 0.0]
    assert held.prev.tolist() == [0.0, 0.125, 0.125, 0.125, 0.125]
    with pytest.raises(ValueError, match="at least one step"):
        integral_coeffs(0, 0.1)


class _Recorder:
    """A stack that keeps what it is offered."""

    def __init__(self):
        self.offers: list[tuple[np.ndarray, np.ndarray]] = []

    def offer(self, Yc, dc):
        self.offers.append((np.array(Yc), np.array(dc)))
        return True


@pytest.mark.parametrize("overrides, hold", [(['plant.kind="CS"'], "input"), ([], "rate")])
def test_the_sampler_pairs_the_derivative_with_the_input_as_the_loop_held_it(overrides, hold):
    """The shipped two-state scenario's sampler (g depends on x) on a made-up sequence of
    states and inputs: each offered sample equals the hand-written sum of
    identifier.window, and for laws = "published-code" the published code's pairing
    (its SysID block: xDj = Q*g(:,2)*fs with xj = Q(:,(F+1)/2) and uj = U(1,1), the centre)."""
    rng = np.random.default_rng(3)
    X, U = rng.normal(size=(20, 2)), rng.normal(size=(20, 1))
    for laws in ("paper", "published-code"):
        scn = scenario.load(SCENARIOS / "paper_two_state.toml", [*overrides, f'controller.laws="{laws}"'])
        stack = _Recorder()
        sampler = Sampler(scn, stack, scn.config.dt)
        for x, u in zip(X, U):
            sampler.sample(x, u)
        c = savgol_derivative_coeffs(9, 5, scn.config.dt)
        assert len(stack.offers) == 20 - 8
        assert scn.config.controller.laws != "published-code" or sampler.window.centred
        for k, (Yc, dc) in enumerate(stack.offers):
            xs, us = X[k:k + 9], U[k:k + 9]
            T = [scn.model.terms(x) for x in xs]
            if laws == "published-code":
                mid = T[4]
                np.testing.assert_array_equal(Yc, mid.Y)
                np.testing.assert_allclose(dc, c @ xs - mid.f0 - mid.g @ us[4], rtol=1e-13, atol=1e-13)
                continue
            a = [scn.config.dt * c[i + 1:].sum() for i in range(9)]
            if hold == "rate":     # explicit Euler: each step's terms at its start
                Y = sum(a[i] * T[i].Y for i in range(8))
                gu = sum(a[i] * T[i].g @ us[i] for i in range(8))
            else:                  # u_i held over step i, the state continuous: trapezoids
                Y = sum(a[i] * (T[i].Y + T[i + 1].Y) / 2 for i in range(8))
                gu = sum(a[i] * (T[i].g + T[i + 1].g) / 2 @ us[i] for i in range(8))
            np.testing.assert_allclose(Yc, Y, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(dc, c @ xs - gu, rtol=1e-10, atol=1e-10)    # f0 = 0


def test_the_run_records_how_the_samples_were_made():
    scn = scenario.load(SCENARIOS / "paper_two_state.toml")
    assert controllers.sampling(scn) == {"source": "savitzky-golay", "samples": 9, "hold": "rate",
                                         "pairing": "filtered"}
    rk4 = scenario.load(SCENARIOS / "paper_two_state.toml", ['plant.integrator="rk4"'])
    assert controllers.sampling(rk4)["pairing"] == "centre"        # the input is continuous: the same instant
    pub = scenario.load(SCENARIOS / "paper_two_state_published_code.toml")
    assert controllers.sampling(pub)["pairing"] == "centre"
    icl = scenario.load(SCENARIOS / "paper_two_state.toml", ['controller.identifier="integral"',
                                                              "history.integral_window=0.05"])
    assert controllers.sampling(icl) == {"source": "integral", "samples": 51, "hold": "rate", "pairing": "filtered"}
    exact = scenario.load(SCENARIOS / "first_order_conditions.toml")
    assert controllers.sampling(exact) == {"source": "exact"}


# ---- the fast-input plant ----------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("dt", [1e-3, 5e-4])
def test_fast_input_plant_theta_within_0_005_of_the_truth(pendulum, dt):
    """Issue 27's pendulum: with the default identifier theta ended 0.06 from the truth at
    dt = 1 ms (the centred pairing's O(dt) bias: 0.062 in CS, 0.065 in ME with Euler; 0.030
    and 0.031 at 0.5 ms). Now within 0.005 of the truth in CS and in ME with Euler, as the
    oracle run with the FMU's exact derivatives is."""
    oracle = _theta(pendulum("ME", dt=dt), 'controller.derivatives="exact"')
    assert np.abs(oracle - TRUE).max() < 0.005
    for kind in ("CS", "ME"):
        theta = _theta(pendulum(kind, dt=dt))
        assert np.abs(theta - TRUE).max() < 0.005, (kind, theta)
        assert np.abs(theta - oracle).max() < 0.005, (kind, theta, oracle)


@pytest.mark.slow
@pytest.mark.parametrize("identifier", ["derivative", "integral"])
def test_fast_input_plant_from_qfmu_theta_within_0_005_of_the_truth(pendulum, tmp_path, identifier):
    """The same pendulum from a generator we did not write (qfmu's state-space FMU of
    x' = [[0, 1], [4, -0.2]] x + [0, 2]' u, ME, Euler at dt = 1 ms): theta within 0.005 of
    the truth with the default identifier and with the integral one."""
    from foreign import qfmu_statespace
    fmu = qfmu_statespace(tmp_path, [[0.0, 1.0], [4.0, -0.2]], [[0.0], [2.0]], name="qfmu_pendulum")
    path = pendulum("ME", identifier=identifier)
    data = tomllib.loads(path.read_text())
    data["plant"].update(fmu=str(fmu), variables={"x1": "x1", "x2": "x2", "u": "u1"})
    path.write_text(tomli_w.dumps(data))
    theta = _theta(path)
    assert np.abs(theta - TRUE).max() < 0.005, theta


@pytest.mark.slow
@pytest.mark.parametrize("kind, integrator", [("CS", "euler"), ("ME", "euler"), ("ME", "rk4")])
def test_integral_identifier_theta_within_0_005_of_the_truth(pendulum, kind, integrator):
    """controller.identifier = "integral" on the pendulum at dt = 1 ms, no state derivative
    used: theta within 0.005 of the truth, the compiled kernel equal to the NumPy path."""
    path = pendulum(kind, integrator, identifier="integral")
    theta = _theta(path)
    assert np.abs(theta - TRUE).max() < 0.005, theta
    if kind == "CS":
        numpy = _theta(path, 'controller.kernel="numpy"')
        np.testing.assert_allclose(theta, numpy, rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_the_kernel_and_numpy_sample_the_fast_plant_alike(pendulum):
    """The filtered window in C (cv_window_sample) and in NumPy (Sampler._filtered), CS and
    ME with Euler, on the pendulum."""
    for kind in ("CS", "ME"):
        path = pendulum(kind)
        np.testing.assert_allclose(_theta(path), _theta(path, 'controller.kernel="numpy"'), rtol=1e-10, atol=1e-12)


# ---- bad input -----------------------------------------------------------------------------

@pytest.mark.parametrize("overrides, key", [
    (['controller.identifier="integrall"'], "controller.identifier"),
    (['controller.identifier="integral"', "history.integral_window=1e-4"], "history.integral_window"),
    (['controller.identifier="integral"', "history.integral_window=20.0"], "history.integral_window"),
    (['controller.identifier="integral"', 'controller.derivatives="exact"'], "controller.derivatives"),
])
def test_a_bad_identifier_setting_names_its_key(overrides, key):
    """One line naming the file and the key, exit 2, no traceback."""
    args = [sys.executable, "-m", "cladp_verify", "run", str(SCENARIOS / "paper_two_state.toml"), "--out", "/dev/null"]
    for item in overrides:
        args += ["--set", item]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=120, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 2, proc.stderr
    assert key in proc.stderr and "paper_two_state.toml" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
