"""The co-simulation master: the controller steps alongside the FMU plant.

Model Exchange: the plant's derivatives are integrated jointly with the controller's
states (explicit Euler, Euler with the parameter block implicit, RK4 at the fixed step, or a
scipy solver over each step: RK45, Radau, BDF); :func:`step` is that one step.
Co-Simulation: the FMU advances itself over each communication step with the input held,
while the controller advances its own states over the same step with the measured state
held. Time is ``t0 + k*dt`` from the integer step count. Sampling for the history stack,
recording and failure handling are objects outside the loop.
"""
from __future__ import annotations

import time as _time

import numpy as np

from . import __version__, critic
from .controller import Controller, ControllerState
from .errors import FMUCallError
from .extrapolation import PointTerms
from .fmu.plant import Plant
from .identifier import HistoryStack, SavitzkyGolay
from .results import Results
from .scenario import Scenario

MAX_RECORDS = 5000


class Recorder:
    """Preallocated time series, one row every ``every`` steps."""

    def __init__(self, n_rows: int, n: int, m: int, p: int, L: int):
        self.k = 0
        shapes = {"t": (), "x": (n,), "u": (m,), "x_hat": (n,), "theta": (p,), "Wc": (L,), "Wa": (L,),
                  "bellman_error": (), "bellman_error_points_rms": (), "history_lambda_min": (),
                  "Gamma": (L, L), "excitation_matrix": (L, L)}
        self.data = {key: np.full((n_rows,) + s, np.nan) for key, s in shapes.items()}

    def record(self, t: float, x, u, s: ControllerState, diag: dict) -> None:
        if self.k >= len(self.data["t"]):
            return
        row = {"t": t, "x": x, "u": u, "x_hat": s.x_hat, "theta": s.theta, "Wc": s.Wc, "Wa": s.Wa, **diag}
        for key, arr in self.data.items():
            arr[self.k] = row[key]
        self.k += 1

    def series(self) -> dict[str, np.ndarray]:
        """The recorded rows; ``||Gamma||``, its smallest eigenvalue and the excitation
        ``lambda_min(sum_i w_i w_i'/rho_i)/N`` come from batched eigenvalue calls here."""
        out = {key: arr[:self.k].copy() for key, arr in self.data.items()
               if key not in ("Gamma", "excitation_matrix")}
        g = critic.eigenvalue_range(self.data["Gamma"][:self.k])
        out["gamma_norm"], out["gamma_min"] = g[:, 1], g[:, 0]
        out["excitation"] = critic.eigenvalue_range(self.data["excitation_matrix"][:self.k])[:, 0]
        return out


class Sampler:
    """Feeds the history stack: Savitzky-Golay derivatives of the sampled states (available
    ``delay`` samples after the recorded instant), or the plant's exact derivative."""

    def __init__(self, scn: Scenario, stack: HistoryStack, dt: float):
        h = scn.config.history
        self.model, self.stack = scn.model, stack
        self.exact = scn.config.controller.derivatives == "exact"
        n, m = scn.model.n, scn.model.m
        self.sg = None if self.exact else SavitzkyGolay(h.savgol_window, h.savgol_order, dt, n)
        self.u_buf = np.zeros((h.savgol_window, m))
        self.x_buf = np.zeros((h.savgol_window, n))

    def sample(self, x: np.ndarray, u: np.ndarray, xdot: np.ndarray | None = None) -> None:
        if self.exact:
            self._offer(x, u, xdot)
            return
        self.x_buf[:-1], self.u_buf[:-1] = self.x_buf[1:], self.u_buf[1:]
        self.x_buf[-1], self.u_buf[-1] = x, u
        d = self.sg.push(x)
        if d is not None:
            c = self.sg.delay
            self._offer(self.x_buf[-1 - c], self.u_buf[-1 - c], d)

    def _offer(self, x, u, xdot):
        t = self.model.terms(x)
        self.stack.offer(t.Y, xdot - t.f0 - t.g @ u)


class Diverged(Exception):
    """The run blew up; ``quantity`` names what (state, theta, Wc, Wa, x_hat, Gamma)."""

    def __init__(self, quantity: str, message: str):
        super().__init__(message)
        self.quantity = quantity


def build_controller(scn: Scenario, controller_class=None) -> tuple[Controller, np.ndarray]:
    """The controller of ``scn`` (the paper's, or the PE baseline) and its packed initial state."""
    model, cfg = scn.model, scn.config
    if controller_class is None:
        from .baseline import PEActorCritic
        controller_class = PEActorCritic if cfg.controller.algorithm == "pe-actor-critic" else Controller
    points = PointTerms.build(model, scn.points, scn.Q, np.linalg.inv(scn.R))
    stack = HistoryStack(cfg.history.size, model.n, model.p)
    ctrl = controller_class(model, scn.Q, scn.R, scn.gains, points, stack, cfg.controller.laws, cfg.controller.actor)
    if cfg.probing is not None:
        from .baseline import Probing
        p = cfg.probing
        ctrl.probe = Probing(tuple(p.amplitudes), tuple(p.frequencies), tuple(p.phases or ()), p.decay, p.off_time)
    if cfg.controller.algorithm == "pe-actor-critic":
        ctrl.f2 = cfg.gains.f2
    ini = cfg.initial
    s0 = ControllerState(np.asarray(ini.x_hat if ini.x_hat is not None else np.zeros(model.n), float),
                         np.asarray(ini.theta, float), np.asarray(ini.Wc, float),
                         np.asarray(ini.Wa, float), scn.Gamma0.copy())
    return ctrl, s0.pack()


