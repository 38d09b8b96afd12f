"""Shared fixtures: a per-session FMU cache and a maker of variant source FMUs."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from shipped import FMUS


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


@pytest.fixture
def nan_after_fmu(make_fmu):
    """The two-state plant whose derivatives turn NaN at t = 0.3 (``log(0.3 - t)``): an FMU
    whose FMI calls fail mid-run (``nan_after.fmu``)."""
    return make_fmu("two_state", "nan_after", """
int model_derivatives(double t, const double *x, const double *u, const double *p, double *dx) {
    double g = cos(2.0 * x[0]) + 2.0;
    dx[0] = p[0] * x[0] + p[1] * x[1];
    dx[1] = p[2] * x[0] + p[3] * x[1] * (1.0 - g * g) + g * u[0] + log(0.3 - t);
    return 0;
}""")
