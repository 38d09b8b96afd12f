"""The learning controller of a scenario as an FMI 2.0 Co-Simulation FMU
(``cladp-verify export SCENARIO -o controller.fmu --learning``).

The FMU holds the whole controller of `eq:observer`, `eq:ThetaUpdate` (with the history
stack of `eq:RankCond` and its sampler, a Savitzky-Golay derivative or the integral form),
`eq:criticupdate`, `eq:actorupdate` and `eq:Vu`: ``x_hat``, ``theta_hat``, ``Wc``, ``Wa`` and ``Gamma`` are its state, and it
learns online inside any FMI master. Its C is the controller kernel's
(``templates/kernel.c`` over the generated ``cv_terms``, with ``templates/controller.c``)
under the exported FMUs' FMI layer (``templates/layer.c`` with ``fmi2.c`` or ``fmi3.c``), stepped as the toolkit's loops step the kernel, so a
master that sets ``x``, reads ``u``, steps the plant and the controller reproduces
``cladp-verify run``: with the plant in CS the run with ``plant.kind = "CS"``, with the
plant in ME stepped by explicit Euler the ME run with ``euler`` or ``imex``
(tests/test_export.py).

What the scenario fixes is compiled in: the model, the cost ``Q``, ``R``, the terms at the
extrapolation points, the history stack's size, the sampler's window for the scenario's
``dt`` (the FMU's fixed communication step; :func:`~cladp_verify.controllers.sample_window`), the probe, the divergence limits
and the integrator. The gains, ``history.start``, ``k_x``, ``Gamma_theta`` and the initial ``x_hat``,
``theta``, ``Wc``, ``Wa`` and ``Gamma`` are parameters, with the scenario's values as start
values.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import controllers, kernel, laws
from ..errors import InputError
from ..layout import CONTROLLER_STATE, Counter, Field, Table
from .archive import Variable, build_fmu, c_array, c_double, fmu_files, guid, overrides_annotation, overrides_note

IDENTIFIER = "controller"
#: The integrators the FMU steps with, ``CV_<NAME>`` in C (``CV_INTEGRATOR`` is the scenario's).
INTEGRATORS = {"euler": 0, "imex": 1, "rk4": 2}
SCALAR_GAINS = ("eta_c1", "eta_c2", "eta_a1", "eta_a2", "beta", "nu", "Gamma_bar", "k_theta")

#: The FMU's parameter vector (its ``VR_PAR`` block, ``controller.c``'s ``par``), written
#: once: :func:`variables` names its rows from it and the C reads ``CV_PAR_<FIELD>``; ``z``
#: is the size of the controller vector.
PARAMETERS = Table("PAR", (*(Field(g, (), "gain") for g in SCALAR_GAINS),
                           Field("history_start", (), "the history stack takes samples from this time on (s), as "
                                 "history.start"),
                           Field("k_x", ("n", "n"), "observer gain (eq:observer)"),
                           Field("Gamma_theta", ("p", "p"), "identifier gain (eq:ThetaUpdate)"),
                           Field("z0", ("z",), "the initial controller vector")))

#: The Integer outputs: the history stack's counters (``cv_ctx``'s ``Hint``) that ``controller.c``
#: reads through ``cv_int_outputs``, in value-reference order.
INT_OUTPUTS = (("history_count", Counter.COUNT, "samples in the history stack"),
               ("history_replacements", Counter.REPLACEMENTS, "samples the history stack replaced"))


def learning_fmu(scn, out, fmi: int = 2) -> Path:
    """The learning controller of scenario ``scn`` as the FMI 2.0 (or, with ``fmi=3``,
    FMI 3.0) Co-Simulation FMU ``out``."""
    _check(scn)
    return build_fmu(_files(scn, fmi), out)


def _check(scn) -> None:
    cfg, file = scn.config, scn.file
    law = laws.get(cfg.controller.algorithm)
    if law.kernel is None:
        with_kernel = ", ".join(repr(name) for name, b in laws.BUILTIN.items() if b.kernel)
        raise InputError(f"the law {law.name!r} has no compiled kernel, and the learning FMU is the kernel's C: only "
                         f"a law with one ({with_kernel}) is exported as a learning FMU", file=file, key=laws.KEY)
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
    p, L = model.p, model.L
    basis = [str(b) for b in cfg.system.basis]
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
    rows += _parameters(scn, [(name + "0" + s, "initial " + d) for name, suf, desc in blocks for s, d in zip(suf, desc)],
                        z0)
    rows += [Variable(name, "output", "discrete", None, desc, False, True, "hint") for name, _, desc in INT_OUTPUTS]
    return rows


def _parameters(scn, initial: list[tuple[str, str]], z0: np.ndarray) -> list[Variable]:
    """The rows of the block ``par``, field by field of :data:`PARAMETERS`, the scenario's
    values as start values: a scalar by its name, a matrix entry as ``k_x_1_2``, the
    entries of ``z0`` by the names and descriptions in ``initial``."""
    model, k = scn.model, scn.gains
    values = {**{g: getattr(k, g) for g in SCALAR_GAINS}, "history_start": scn.config.history.start,
              "k_x": k.k_x, "Gamma_theta": k.Gamma_theta, "z0": z0}
    rows = []
    for f in PARAMETERS.fields:
        a = np.asarray(values[f.name], float)
        named = initial if f.name == "z0" else \
            [(f.name + "".join(f"_{i + 1}" for i in at), f.doc) for at in np.ndindex(a.shape)]
        rows += [Variable(name, "parameter", "fixed", float(v), desc, block="par")
                 for (name, desc), v in zip(named, a.ravel(), strict=True)]
    assert len(rows) == PARAMETERS.at(n=model.n, p=model.p, z=len(z0)).size
    assert len(z0) == CONTROLLER_STATE.at(n=model.n, p=model.p, m=model.m, L=model.L).size
    return rows


def _files(scn, fmi: int) -> dict[str, bytes]:
    cfg, model = scn.config, scn.model
    ctrl, z0 = controllers.build(scn, compiled=False)
    P, h = ctrl.points, cfg.history
    win = controllers.sample_window(scn)
    assert win is not None                     # _check refused exact derivatives
    probe = cfg.probing
    amps = list(probe.amplitudes) if probe else []
    phases = list(probe.phases or [0.0] * len(amps)) if probe else []
    rows = variables(scn, z0)
    flags = laws.kernel_flags(cfg.controller.laws, cfg.controller.actor)     # the law's variants in cv_ctx
    starts = [v.start for v in rows if v.causality == "parameter"]
    gid = guid("learning", scn.sha256, scn.config.model_dump_json(), *(["fmi3"] if fmi == 3 else []))
    head = [kernel.terms_source(model),
            f"#define CV_POINTS {len(P.xQx)}", f"#define CV_HISTORY {h.size}", f"#define CV_WINDOW {win.size}", f"#define CV_CENTRED {int(win.centred)}",
            *PARAMETERS.at(n=model.n, p=model.p, z=len(z0)).c_defines(),
            "static const int cv_int_outputs[] = {" + ", ".join(f"CV_HINT_{c.name}" for _, c, _ in INT_OUTPUTS) + "};",
            "#define CV_SET_KERNEL_FLAGS(k) (" + ", ".join(f"(k)->{f} = {v}" for f, v in flags.items()) + ")",
            f"#define CV_LEARNING {int(cfg.controller.learning)}",
            *(f"#define CV_{name.upper()} {code}" for name, code in INTEGRATORS.items()),
            f"#define CV_INTEGRATOR {INTEGRATORS[cfg.plant.integrator]}",
            f"#define CV_DT {c_double(cfg.dt)}",
            f"#define CV_X_LIMIT {c_double(cfg.plant.divergence_limit)}",
            f"#define CV_W_LIMIT {c_double(cfg.controller.divergence_limit)}",
            f"#define CV_PROBES {len(amps)}",
            f"#define CV_PROBE_DECAY {c_double(probe.decay) if probe and probe.decay is not None else '0.0'}",
            f"#define CV_PROBE_OFF {c_double(probe.off_time) if probe and probe.off_time is not None else '-1.0'}",
            c_array("cv_Q", ctrl.Q.ravel()), c_array("cv_R", ctrl.R.ravel()), c_array("cv_Rinv", ctrl.Rinv.ravel()),
            c_array("cv_Pc", P.c.ravel()), c_array("cv_PA", P.A.ravel()), c_array("cv_PBg", P.Bg.ravel()),
            c_array("cv_PxQx", P.xQx.ravel()), c_array("cv_wx", win.c), c_array("cv_wb", win.b),
            c_array("cv_wnow", win.now), c_array("cv_wprev", win.prev),
            c_array("cv_probe_a", amps), c_array("cv_probe_w", list(probe.frequencies) if probe else []),
            c_array("cv_probe_p", phases),
            c_array("cv_start", starts)]
    source = [*head, kernel.template("inverse.c"), kernel.template("kernel.c"), kernel.template("controller.c")]
    desc = (f"The learning controller (concurrent-learning actor-critic, Kamalapurkar, Walters and Dixon) of "
            f"scenario {scn.name} (sha256 {scn.sha256}): {cfg.controller.laws} laws, {cfg.controller.actor} actor, "
            f"{cfg.plant.integrator} at the fixed communication step {cfg.dt!r}{overrides_note(scn)}")
    return fmu_files(fmi, rows, source, identifier=IDENTIFIER, token=gid, me=False,
                     model_name="learning controller of " + scn.name, description=desc, tag="Controller",
                     step=float(cfg.dt), stop=float(cfg.duration),
                     annotation={"scenario": scn.name, "scenarioSha256": scn.sha256, "laws": cfg.controller.laws,
                                 "integrator": cfg.plant.integrator, "stepSize": repr(float(cfg.dt)),
                                 **overrides_annotation(scn)})
