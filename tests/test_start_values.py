"""A start value that the FMU ignores (issue 27): the states are read back after
initialization and compared with plant.x0; Model Exchange falls back to
SetContinuousStates, Co-Simulation refuses with exit 2 naming the variable, and
settings.x0_written records what took effect."""
from __future__ import annotations

import json
import shutil
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from shipped import FMUS, ROOT, SCENARIOS

from cladp_verify import scenario, simulation
from cladp_verify.cli import main
from cladp_verify.errors import InputError
from cladp_verify.fmu import source

SETTABLE = "return (c->mode & BEFORE_INIT_DONE) != 0 && X_START_OFF[off - X_OFF] < 0;"


@pytest.fixture
def ignoring_fmu(tmp_path) -> Path:
    """The mass-spring-damper whose position is declared as JModelica declared
    ``heatCapacitor.T``: local, ``initial = "exact"`` with a start value, settable before
    initialization, and yet started from its parameter ``pos_start`` (1.0) whatever is set."""
    src = tmp_path / "src"
    shutil.copytree(FMUS / "src" / "common", src / "common")
    layer = src / "common" / "layer.h"
    text = layer.read_text()
    assert SETTABLE in text
    layer.write_text(text.replace(SETTABLE, "return (c->mode & BEFORE_INIT_DONE) != 0;"))
    model = src / "ignores"
    shutil.copytree(ROOT / "tests" / "fmus" / "calculated_msd", model)
    shutil.copy(FMUS / "src" / "mass_spring_damper" / "model.c", model / "model.c")
    data = tomllib.loads((model / "model.toml").read_text())
    data["name"] = "ignores"
    data["states"][1].pop("initial")                       # vel takes its start value
    (model / "model.toml").write_text(tomli_w.dumps(data))
    packed = source.pack(model, tmp_path / "packed.fmu")
    out = tmp_path / "ignores.fmu"
    with zipfile.ZipFile(packed) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            body = zin.read(item)
            if item.filename == "modelDescription.xml":
                xml = body.decode()
                old = ('causality="output" variability="continuous" initial="calculated"><Real unit="m"/>')
                assert old in xml
                body = xml.replace(old, 'causality="local" variability="continuous" initial="exact">'
                                        '<Real start="1.0" unit="m"/>').encode()
            zout.writestr(item, body)
    return out


def _scenario(tmp_path: Path, fmu: Path, kind: str) -> Path:
    data = tomllib.loads((SCENARIOS / "mass_spring_damper_lqr.toml").read_text())
    data.update(name=f"ignores_{kind}", duration=0.5)
    data["plant"].update(fmu=str(fmu), kind=kind, x0=[0.3, 0.2])
    data["verification"]["enabled"] = False
    data["gates"] = []
    path = tmp_path / f"ignores_{kind}.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def test_the_fmu_really_ignores_the_start_value(ignoring_fmu, tmp_path):
    """The oracle: fmpy's own simulate_fmu, given pos = 0.3 as a start value, starts at 1."""
    from fmpy import simulate_fmu

    from cladp_verify.fmu import build
    built = build.build_fmu(ignoring_fmu, tmp_path / "built.fmu")
    res = simulate_fmu(str(built), fmi_type="ModelExchange", start_values={"pos": 0.3, "vel": 0.2}, stop_time=0.01,
                       output=["pos", "vel"])
    assert res["pos"][0] == 1.0 and res["vel"][0] == 0.2


def test_model_exchange_sets_the_ignored_start_value_as_a_state(ignoring_fmu, tmp_path):
    path = _scenario(tmp_path, ignoring_fmu, "ME")
    res = simulation.simulate(scenario.load(path))
    assert res.status == "completed", res.failure
    np.testing.assert_array_equal(res.series["x"][0], [0.3, 0.2])
    assert res.settings.x0_written == {"start_values": ["vel"], "continuous_states": ["pos"],
                                       "start_values_ignored": ["pos"]}


