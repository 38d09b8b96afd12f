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