def simulate(scn: Scenario, progress=None, controller_class=None) -> Results:
    """Run scenario ``scn`` and return its :class:`Results` (status ``failed`` with the
    reason, time and last good state when the FMU fails or the run diverges).
    ``controller_class`` exists for the benchmarks' straightforward reference."""
    cfg = scn.config
    dt, n_steps = cfg.dt, int(round(cfg.duration / cfg.dt))
    kind, integrator = cfg.plant.kind, cfg.plant.integrator
    every = cfg.output.record_every or max(1, -(-n_steps // MAX_RECORDS))
    ctrl, z = build_controller(scn, controller_class)
    lay, model = ctrl.layout, scn.model
    rec = Recorder(n_steps // every + 2, model.n, model.m, model.p, model.L)
    sampler = Sampler(scn, ctrl.history, dt)
    failure = None
    wall = _time.perf_counter()
    plant = Plant(scn.fmu_path, kind)
    t = 0.0
    x = np.full(model.n, np.nan)
    try:
        start = dict(cfg.plant.parameters)
        if cfg.plant.x0 is not None:
            start.update(zip(scn.state_vars, cfg.plant.x0))
        plant.setup(start)
        xsel, usel = plant.select(scn.state_vars, "plant.variables"), plant.select(scn.input_vars, "plant.variables")
        order = list(plant.info.states)
        nf = plant.n_states
        perm = np.array([order.index(v) for v in scn.state_vars]) if all(v in order for v in scn.state_vars) else None
        limits = (cfg.plant.divergence_limit, cfg.controller.divergence_limit)

        def rhs(tt, y):
            plant.set_states(y[:nf], tt)
            xm = plant.get(xsel)
            zd, u, e = ctrl.rates(xm, y[nf:], tt)
            plant.set(usel, u)
            return np.concatenate([plant.derivatives(), zd]), xm, u, e

        if kind == "ME":
            y = np.concatenate([plant.get_states(), z])
        x = plant.get(xsel) if kind == "CS" else np.full(model.n, 0.0)
        tol = (cfg.plant.rtol, cfg.plant.atol)
        for k in range(n_steps + 1):
            t = k * dt
            if kind == "ME":
                dy, x, u, e = rhs(t, y)
                _check(x, y[nf:], lay, scn.config.system.states, limits, t)
            else:
                x = plant.get(xsel)
                _check(x, z, lay, scn.config.system.states, limits, t)   # before any law uses them
                zd, u, e = ctrl.rates(x, z, t)
            if k % every == 0 or k == n_steps:
                rec.record(t, x, u, lay.unpack(y[nf:] if kind == "ME" else z), ctrl.diagnostics(e))
            if k == n_steps:
                break
            J = ctrl.parameter_jacobian() if integrator == "imex" else None    # with the stack k1 saw
            sampler.sample(x, u, dy[:nf][perm] if (sampler.exact and perm is not None) else None)
            if kind == "ME":
                y = step(lambda tt, yy: rhs(tt, yy)[0], t, y, dt, dy, integrator, *tol, J, _shift(lay.theta, nf))
                plant.set_states(y[:nf], t + dt)
                plant.completed_step()
            else:
                plant.set(usel, u)
                z = step(lambda tt, zz: ctrl.rates(x, zz, tt)[0], t, z, dt, zd, integrator, *tol, J, lay.theta)
                plant.advance(dt, t)
            if progress is not None and k % 1000 == 0:
                progress(k, n_steps)
    except FMUCallError as err:
        failure = {"reason": "fmu_error", "message": str(err), "call": err.call, "time": err.time,
                   "last_good_state": _last(rec, "x")}
    except Diverged as err:
        failure = {"reason": "diverged", "quantity": err.quantity, "message": str(err), "time": t,
                   "last_good_state": _last(rec, "x")}
    except (FloatingPointError, OverflowError, np.linalg.LinAlgError, ValueError) as err:
        failure = {"reason": "numerical", "message": f"{type(err).__name__}: {err}", "time": t,
                   "last_good_state": _last(rec, "x")}
    finally:
        plant.close()
    wall = _time.perf_counter() - wall
    series = rec.series()
    last = {key: (arr[-1] if len(arr) else None) for key, arr in series.items()}
    final = {"time": last["t"], "state": last["x"], "critic_weights": last["Wc"],
             "actor_weights": last["Wa"], "parameters": last["theta"], "observer_state": last["x_hat"],
             "gamma_norm": last["gamma_norm"], "excitation": last["excitation"],
             "history_stack": {"count": ctrl.history.count, "size": ctrl.history.size,
                               "replacements": ctrl.history.replacements,
                               "lambda_min": ctrl.history.lambda_min}}
    settings = {"dt": dt, "duration": cfg.duration, "steps": n_steps, "record_every": every, "kind": kind,
                "integrator": integrator if kind == "ME" else f"fmu internal + controller {integrator}",
                "laws": cfg.controller.laws, "actor": cfg.controller.actor,
                "derivatives": cfg.controller.derivatives, "extrapolation_points": len(scn.points),
                "point_design": scn.design,
                "toolkit_version": __version__}
    return Results(scenario=scn.describe(), status="completed" if failure is None else "failed",
                   series=series, final=final, settings=settings,
                   fmu={**plant.info.as_dict(), "kind_used": kind},
                   failure=failure, wall_time=wall, warnings=list(scn.warnings))


def _last(rec: Recorder, key: str):
    return rec.data[key][rec.k - 1].tolist() if rec.k else None


def _check(x, z, lay, names, limits, t):
    """Stop with a diagnosis naming the quantity when the measured state or any part of the
    controller's state is non-finite or beyond its scenario limit."""
    x_limit, w_limit = limits
    if (np.isfinite(x).all() and x @ x <= x_limit * x_limit and np.isfinite(z).all()
            and np.abs(z[:lay.Gamma.start]).max(initial=0.0) <= w_limit):
        return                                        # the common case, checked in one pass
    bad = ~np.isfinite(x)
    if bad.any():
        k = int(np.argmax(bad))
        raise Diverged("state", f"state {names[k]!r} read from the FMU is {x[k]} at t = {t:.6g}")
    nx = float(np.linalg.norm(x))
    if nx > x_limit:
        raise Diverged("state", f"||x|| = {nx:.3g} exceeded plant.divergence_limit = {x_limit:.3g} at t = {t:.6g}")
    s = lay.unpack(z)
    for label, value in (("parameter estimates theta", s.theta), ("critic weights Wc", s.Wc),
                         ("actor weights Wa", s.Wa), ("observer state x_hat", s.x_hat), ("gain Gamma", s.Gamma)):
        if not np.all(np.isfinite(value)):
            raise Diverged(label.split()[-1], f"{label} became non-finite at t = {t:.6g}")
        big = float(np.max(np.abs(value))) if value.size else 0.0
        if label != "gain Gamma" and big > w_limit:
            raise Diverged(label.split()[-1], f"{label} reached {big:.3g}, beyond controller.divergence_limit = "
                                              f"{w_limit:.3g}, at t = {t:.6g}")


def imex_step(y: np.ndarray, k1: np.ndarray, dt: float, block: slice, J: np.ndarray) -> np.ndarray:
    """Explicit Euler on ``y`` except the ``block`` (the parameter estimates), which takes a
    linearly implicit Euler step with its own Jacobian ``J``:
    ``y_b <- y_b + dt (I - dt J)^-1 k1_b``. For ``J = -k_theta Gamma_theta S`` this is
    stable for every step size, where explicit Euler needs ``dt * lambda_max < 2``."""
    out = y + dt * k1
    out[block] = y[block] + dt * np.linalg.solve(np.eye(len(J)) - dt * J, k1[block])
    return out


def _shift(block: slice, offset: int) -> slice:
    return slice(block.start + offset, block.stop + offset)


def step(fun, t, y, dt, k1, integrator, rtol, atol, J=None, block=None) -> np.ndarray:
    """One master step of ``y' = fun(t, y)`` with ``k1 = fun(t, y)`` already evaluated: the
    joint plant+controller ODE in Model Exchange, the controller's ODE with the measured
    state held in Co-Simulation. ``J`` and ``block`` are the parameter block's Jacobian
    and slice, for ``"imex"``."""
    if integrator == "euler":
        return y + dt * k1
    if integrator == "imex":
        return imex_step(y, k1, dt, block, J)
    if integrator == "rk4":
        k2 = fun(t + dt / 2, y + dt / 2 * k1)
        k3 = fun(t + dt / 2, y + dt / 2 * k2)
        k4 = fun(t + dt, y + dt * k3)
        return y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return _solve(fun, t, dt, y, integrator, rtol, atol)


_SCIPY_METHODS = {"scipy": "RK45", "radau": "Radau", "bdf": "BDF"}


def _solve(fun, t, dt, y, integrator, rtol, atol):
    """One master step by scipy's ``solve_ivp``: RK45 (``scipy``), or the implicit Radau IIA
    and BDF methods for stiff gains (large ``eta_c2``, ``eta_a2`` or ``k_theta``, as the
    sufficient conditions of `eq:conditions1` often demand)."""
    from scipy.integrate import solve_ivp
    sol = solve_ivp(fun, (t, t + dt), y, method=_SCIPY_METHODS[integrator], rtol=rtol, atol=atol)
    if not sol.success:
        raise FloatingPointError(f"scipy solver ({_SCIPY_METHODS[integrator]}) failed: {sol.message}")
    return sol.y[:, -1]
