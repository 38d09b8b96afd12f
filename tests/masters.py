"""Plain masters over fmpy's FMU classes, with no cladp-verify code in their loops: what
the exported FMUs are tested in."""
from __future__ import annotations

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from cladp_verify.fmu import build


class Slave3:
    """fmpy's FMU3Slave behind the few FMU2Slave calls the loops below make."""

    def __init__(self, folder, md, name):
        from fmpy.fmi3 import FMU3Slave
        self.fmu = FMU3Slave(guid=md.guid, unzipDirectory=str(folder), modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.fmu.instantiate()
        self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()

    def getReal(self, vr):
        return self.fmu.getFloat64(vr)

    def getInteger(self, vr):
        return self.fmu.getInt32(vr)

    def getFMUstate(self):
        return self.fmu.getFMUState()

    def setFMUstate(self, state):
        self.fmu.setFMUState(state)

    def serializeFMUstate(self, state):
        return self.fmu.serializeFMUState(state)

    def deSerializeFMUstate(self, data):
        return self.fmu.deserializeFMUState(data)

    def setReal(self, vr, values):
        self.fmu.setFloat64(vr, list(values))

    def doStep(self, currentCommunicationPoint, communicationStepSize):
        self.fmu.doStep(currentCommunicationPoint, communicationStepSize)

    def terminate(self):
        self.fmu.terminate()

    def freeInstance(self):
        self.fmu.freeInstance()


def slave(folder, md, name, start=None):
    if md.fmiVersion == "3.0":
        assert not start
        return Slave3(folder, md, name)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(folder), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    for var, value in (start or {}).items():
        fmu.setReal([next(v.valueReference for v in md.modelVariables if v.name == var)], [value])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu


class EulerPlant:
    """A Model Exchange plant FMU (FMI 2.0 or 3.0) stepped by explicit Euler at the master
    step, through fmpy's FMU2Model or FMU3Model: the schedule of a simple ME master
    (derivatives at the step's start, states and time set after it, then
    CompletedIntegratorStep)."""

    def __init__(self, folder, md, start: dict):
        from ctypes import POINTER, c_double
        self.v3 = md.fmiVersion.startswith("3")
        if self.v3:
            from fmpy.fmi3 import FMU3Model as Model
        else:
            from fmpy.fmi2 import FMU2Model as Model
        self.fmu = Model(guid=md.guid, unzipDirectory=str(folder), modelIdentifier=md.modelExchange.modelIdentifier,
                         instanceName="plant")
        self.fmu.instantiate()
        if not self.v3:
            self.fmu.setupExperiment(startTime=0.0)
        names = {v.name: v.valueReference for v in md.modelVariables}
        arrays: dict[str, dict[int, float]] = {}
        for name, value in start.items():
            if name in names:
                self.setReal([names[name]], [value])
            else:                                    # an element "p[3]" of an FMI 3.0 array, set whole
                base, index = name[:-1].split("[")
                arrays.setdefault(base, {})[int(index)] = value
        for base, elements in arrays.items():
            self.setReal([names[base]], [elements[i] for i in sorted(elements)])
        if self.v3:
            self.fmu.enterInitializationMode(startTime=0.0)
            self.fmu.exitInitializationMode()
            while self.fmu.updateDiscreteStates()[0]:
                pass
        else:
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
            while self.fmu.newDiscreteStates()[0]:
                pass
        self.fmu.enterContinuousTimeMode()
        self.nx = md.numberOfContinuousStates
        self.x, self.dx = np.zeros(self.nx), np.zeros(self.nx)
        self._p = lambda a: a.ctypes.data_as(POINTER(c_double))
        self.fmu.getContinuousStates(self._p(self.x), self.nx)

    def getReal(self, vr):
        return self.fmu.getFloat64(vr) if self.v3 else self.fmu.getReal(vr)

    def setReal(self, vr, values):
        if self.v3:
            self.fmu.setFloat64(vr, list(values))
        else:
            self.fmu.setReal(vr, values)

    def doStep(self, currentCommunicationPoint, communicationStepSize):
        if self.v3:
            self.fmu.getContinuousStateDerivatives(self._p(self.dx), self.nx)
        else:
            self.fmu.getDerivatives(self._p(self.dx), self.nx)
        self.x = self.x + communicationStepSize * self.dx
        self.fmu.setTime(currentCommunicationPoint + communicationStepSize)
        self.fmu.setContinuousStates(self._p(self.x), self.nx)
        self.fmu.completedIntegratorStep()

    def terminate(self):
        self.fmu.terminate()

    def freeInstance(self):
        self.fmu.freeInstance()


def learning_loop(scn, fmu, tmp_path, steps=None, plant_kind="CS"):
    """A plain loop over fmpy's FMU classes, no toolkit code in it: at each communication
    point the plant's state goes to the controller, whose u goes to the plant, then the
    plant steps (itself in CS; by the loop's explicit Euler in ME, :class:`EulerPlant`) and
    the controller steps. Returns the controller's final Wc, Wa, theta, the plant's final
    state, the history stack's count and replacements, and the controller and its model
    description."""
    cfg = scn.config
    plant_dir, _ = build.prepare(scn.fmu_path)
    cdir = extract(str(fmu), str(tmp_path / "controller"))
    pmd, cmd = read_model_description(str(plant_dir)), read_model_description(cdir)
    vr = lambda md, names: [next(v.valueReference for v in md.modelVariables if v.name == n) for n in names]
    start = {**dict(cfg.plant.parameters), **dict(zip(scn.state_vars, cfg.plant.x0 or []))}
    plant = slave(plant_dir, pmd, "plant", start) if plant_kind == "CS" else EulerPlant(plant_dir, pmd, start)
    ctrl = slave(cdir, cmd, "controller")
    xv, uv, cx, cu = vr(pmd, scn.state_vars), vr(pmd, scn.input_vars), vr(cmd, scn.state_vars), vr(cmd, scn.input_vars)
    L, p = scn.model.L, scn.model.p
    names = {"Wc": [f"Wc_{i + 1}" for i in range(L)], "Wa": [f"Wa_{i + 1}" for i in range(L)],
             "theta": [f"theta_{i + 1}" for i in range(p)]}
    dt = cfg.dt
    steps = steps if steps is not None else int(round(cfg.duration / dt))
    for k in range(steps + 1):
        x = plant.getReal(xv)
        ctrl.setReal(cx, x)
        u = ctrl.getReal(cu)
        if k == steps:
            break
        plant.setReal(uv, u)
        plant.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
        ctrl.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
    out = {key: np.array(ctrl.getReal(vr(cmd, v))) for key, v in names.items()}
    out["x"] = np.array(x)
    out["history"] = list(ctrl.getInteger(vr(cmd, ["history_count", "history_replacements"])))
    plant.terminate()
    plant.freeInstance()
    return out, ctrl, cmd


def out_of_order(folder: str) -> None:
    """A master that breaks the FMI order on the exported FMU extracted in ``folder`` (FMI
    2.0 or 3.0, Co-Simulation), over fmpy's FMU classes only, and prints what happened: a
    call out of order must be refused (an error status, fmpy's FMICallException) with the
    FMU's message in fmpy's log, the instance usable again after a reset; the FMU state
    restores what was set after it was saved; a second free and a call on a freed instance
    must return instead of crashing the host. Run in a subprocess (a crash ends only that)."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    md = read_model_description(folder)
    v3 = md.fmiVersion == "3.0"
    fmu = (FMU3Slave if v3 else FMU2Slave)(guid=md.guid, unzipDirectory=folder, instanceName="misused",
                                          modelIdentifier=md.coSimulation.modelIdentifier)
    step = float(md.defaultExperiment.stepSize) if md.defaultExperiment else 1e-3
    x = [next(v.valueReference for v in md.modelVariables if v.causality == "input")]
    get, set_ = (fmu.getFloat64, fmu.setFloat64) if v3 else (fmu.getReal, fmu.setReal)

    def refused(what, call):
        try:
            call()
        except FMICallException:
            print("refused:", what, flush=True)
            return
        print("ACCEPTED:", what, flush=True)

    def initialize():
        if not v3:
            fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()

    fmu.instantiate()
    refused("doStep before initialization", lambda: fmu.doStep(0.0, step))
    fmu.reset()
    refused("exitInitializationMode before enterInitializationMode", fmu.exitInitializationMode)
    fmu.reset()
    initialize()
    fmu.doStep(0.0, step)
    print("stepped", flush=True)
    refused("enterInitializationMode after initialization", fmu.enterInitializationMode)
    fmu.reset()
    initialize()
    state = fmu.getFMUState() if v3 else fmu.getFMUstate()
    set_(x, [0.7])
    (fmu.setFMUState if v3 else fmu.setFMUstate)(state)
    print("restored", get(x)[0], flush=True)
    fmu.terminate()
    refused("doStep after terminate", lambda: fmu.doStep(0.0, step))
    free = fmu.fmi3FreeInstance if v3 else fmu.fmi2FreeInstance
    free(fmu.component)
    free(fmu.component)
    print("freed twice", flush=True)
    refused("doStep on a freed instance", lambda: fmu.doStep(0.0, step))


def jacobi_loop(plant_dir, ctrl_dir, start: dict, wires: list, record: list, observed: list, dt: float, steps: int):
    """The schedule libcosim's fixed-step algorithm and ecos run an SSP with, as a plain
    loop over fmpy's FMU2Slave: after initialization the connections are applied until
    they settle (twice: the controller sees x(0), then the plant gets u(x(0))), then each step both FMUs step, all
    connected outputs are read, then written to the inputs. ``wires`` are ``(from, to)``
    pairs of ``("plant" | "ctrl", variable)``. Returns the plant's ``record`` at each
    communication point (row 0 the start) and the controller's ``observed`` at the end."""
    pmd, cmd = read_model_description(str(plant_dir)), read_model_description(str(ctrl_dir))
    fmus = {"plant": (slave(plant_dir, pmd, "plant", start), pmd), "ctrl": (slave(ctrl_dir, cmd, "ctrl"), cmd)}
    ref = lambda side, name: next(v.valueReference for v in fmus[side][1].modelVariables if v.name == name)
    get = lambda side, name: fmus[side][0].getReal([ref(side, name)])[0]
    trace = np.empty((steps + 1, len(record)))

    def exchange():
        values = [get(*a) for a, _ in wires]
        for (_, b), value in zip(wires, values):
            fmus[b[0]][0].setReal([ref(*b)], [value])
    exchange()
    exchange()                  # the plant's outputs reach the controller, then its u the plant
    trace[0] = [get("plant", v) for v in record]
    for k in range(steps):
        for f, _ in fmus.values():
            f.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
        exchange()
        trace[k + 1] = [get("plant", v) for v in record]
    final = np.array([get("ctrl", v) for v in observed])
    for f, _ in fmus.values():
        f.terminate()
        f.freeInstance()
    return trace, final


def _libcosim_execution(ssp, osp, dt: float):
    """A libcosim execution of ``ssp`` at step ``dt`` (or of the OspSystemStructure.xml
    ``osp``, which sets its own step), with a last-value observer: ``(execution, observer,
    component name -> slave index, component -> variable name -> reference)``."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    if osp is not None:
        ex = CosimExecution.from_osp_config_file(str(osp))
    else:
        ex = CosimExecution.from_ssp_file(str(ssp), step_size=round(dt * 1e9))  # nanoseconds
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    index = {s.name.decode(): s.index for s in ex.slave_infos()}
    refs = {k: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for k, i in index.items()}
    return ex, obs, index, refs


def libcosim_run(ssp, dt: float, steps: int, record: list, observed: list, start: dict, osp=None):
    """The SSP ``ssp`` in libcosim (libcosimpy), fixed step ``dt``, with the plant's
    ``start`` values set through libcosim's initial-value call (its SSP loader applies a
    component's parameter binding to parameters and inputs only); or, with ``osp`` (the
    unzipped SSP folder), its OspSystemStructure.xml loaded, start values and all, with no
    call of the test's. Returns the plant's ``record`` after each step and the
    controller's ``observed`` at the end."""
    ex, obs, index, refs = _libcosim_execution(ssp, osp, dt)
    if osp is not None:
        start = {}
    ctrl = next(k for k in index if k != "plant")
    for name, value in start.items():
        assert ex.real_initial_value(index["plant"], refs["plant"][name], float(value))
    trace = np.empty((steps, len(record)))
    for k in range(steps):
        assert ex.step(1)
        trace[k] = obs.last_real_values(index["plant"], [refs["plant"][v] for v in record])
    return trace, np.array(obs.last_real_values(index[ctrl], [refs[ctrl][v] for v in observed]))


