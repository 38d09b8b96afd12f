"""``cladp-verify simulate``: the FMU alone through the toolkit's ME and CS loops, against
fmpy's ``simulate_fmu`` on the same grid (Co-Simulation: the same doStep per output
interval; Model Exchange: ``euler`` against fmpy's ``Euler``), with start values and inputs
from a CSV file in fmpy's format; and its bad input, one line and exit 2."""
from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.util import read_csv, write_csv
from shipped import FMUS

from cladp_verify.cli import main
from cladp_verify.fmu.build import prepare

CASES = [("two_state", "ME", {"x1": 0.5, "theta2": 0.8}), ("two_state", "CS", {"x1": 0.5, "theta2": 0.8}),
         ("dc_motor", "ME", {"angle": 0.2, "current": -0.1}), ("dc_motor", "CS", {"angle": 0.2, "current": -0.1})]


@pytest.fixture
def inputs(tmp_path):
    """u(t) = sin(3t) + 0.3t at 9 points over [0, 2], held after 2 s: fmpy's input table and its CSV."""
    t = np.linspace(0.0, 2.0, 9)
    table = np.zeros(len(t), dtype=[("time", float), ("u", float)])
    table["time"], table["u"] = t, np.sin(3 * t) + 0.3 * t
    path = tmp_path / "u.csv"
    write_csv(str(path), table)
    return table, path


def _columns(result, names):
    """fmpy's result as one column per recorded name (an array variable ``y`` is ``y[1]``, ``y[2]``, ...)."""
    out = {}
    for n in names:
        base, _, idx = n.partition("[")
        out[n] = result[base] if not idx else result[base][:, int(idx[:-1]) - 1]
    return out


@pytest.mark.parametrize("name, kind, start", CASES)
def test_simulate_matches_fmpy_simulate_fmu(name, kind, start, inputs, tmp_path, capsys):
    """The output CSV of ``simulate`` against ``simulate_fmu`` to 1e-12 in every column, on the grid
    of 2.5 s at 1 ms (past the input table's end, where both hold its last value)."""
    table, csv = inputs
    out = tmp_path / "out.csv"
    args = ["simulate", str(FMUS / f"{name}.fmu"), "--fmi-type", kind, "--stop-time", "2.5", "--step-size", "1e-3",
            "--solver", "euler", "--input-file", str(csv), "--output-file", str(out)]
    assert main(args + [f"--start={k}={v}" for k, v in start.items()]) == 0
    said = capsys.readouterr().out
    assert said.startswith("2501 rows, t = 0 .. 2.5 s; wrote ")
    ours = read_csv(out)
    names = list(ours.dtype.names[1:])
    assert names and names == [n for n in names if not n.startswith("der(")]       # the FMU's outputs
    folder, _ = prepare(FMUS / f"{name}.fmu")
    ref = simulate_fmu(str(folder), fmi_type="ModelExchange" if kind == "ME" else "CoSimulation", stop_time=2.5,
                       solver="Euler", step_size=1e-3, output_interval=1e-3, start_values=start, input=table,
                       output=sorted({n.split("[")[0] for n in names}))
    assert len(ours) == len(ref) == 2501
    assert np.max(np.abs(ours["time"] - ref["time"])) <= 1e-12
    theirs = _columns(ref, names)
    diff = max(float(np.max(np.abs(ours[n] - theirs[n]))) for n in names)
    assert diff <= 1e-12, diff
    assert ours[names[0]][0] == pytest.approx(start[names[0]], abs=0)             # the start value took
    moved = max(float(np.ptp(ours[n])) for n in names)
    assert moved > 0.1                                                            # the input drove it


def test_output_interval_and_start_values_without_inputs(tmp_path, capsys):
    """Every 10th step recorded, fmpy's grid; ME with rk4 against fmpy's CVode at rtol 1e-10 (RK4's error
    at 1 ms is far below 1e-8 on this plant); a start value of a parameter changes the trajectory."""
    out = tmp_path / "o.csv"
    fmu = FMUS / "mass_spring_damper.fmu"
    assert main(["simulate", str(fmu), "--fmi-type", "ModelExchange", "--stop-time", "3", "--step-size", "1e-3",
                 "--output-interval", "0.01", "--start", "pos=0.4", "--start", "k=5", "--output-file", str(out)]) == 0
    ours = read_csv(out)
    folder, _ = prepare(fmu)
    ref = simulate_fmu(str(folder), fmi_type="ModelExchange", stop_time=3, output_interval=0.01,
                       relative_tolerance=1e-10, start_values={"pos": 0.4, "k": 5.0}, output=["pos", "vel"])
    assert len(ours) == 301 and np.allclose(ours["time"], np.arange(301) * 0.01, rtol=0, atol=1e-12)
    for n in ("pos", "vel"):
        assert np.max(np.abs(ours[n] - np.interp(ours["time"], ref["time"], ref[n]))) < 1e-8, n
    soft = tmp_path / "soft.csv"
    assert main(["simulate", str(fmu), "--fmi-type", "ME", "--stop-time", "3", "--step-size", "1e-3",
                 "--output-interval", "0.01", "--start", "pos=0.4", "--output-file", str(soft)]) == 0
    assert np.max(np.abs(read_csv(soft)["pos"] - ours["pos"])) > 0.05            # k = 2 against k = 5
    capsys.readouterr()


def _bad(args, capsys, *needles):
    assert main(["simulate", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cladp-verify: error: ") and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    fmu = str(FMUS / "two_state.fmu")
    _bad([fmu, "--start", "nope=1"], capsys, "[--start]", "no variable 'nope'")
    _bad([fmu, "--start", "x1=one"], capsys, "[--start]", "NAME=NUMBER")
    _bad([fmu, "--start", "der(x1)=1"], capsys, "[--start]", "takes no start value")
    _bad([fmu, "--stop-time", "1", "--step-size", "0.3"], capsys, "[--stop-time]", "whole multiple")
    _bad([fmu, "--step-size", "-1"], capsys, "[--step-size]", "positive")
    _bad([fmu, "--step-size", "1e-3", "--output-interval", "1.5e-3"], capsys, "[--output-interval]")
    _bad([fmu, "--output-variables", "x1", "zz"], capsys, "[--output-variables]", "'zz'")
    _bad([str(tmp_path / "missing.fmu")], capsys, "missing.fmu")
    csv = tmp_path / "in.csv"
    for text, needle in (('"time","theta1"\n0,1\n', "not an input"), ('"t","u"\n0,1\n', "'time'"),
                         ('"time","u"\n1,1\n0,2\n', "non-decreasing"), ('"time","u"\n0,abc\n', "fmpy's format")):
        csv.write_text(text)
        _bad([fmu, "--input-file", str(csv)], capsys, str(csv), "[--input-file]", needle)
    _bad([fmu, "--input-file", str(tmp_path / "none.csv")], capsys, "[--input-file]", "no such file")
    _bad([fmu, "--output-file", str(tmp_path)], capsys, "--output-file")          # a folder is not replaced
