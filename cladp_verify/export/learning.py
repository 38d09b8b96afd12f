"""The learning controller of a scenario as an FMI 2.0 Co-Simulation FMU
(``cladp-verify export SCENARIO -o controller.fmu --learning``).

The FMU holds the whole controller of `eq:observer`, `eq:ThetaUpdate` (with the history
stack of `eq:RankCond` and its Savitzky-Golay sampler), `eq:criticupdate`, `eq:actorupdate`
and `eq:Vu`: ``x_hat``, ``theta_hat``, ``Wc``, ``Wa`` and ``Gamma`` are its state, and it
learns online inside any FMI master. Its C is the controller kernel's
(``templates/kernel.c`` over the generated ``cv_terms``, with ``templates/controller.c``)
under the exported FMUs' FMI layer (``templates/layer.c`` with ``fmi2.c`` or ``fmi3.c``), stepped as the toolkit's loops step the kernel, so a
master that sets ``x``, reads ``u``, steps the plant and the controller reproduces
``cladp-verify run``: with the plant in CS the run with ``plant.kind = "CS"``, with the
plant in ME stepped by explicit Euler the ME run with ``euler`` or ``imex``
(tests/test_export.py).

What the scenario fixes is compiled in: the model, the cost ``Q``, ``R``, the terms at the
extrapolation points, the history stack's size, the Savitzky-Golay filter for the
scenario's ``dt`` (the FMU's fixed communication step), the probe, the divergence limits
and the integrator. The gains, ``history.start``, ``k_x``, ``Gamma_theta`` and the initial ``x_hat``,
``theta``, ``Wc``, ``Wa`` and ``Gamma`` are parameters, with the scenario's values as start
values.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import controllers, kernel
from ..errors import InputError
from ..identifier import SavitzkyGolay
from .archive import Variable, build_fmu, c_array, c_double, fmu_files, guid

IDENTIFIER = "controller"
INTEGRATORS = {"euler": 0, "imex": 1, "rk4": 2}
SCALAR_GAINS = ("eta_c1", "eta_c2", "eta_a1", "eta_a2", "beta", "nu", "Gamma_bar", "k_theta")


def learning_fmu(scn, out, fmi: int = 2) -> Path:
    """The learning controller of scenario ``scn`` as the FMI 2.0 (or, with ``fmi=3``,
    FMI 3.0) Co-Simulation FMU ``out``."""
    _check(scn)
    return build_fmu(_files(scn, fmi), out)


def _check(scn) -> None:
    cfg, file = scn.config, str(scn.path)
    if cfg.controller.algorithm != "cl":
        raise InputError("only the concurrent-learning controller (controller.algorithm = \"cl\") is exported "
                         "as a learning FMU", file=file, key="controller.algorithm")
    if cfg.controller.derivatives == "exact":
        raise InputError("the learning FMU runs in Co-Simulation, where the plant's derivatives are not available: "
                         'it samples x_dot with the Savitzky-Golay filter; use controller.derivatives = "savitzky-golay"',
                         file=file, key="controller.derivatives")
    if cfg.plant.integrator not in INTEGRATORS:
        raise InputError(f"the learning FMU steps with euler, imex or rk4 at its communication step, not "
                         f"{cfg.plant.integrator!r}", file=file, key="plant.integrator")


def variables(scn, z0: np.ndarray) -> list[Variable]:
    """The FMU's variables in value-reference order (Real from 1, then the two Integer
    outputs), in the blocks ``controller.c`` reads their value references by; ``z0`` the controller's packed initial
    state (the start values of its initial-state parameters)."""
    cfg, model = scn.config, scn.model
    n, p, L = model.n, model.p, model.L
    basis = [str(b) for b in cfg.system.basis]
    k = scn.gains
    rows = [Variable(v, "input", "continuous", 0.0, f"measured state {s}", block="x")
            for v, s in zip(scn.state_vars, cfg.system.states)]
    rows += [Variable(v, "output", "continuous", None, f"control input {s} (the policy of eq:Vu, plus the probe)",
                      feedthrough=True, block="u") for v, s in zip(scn.input_vars, cfg.system.inputs)]
    blocks = [("x_hat", [f"_{s}" for s in cfg.system.states], [f"observer state of {s}" for s in cfg.system.states]),
              ("theta", [f"_{i + 1}" for i in range(p)], [f"drift parameter estimate of {s}" for s in cfg.system.parameters]),
              ("Wc", [f"_{i + 1}" for i in range(L)], [f"critic weight of {b}" for b in basis]),
              ("Wa", [f"_{i + 1}" for i in range(L)], [f"actor weight of {b}" for b in basis]),
              ("Gamma", [f"_{a + 1}_{b + 1}" for a in range(L) for b in range(L)], ["critic gain"] * (L * L))]
    state = lambda name, desc, block: Variable(name, "output", "discrete", None, desc, feedthrough=False, block=block)
    rows += [state(name + s, d, "z") for name, suf, desc in blocks for s, d in zip(suf, desc)]
    rows += [Variable("delta", "output", "continuous", None, "instantaneous Bellman error (eq:delta3)", feedthrough=True,
                      block="delta"),
             state("lambda_min", "lambda_min of the history stack's sum Y'Y (eq:RankCond)", "lambda")]
    param = lambda name, value, desc: Variable(name, "parameter", "fixed", float(value), desc, block="par")
    rows += [param(g, getattr(k, g), "gain") for g in SCALAR_GAINS]
    rows += [param("history_start", cfg.history.start, "the history stack takes samples from this time on (s), as "
                   "history.start")]
    rows += [param(f"k_x_{a + 1}_{b + 1}", k.k_x[a, b], "observer gain (eq:observer)") for a in range(n) for b in range(n)]
    rows += [param(f"Gamma_theta_{a + 1}_{b + 1}", k.Gamma_theta[a, b], "identifier gain (eq:ThetaUpdate)")
             for a in range(p) for b in range(p)]
    initial = [(name + "0" + s, "initial " + d) for name, suf, desc in blocks for s, d in zip(suf, desc)]
    assert len(initial) == len(z0) == n + p + 2 * L + L * L
    rows += [param(name, value, desc) for (name, desc), value in zip(initial, z0)]
    rows += [Variable("history_count", "output", "discrete", None, "samples in the history stack", False, True, "hint"),
             Variable("history_replacements", "output", "discrete", None, "samples the history stack replaced", False,
                      True, "hint")]
    return rows


def _files(scn, fmi: int) -> dict[str, bytes]:
    cfg, model = scn.config, scn.model
    ctrl, z0 = controllers.build(scn, compiled=False)
    P, h = ctrl.points, cfg.history
    sg = SavitzkyGolay(h.savgol_window, h.savgol_order, cfg.dt, model.n).coeffs
    probe = cfg.probing
    amps = list(probe.amplitudes) if probe else []
    phases = list(probe.phases or [0.0] * len(amps)) if probe else []
    rows = variables(scn, z0)
    starts = [v.start for v in rows if v.causality == "parameter"]
    gid = guid("learning", scn.sha256, scn.config.model_dump_json(), *(["fmi3"] if fmi == 3 else []))
    head = [kernel.terms_source(model),
            f"#define CV_POINTS {len(P.xQx)}", f"#define CV_HISTORY {h.size}", f"#define CV_WINDOW {len(sg)}",
            f"#define CV_PAPER {int(cfg.controller.laws == 'paper')}",
            f"#define CV_FULL_ACTOR {int(cfg.controller.actor == 'full')}",
            f"#define CV_LEARNING {int(cfg.controller.learning)}",
            f"#define CV_INTEGRATOR {INTEGRATORS[cfg.plant.integrator]}",
            f"#define CV_DT {c_double(cfg.dt)}",
            f"#define CV_X_LIMIT {c_double(cfg.plant.divergence_limit)}",
            f"#define CV_W_LIMIT {c_double(cfg.controller.divergence_limit)}",
            f"#define CV_PROBES {len(amps)}",
            f"#define CV_PROBE_DECAY {c_double(probe.decay) if probe and probe.decay is not None else '0.0'}",
            f"#define CV_PROBE_OFF {c_double(probe.off_time) if probe and probe.off_time is not None else '-1.0'}",
            c_array("cv_Q", ctrl.Q.ravel()), c_array("cv_R", ctrl.R.ravel()), c_array("cv_Rinv", ctrl.Rinv.ravel()),
            c_array("cv_Pc", P.c.ravel()), c_array("cv_PA", P.A.ravel()), c_array("cv_PBg", P.Bg.ravel()),
            c_array("cv_PxQx", P.xQx.ravel()), c_array("cv_sg", sg),
            c_array("cv_probe_a", amps), c_array("cv_probe_w", list(probe.frequencies) if probe else []),
            c_array("cv_probe_p", phases),
            c_array("cv_start", starts)]
    source = [*head, kernel.template("inverse.c"), kernel.template("kernel.c"), kernel.template("controller.c")]
    desc = (f"The learning controller (concurrent-learning actor-critic, Kamalapurkar, Walters and Dixon) of "
            f"scenario {scn.name} (sha256 {scn.sha256}): {cfg.controller.laws} laws, {cfg.controller.actor} actor, "
            f"{cfg.plant.integrator} at the fixed communication step {cfg.dt!r}")
    return fmu_files(fmi, rows, source, identifier=IDENTIFIER, token=gid, me=False,
                     model_name="learning controller of " + scn.name, description=desc, tag="Controller",
                     step=float(cfg.dt), stop=float(cfg.duration),
                     annotation={"scenario": scn.name, "scenarioSha256": scn.sha256, "laws": cfg.controller.laws,
                                 "integrator": cfg.plant.integrator, "stepSize": repr(float(cfg.dt))})