def ecos_run(ssp, dt: float, steps: int, record: list, observed: list, ctrl: str):
    """The SSP ``ssp`` in ecos (ecospy), fixed step ``dt``, initialized with the parameter
    set ``run`` (the plant component's binding). Returns the plant's ``record`` at each
    communication point (row 0 the start) and the controller's (component ``ctrl``)
    ``observed`` at the end."""
    from ecospy import EcosSimulation
    from ecospy.lib import EcosLib
    EcosLib.set_log_level("err")
    sim = EcosSimulation(ssp_path=str(ssp), step_size=dt)
    assert sim.init(parameter_set="run")
    trace = np.empty((steps + 1, len(record)))
    trace[0] = [sim.get_real(f"plant::{v}") for v in record]
    for k in range(steps):
        sim.step()
        trace[k + 1] = [sim.get_real(f"plant::{v}") for v in record]
    final = np.array([sim.get_real(f"{ctrl}::{v}") for v in observed])
    sim.terminate()
    return trace, final


def system_loop(dirs: dict, start: dict, wires: list, controller: str, record: list, observed: list, dt: float,
                steps: int, schedule: str = "master"):
    """A plain loop over fmpy's FMU2Slave on the FMUs of an exported system SSP (``dirs``:
    component -> extracted folder, the controller's named ``controller``; ``start``:
    component -> start values set before initialization; ``wires``: ``(from, to)`` pairs of
    ``(component, variable)``), in one of three schedules:

    - ``"master"``, libcosim's fixed-step algorithm and ecos: after initialization every
      connection applied twice (the plant's outputs reach the controller, then its u the
      plant), then each step every FMU steps and all connected outputs are read, then
      written (so the plant gets the controller's output of the state one step back);
    - ``"fmpy"``, fmpy's ``simulate_ssp``: the same with every connected input at 0
      before the first step, no exchange after initialization;
    - ``"toolkit"``, ``cladp-verify run`` on the system in Co-Simulation with the
      ``jacobi`` schedule: each step the states go to the controller, its u to the plant,
      the system's own connections are applied from the outputs at the step's start, then
      every FMU steps.

    Returns ``record`` (``(component, variable)``) at each communication point (row 0 the
    start) and the ``observed`` at the end (the last point's, as the toolkit's ``final``)."""
    mds = {n: read_model_description(str(d)) for n, d in dirs.items()}
    fmus = {n: slave(d, mds[n], n, start.get(n)) for n, d in dirs.items()}
    vr = {n: {v.name: v.valueReference for v in md.modelVariables} for n, md in mds.items()}
    get = lambda c, v: fmus[c].getReal([vr[c][v]])[0]

    def exchange(ws):
        values = [get(*a) for a, _ in ws]
        for (_, (c, v)), value in zip(ws, values):
            fmus[c].setReal([vr[c][v]], [value])
    own = [w for w in wires if controller not in (w[0][0], w[1][0])]
    to_ctrl = [w for w in wires if w[1][0] == controller]
    from_ctrl = [w for w in wires if w[0][0] == controller]
    if schedule == "master":
        exchange(wires)
        exchange(wires)
    elif schedule == "fmpy":
        for _, (c, v) in wires:
            fmus[c].setReal([vr[c][v]], [0.0])
    trace = np.empty((steps + 1, len(record)))
    for k in range(steps + 1):
        if schedule == "toolkit":
            exchange(to_ctrl)
            exchange(from_ctrl)
        trace[k] = [get(*r) for r in record]
        if k == steps:
            break
        if schedule == "toolkit":
            exchange(own)
        for f in fmus.values():
            f.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
        if schedule != "toolkit":
            exchange(wires)
    final = np.array([get(controller, v) for v in observed])
    for f in fmus.values():
        f.terminate()
        f.freeInstance()
    return trace, final


