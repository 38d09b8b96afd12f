"""FMUs the toolkit did not generate: FMUs for each plant feature written for the tests
(``tests/fmus/``: events, calculated initial states, Co-Simulation only, FMI 3.0
structural parameters with array states, binary only), and FMUs made by generators on the
package registry (qfmu's state-space FMU, a pythonfmu Co-Simulation FMU, an OpenModelica
export shipped in the gemseo-fmu wheel)."""
from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from shipped import FMUS, ROOT

TESTS = ROOT / "tests" / "fmus"

# the qfmu plant: x' = A x + B u, the mass-spring-damper (m = 1, c = 0.5, k = 2)
QFMU_A = [[0.0, 1.0], [-2.0, -0.5]]
QFMU_B = [[0.0], [1.0]]

PYTHONFMU_SOURCE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class Oscillator(Fmi2Slave):
    """x1' = x2, x2' = -k x1 - c x2 + u, RK4 inside doStep (internal step 1 ms)."""

    author = "cladp-verify tests"
    description = "damped oscillator, a Python co-simulation FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k, self.c, self.x1, self.x2, self.u = 2.0, 0.5, 1.0, 0.0, 0.0
        self.register_variable(Real("k", causality=Fmi2Causality.parameter, variability="fixed"))
        self.register_variable(Real("c", causality=Fmi2Causality.parameter, variability="fixed"))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x1", causality=Fmi2Causality.output))
        self.register_variable(Real("x2", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        f = lambda a, b: (b, -self.k * a - self.c * b + self.u)
        n = max(1, round(step_size / 1e-3))
        h = step_size / n
        for _ in range(n):
            a1, b1 = f(self.x1, self.x2)
            a2, b2 = f(self.x1 + h / 2 * a1, self.x2 + h / 2 * b1)
            a3, b3 = f(self.x1 + h / 2 * a2, self.x2 + h / 2 * b2)
            a4, b4 = f(self.x1 + h * a3, self.x2 + h * b3)
            self.x1 += h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
            self.x2 += h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
        return True
'''


def own(name: str, out: Path) -> Path:
    """Pack ``tests/fmus/<name>`` (a model folder over the shared layer, or a complete
    hand-written FMU folder with its own modelDescription.xml) into ``out/<name>.fmu``."""
    from cladp_verify.fmu import source
    src = TESTS / name
    if (src / "modelDescription.xml").exists():
        return _zip(src, out / f"{name}.fmu")
    work = out / "src"
    if not (work / "common").exists():
        shutil.copytree(FMUS / "src" / "common", work / "common")
    shutil.copytree(src, work / name, dirs_exist_ok=True)
    if not (work / name / "model.c").exists():        # the shipped mass-spring-damper's equations
        shutil.copy(FMUS / "src" / "mass_spring_damper" / "model.c", work / name / "model.c")
    return source.pack(work / name, out / f"{name}.fmu")


def _zip(folder: Path, target: Path) -> Path:
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(folder).as_posix())
    return target


def binary_only(fmu: Path, target: Path) -> Path:
    """``fmu`` compiled for this platform (``fmu build``) with its sources removed, laid
    out as tools such as OpenModelica export binary FMUs."""
    from cladp_verify.fmu import build
    built = build.build_fmu(fmu, target.with_suffix(".built.fmu"))
    return strip_sources(built, target)


def rewrite(fmu: Path, target: Path, change=lambda name, data: data, add: dict | None = None) -> Path:
    """A copy of the FMU archive ``fmu`` at ``target``, each member's bytes passed through
    ``change(name, data)`` (None leaves the member out), with the members ``add`` (name ->
    data) added: the damaged and hostile variants of a shipped FMU."""
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = change(item.filename, zin.read(item.filename))
            if data is not None:
                zout.writestr(item, data)
        for name, data in (add or {}).items():
            zout.writestr(name, data)
    return target


def edit_model_description(fmu: Path, target: Path, old: bytes, new: bytes, add: dict | None = None) -> Path:
    """A copy of ``fmu`` whose modelDescription.xml has ``old`` replaced by ``new`` (and the
    members ``add``, as :func:`rewrite`); ``old`` must stand there."""
    with zipfile.ZipFile(fmu) as z:
        assert old in z.read("modelDescription.xml"), f"{old!r} is not in {fmu}'s modelDescription.xml"
    return rewrite(fmu, target, lambda name, data: data.replace(old, new) if name == "modelDescription.xml" else data,
                   add)


def strip_sources(fmu: Path, target: Path) -> Path:
    return rewrite(fmu, target, lambda name, data: None if name.startswith("sources/") else data)


def qfmu_statespace(out: Path, A=QFMU_A, B=QFMU_B, name: str = "qfmu_msd") -> Path:
    """qfmu's state-space FMU (FMI 2.0 ME and CS; states x1, x2 with calculated start,
    start parameters x1_start, x2_start; qfmu compiles it with gcc) of ``x' = A x + B u``."""
    import json
    target = out / f"{name}.fmu"
    subprocess.run([sys.executable, "-m", "qfmu", "ss", "--A", json.dumps(A), "--B", json.dumps(B),
                    "--x0", "[1, 0]", "--output", str(target)], check=True, capture_output=True, cwd=out)
    return target


# a pythonfmu oscillator that starts x1 from its parameter x1_start whatever x1 was set to
# (as a Python model that initializes its state in exit_initialization_mode does)
PYTHONFMU_IGNORING_SOURCE = PYTHONFMU_SOURCE.replace(
    '        self.register_variable(Real("u", causality=Fmi2Causality.input))',
    '        self.x1_start = 1.0\n'
    '        self.register_variable(Real("x1_start", causality=Fmi2Causality.parameter, variability="fixed"))\n'
    '        self.register_variable(Real("u", causality=Fmi2Causality.input))').replace(
    "    def do_step(self, current_time, step_size):",
    "    def exit_initialization_mode(self):\n        self.x1 = self.x1_start\n\n"
    "    def do_step(self, current_time, step_size):").replace(
    'Real("x1", causality=Fmi2Causality.output)', 'Real("x1", causality=Fmi2Causality.output, initial=Fmi2Initial.exact)').replace(
    'Real("x2", causality=Fmi2Causality.output)', 'Real("x2", causality=Fmi2Causality.output, initial=Fmi2Initial.exact)').replace(
    "import Fmi2Causality, Fmi2Slave, Real", "import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real").replace(
    "class Oscillator(", "class IgnoringOscillator(")


def pythonfmu_oscillator(out: Path, source: str = PYTHONFMU_SOURCE, model: str = "Oscillator") -> Path:
    """A Co-Simulation-only FMI 2.0 FMU made by pythonfmu (a binary that runs Python) of
    the Python model ``source`` (class ``model``, in a module of its own name: pythonfmu's
    FMUs import their module by name, so two models of one module name in one process
    would share the first one's class)."""
    script = out / f"{model.lower()}.py"
    script.write_text(source)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(out)],
                   check=True, capture_output=True, cwd=out)
    return out / f"{model}.fmu"


def openmodelica_mass_damper(out: Path) -> Path:
    """``Mass_Damper.fmu``, exported by OpenModelica 1.19 (FMI 2.0, ME and CS, binary and
    sources, dotted variable names, a state with a calculated start), from the gemseo-fmu
    wheel on the package registry (installed without its dependencies; only the file is
    used)."""
    return gemseo_fmu_file("Mass_Damper", out)


# the other FMUs of the gemseo-fmu wheel: OpenModelica 1.21 mass-spring systems whose
# parameters (k1, m1, ...) are inputs, OpenModelica 1.20 ones with no state (add) or no
# input (ramp), and a PythonFMU3 0.2.2 FMI 3.0 Co-Simulation FMU
GEMSEO_FMUS = ("Mass_Damper", "MassSpringSystem", "MassSpringSubSystem1", "MassSpringSubSystem2", "add", "ramp",
               "FMU3Model")


def gemseo_fmu_file(name: str, out: Path) -> Path:
    """``<name>.fmu`` of the gemseo-fmu wheel (:data:`GEMSEO_FMUS`), copied into ``out``."""
    spec = importlib.util.find_spec("gemseo_fmu")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("gemseo-fmu is not installed: .ci/run installs it with pip install --no-deps")
    src = Path(list(spec.submodule_search_locations)[0]) / "problems" / "fmu_files" / "linux" / f"{name}.fmu"
    return Path(shutil.copy(src, out / f"{name}.fmu"))