def test_co_simulation_refuses_an_ignored_start_value_naming_it(ignoring_fmu, tmp_path, capsys):
    path = _scenario(tmp_path, ignoring_fmu, "CS")
    with pytest.raises(InputError) as err:
        simulation.simulate(scenario.load(path))
    message = str(err.value)
    for words in ("'pos'", "causality = local", "initial = exact", "starts at 1 ", "not at 0.3", "pos_start",
                  "plant.x0", str(path)):
        assert words in message, (words, message)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "-q"]) == 2
    err_text = capsys.readouterr().err
    assert "plant.x0" in err_text and "'pos'" in err_text and "Traceback" not in err_text
    assert len(err_text.strip().splitlines()) == 1, err_text


def test_start_values_that_take_are_recorded_as_such(tmp_path):
    """The shipped CS plant takes its start values: nothing moves, nothing ignored."""
    res = simulation.simulate(scenario.load(SCENARIOS / "mass_spring_damper_lqr.toml", ["duration=0.01"]))
    assert res.settings.x0_written == {"start_values": ["pos", "vel"], "continuous_states": [],
                                       "start_values_ignored": []}
    assert json.loads(json.dumps(res.settings.x0_written)) == res.settings.x0_written


@pytest.fixture(scope="module")
def pythonfmu_ignoring(tmp_path_factory) -> Path:
    """A Co-Simulation FMU made by pythonfmu (a generator on the package registry) whose
    Python model starts x1 from its parameter x1_start in exit_initialization_mode, so
    that the start value of x1 (an output, initial = exact) is set and then ignored."""
    from foreign import PYTHONFMU_IGNORING_SOURCE, pythonfmu_oscillator
    return pythonfmu_oscillator(tmp_path_factory.mktemp("pythonfmu-ignores"), PYTHONFMU_IGNORING_SOURCE,
                                "IgnoringOscillator")


def _oscillator_run(fmu: Path, *more: str) -> list[str]:
    """The mass-spring-damper scenario (the same plant: k = 2, c = 0.5, m = 1) on the
    pythonfmu FMU, in CS from x(0) = [0.3, 0.2], 0.5 s."""
    return ["run", str(SCENARIOS / "mass_spring_damper_lqr.toml"), "--set", f'plant.fmu="{fmu}"',
            "--set", 'plant.variables={x1="x1", x2="x2"}', "--set", "plant.x0=[0.3, 0.2]", "--set", "duration=0.5",
            "--set", "verification.enabled=false", "--set", "gates=[]", *more]


def test_a_pythonfmu_cs_fmu_that_ignores_a_start_value_is_refused_and_runs_once_told_where_it_starts(
        pythonfmu_ignoring, tmp_path, capsys):
    """The oracle: fmpy's simulate_fmu, given x1 = 0.3 as a start value, starts at 1.
    The toolkit's run refuses it in one line, exit 2, naming x1, its causality and
    initial, where it started and the parameter x1_start that looks like its start value;
    no results are written. Told so (plant.parameters.x1_start = 0.3) the run starts at
    x(0) = [0.3, 0.2] and records that the start values took."""
    from fmpy import simulate_fmu
    r = simulate_fmu(str(pythonfmu_ignoring), start_values={"x1": 0.3, "x2": 0.2}, stop_time=0.01,
                     output=["x1", "x2"])
    assert r["x1"][0] == 1.0 and r["x2"][0] == 0.2
    out = tmp_path / "out"
    assert main([*_oscillator_run(pythonfmu_ignoring), "--out", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for words in ("[plant.x0]", "'x1'", "causality = output", "initial = exact", "starts at 1 ", "not at 0.3",
                  "x1_start", "plant.parameters"):
        assert words in err, (words, err)
    assert not (out / "results.json").exists()
    assert main([*_oscillator_run(pythonfmu_ignoring, "--set", "plant.parameters={x1_start=0.3}"), "--out", str(out),
                 "-q", "--no-isolate"]) == 0, capsys.readouterr().err
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "completed"
    assert res["settings"]["x0_written"]["start_values_ignored"] == []
    from cladp_verify import results
    np.testing.assert_array_equal(results.load(out).series["x"][0], [0.3, 0.2])
