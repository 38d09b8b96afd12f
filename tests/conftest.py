"""Shared fixtures: a per-session FMU cache, paths, and the equations of the shipped plants
written independently in Python (the oracles the FMUs are compared with)."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
FMUS = ROOT / "fmus"
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(scope="session", autouse=True)
def fmu_cache(tmp_path_factory):
    """Compile FMUs into a cache private to the test session."""
    cache = tmp_path_factory.mktemp("cladp-cache")
    old = os.environ.get("CLADP_VERIFY_CACHE")
    os.environ["CLADP_VERIFY_CACHE"] = str(cache)
    yield cache
    if old is None:
        os.environ.pop("CLADP_VERIFY_CACHE", None)
    else:
        os.environ["CLADP_VERIFY_CACHE"] = old


def two_state(x, u, th=(-1.0, 1.0, -0.5, -0.5)):
    c = np.cos(2 * x[0]) + 2
    return np.array([th[0] * x[0] + th[1] * x[1],
                     th[2] * x[0] + th[3] * x[1] * (1 - c ** 2) + c * u[0]])


def robot(x, u, p1=3.473, p2=0.196, p3=0.242, fd=(5.3, 1.1), fs=(8.45, 2.35)):
    c2, s2 = np.cos(x[1]), np.sin(x[1])
    M = np.array([[p1 + 2 * p3 * c2, p2 + p3 * c2], [p2 + p3 * c2, p2]])
    Vm = np.array([[-p3 * s2 * x[3], -p3 * s2 * (x[2] + x[3])], [p3 * s2 * x[2], 0.0]])
    qd = x[2:]
    tau = np.asarray(u) - Vm @ qd - np.diag(fd) @ qd - np.diag(fs) @ np.tanh(qd)
    return np.concatenate([qd, np.linalg.solve(M, tau)])


def msd(x, u, m=1.0, c=0.5, k=2.0):
    return np.array([x[1], (-k * x[0] - c * x[1] + u[0]) / m])


def first_order(x, u, a=-1.0, b=1.0):
    return np.array([a * x[0] + b * u[0]])


def dc_motor(x, u, J=0.01, b=0.1, K=0.01, Ra=1.0, La=0.5):
    return np.array([x[1], (-b * x[1] + K * x[2]) / J, (-K * x[1] - Ra * x[2] + u[0]) / La])


# name: (fmu file, python equations, state names, input names, start state)
PLANTS = {
    "two_state": ("two_state.fmu", two_state, ["x1", "x2"], ["u"], [-1.0, -1.0]),
    "two_link_robot": ("two_link_robot.fmu", robot, ["q1", "q2", "dq1", "dq2"], ["u1", "u2"], [1.0, 1.0, 0.0, 0.0]),
    "mass_spring_damper": ("mass_spring_damper.fmu", msd, ["pos", "vel"], ["u"], [1.0, 0.0]),
    "dc_motor": ("dc_motor.fmu", dc_motor, ["angle", "speed", "current"], ["u"], [1.0, 0.0, 0.0]),
    "first_order": ("first_order.fmu", first_order, ["x"], ["u"], [1.0]),
}


@pytest.fixture
def make_fmu(tmp_path):
    """A source FMU made from a shipped model with its equations replaced: ``make_fmu(base,
    name, body)`` copies ``fmus/src/<base>`` and the shared layer, renames the model, puts
    ``body`` (C, after the standard includes) into ``model.c`` and packs ``<name>.fmu``."""
    from cladp_verify.fmu import source

    def make(base: str, name: str, body: str) -> Path:
        src = tmp_path / "src"
        if not (src / "common").exists():
            shutil.copytree(FMUS / "src" / "common", src / "common")
        d = src / name
        shutil.copytree(FMUS / "src" / base, d)
        toml = d / "model.toml"
        toml.write_text(toml.read_text().replace(f'name = "{base}"', f'name = "{name}"'))
        (d / "model.c").write_text('#include <math.h>\n#include <stdlib.h>\n#include "model.h"\n' + body)
        return source.pack(d, tmp_path / f"{name}.fmu")
    return make
