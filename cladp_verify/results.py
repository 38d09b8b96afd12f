"""Results of a run: a named, structured object that is saved, verified and reported.

``results.json`` holds the summary (scenario, status, final values, reference, gates);
the time series go to ``timeseries.npz`` (or ``.csv``), one array per recorded quantity.
"""
from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SERIES = ("t", "x", "u", "x_hat", "theta", "Wc", "Wa", "gamma_norm", "gamma_min", "bellman_error",
          "bellman_error_points_rms", "excitation", "history_lambda_min")


@dataclass
class Results:
    scenario: dict
    status: str                       # "completed" | "failed"
    series: dict[str, np.ndarray]
    final: dict
    settings: dict
    fmu: dict
    failure: dict | None = None
    wall_time: float = 0.0
    warnings: list[str] = field(default_factory=list)
    reference: dict | None = None
    gates: list[dict] = field(default_factory=list)
    verification: dict | None = None
    optimal_control: dict | None = None

    @property
    def passed(self) -> bool:
        return self.status == "completed" and all(g["passed"] for g in self.gates)

    def as_dict(self) -> dict:
        return json_safe({
            "scenario": self.scenario, "status": self.status, "passed": self.passed,
            "failure": self.failure, "final": self.final, "reference": self.reference,
            "gates": self.gates, "verification": self.verification, "optimal_control": self.optimal_control, "settings": self.settings, "fmu": self.fmu,
            "wall_time": self.wall_time, "warnings": self.warnings,
            "series": sorted(self.series),
        })

    def save(self, out: str | Path, fmt: str = "npz") -> Path:
        """Write ``results.json`` and the time series into folder ``out``."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        if fmt == "csv":
            with atomic_path(out / "timeseries.csv") as tmp:
                _write_csv(tmp, self.series)
        else:
            with atomic_path(out / "timeseries.npz") as tmp, tmp.open("wb") as f:
                np.savez_compressed(f, **self.series)
        return write_text(out / "results.json", json.dumps(self.as_dict(), indent=2))


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``, so a
    killed process never leaves a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)          # mkstemp makes 0600; results are ordinary files
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text(path: str | Path, text: str) -> Path:
    """Atomically write UTF-8 text."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def json_safe(obj):
    """JSON-safe: arrays to lists, non-finite floats to strings."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _write_csv(path: Path, series: dict[str, np.ndarray]) -> None:
    cols, names = [], []
    for key in SERIES:
        if key not in series:
            continue
        a = np.asarray(series[key])
        a2 = a.reshape(len(a), -1)
        cols.append(a2)
        names += [key] if a.ndim == 1 else [f"{key}[{i + 1}]" for i in range(a2.shape[1])]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        w.writerows(np.hstack(cols).tolist() if cols else [])


def load(out: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """Read back ``results.json`` and the time series of a results folder."""
    out = Path(out)
    summary = json.loads((out / "results.json").read_text())
    npz = out / "timeseries.npz"
    series = dict(np.load(npz)) if npz.exists() else {}
    return summary, series