def system_libcosim_run(ssp, dt: float, steps: int, record: list, observed: list, controller: str, start: dict,
                        osp=None):
    """:func:`libcosim_run` on a system SSP: ``record`` and ``observed`` are ``(component,
    variable)``, ``start`` component -> values set by libcosim's initial-value call (or,
    with ``osp``, none: the OspSystemStructure.xml's)."""
    ex, obs, index, refs = _libcosim_execution(ssp, osp, dt)
    if osp is not None:
        start = {}
    for comp, values in start.items():
        for name, value in values.items():
            assert ex.real_initial_value(index[comp], refs[comp][name], float(value))
    trace = np.empty((steps, len(record)))
    for k in range(steps):
        assert ex.step(1)
        trace[k] = [obs.last_real_values(index[c], [refs[c][v]])[0] for c, v in record]
    return trace, np.array([obs.last_real_values(index[controller], [refs[controller][v]])[0] for v in observed])


def system_ecos_run(ssp, dt: float, steps: int, record: list, observed: list, controller: str):
    """:func:`ecos_run` on a system SSP (``record``, ``observed``: ``(component, variable)``),
    initialized with the parameter set ``run`` (every plant component's binding)."""
    from ecospy import EcosSimulation
    from ecospy.lib import EcosLib
    EcosLib.set_log_level("err")
    sim = EcosSimulation(ssp_path=str(ssp), step_size=dt)
    assert sim.init(parameter_set="run")
    trace = np.empty((steps + 1, len(record)))
    trace[0] = [sim.get_real(f"{c}::{v}") for c, v in record]
    for k in range(steps):
        sim.step()
        trace[k + 1] = [sim.get_real(f"{c}::{v}") for c, v in record]
    final = np.array([sim.get_real(f"{controller}::{v}") for v in observed])
    sim.terminate()
    return trace, final
