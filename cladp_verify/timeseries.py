"""The recorded time series as named columns, with units: one naming convention for the
CSV and Parquet files, the structured array, pandas and the plots.

A column is ``time``, a scalar series by its key (``gamma_norm``), or one element of a
vector series as ``key.name`` with the scenario's names: ``x.x1``, ``u.u``,
``theta.k_over_m``, ``Wc.x1^2``. States and inputs carry the FMU's units.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

UNITS = {"time": "s"}

SERIES = ("t", "x", "u", "x_hat", "theta", "Wc", "Wa", "gamma_norm", "gamma_min", "bellman_error",
          "bellman_error_points_rms", "excitation", "history_lambda_min")


@dataclass
class Names:
    """What the recorded columns are: the system's names for states, inputs, parameters
    and basis terms, the FMU variables they map to and the FMU's units (None where it
    declares none)."""

    states: list[str] = field(default_factory=list)
    inputs: list[str] = field(default_factory=list)
    parameters: list[str] = field(default_factory=list)
    basis: list[str] = field(default_factory=list)
    state_variables: list[str] = field(default_factory=list)
    input_variables: list[str] = field(default_factory=list)
    state_units: list = field(default_factory=list)
    input_units: list = field(default_factory=list)

    def elements(self, key: str, size: int) -> list[str]:
        """The element names of series ``key`` (``x``, ``u``, ``theta``, ``Wc``, ...)."""
        names = {"x": self.states, "x_hat": self.states, "u": self.inputs, "theta": self.parameters,
                 "Wc": self.basis, "Wa": self.basis}.get(key) or []
        return list(names) if len(names) == size else [str(k + 1) for k in range(size)]

    def display(self, key: str, size: int) -> list[str]:
        """Element names for legends: ``x1 (angle)`` where the FMU variable has another name."""
        fmu = {"x": self.state_variables, "x_hat": self.state_variables, "u": self.input_variables}.get(key) or []
        own = self.elements(key, size)
        if len(fmu) != size:
            return own
        return [a if a == b else f"{a} ({b})" for a, b in zip(own, fmu)]

    def units(self, key: str, size: int) -> list:
        u = {"x": self.state_units, "x_hat": self.state_units, "u": self.input_units}.get(key) or []
        return list(u) if len(u) == size else [None] * size


def columns(series: dict[str, np.ndarray], names: Names) -> list[tuple[str, np.ndarray, str | None]]:
    """``(column name, values, unit)`` in the order of :data:`results.SERIES`."""
    out: list[tuple[str, np.ndarray, str | None]] = []
    if "t" in series:
        out.append(("time", np.asarray(series["t"], float), "s"))
    for key in SERIES:
        if key == "t" or key not in series:
            continue
        a = np.asarray(series[key], float)
        if a.ndim == 1:
            out.append((key, a, None))
            continue
        a = a.reshape(len(a), -1)
        for j, (el, unit) in enumerate(zip(names.elements(key, a.shape[1]), names.units(key, a.shape[1]))):
            out.append((f"{key}.{el}", a[:, j], unit))
    return out


def structured(series: dict[str, np.ndarray], names: Names) -> np.ndarray:
    """A NumPy structured array with one named field per column (as fmpy returns results)."""
    cols = columns(series, names)
    arr = np.empty(len(cols[0][1]) if cols else 0, dtype=[(c, float) for c, _, _ in cols])
    for c, v, _ in cols:
        arr[c] = v
    return arr


def to_pandas(series: dict[str, np.ndarray], names: Names):
    """A pandas DataFrame of the columns; ``df.attrs["units"]`` maps columns to units."""
    try:
        import pandas as pd
    except ImportError:
        raise ImportError("Results.to_pandas needs pandas: pip install 'cladp-verify[frames]'") from None
    cols = columns(series, names)
    df = pd.DataFrame({c: v for c, v, _ in cols})
    df.attrs["units"] = {c: u for c, _, u in cols if u}
    return df


def write_csv(path: Path, series: dict[str, np.ndarray], names: Names) -> None:
    """CSV with a ``time`` column first and the named columns (fmpy's ``read_csv`` and
    plotting read it)."""
    import csv
    cols = columns(series, names)
    data = np.column_stack([v for _, v, _ in cols]) if cols else np.zeros((0, 0))
    with path.open("w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerow([c for c, _, _ in cols])    # quotes a name with , or "
        np.savetxt(f, data, delimiter=",", fmt="%.17g")


def read_csv(path: Path, names: Names) -> dict[str, np.ndarray]:
    """The series of a CSV written by :func:`write_csv` (or the older ``key[i]`` layout)."""
    import csv
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    header, data = rows[0], np.asarray(rows[1:], dtype=float).reshape(len(rows) - 1, len(rows[0]))
    groups: dict[str, list[int]] = {}
    for j, name in enumerate(header):
        key = "t" if name == "time" else name.split(".", 1)[0].split("[", 1)[0]
        groups.setdefault(key, []).append(j)
    vector = {h.split(".", 1)[0].split("[", 1)[0] for h in header if "." in h or "[" in h}
    return {k: (data[:, js] if k in vector else data[:, js[0]]) for k, js in groups.items()}


def write_parquet(path: Path, series: dict[str, np.ndarray], names: Names) -> None:
    """Parquet (pyarrow), the units in the schema's field metadata."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ImportError("Parquet output needs pyarrow: pip install 'cladp-verify[parquet]'") from None
    cols = columns(series, names)
    fields = [pa.field(c, pa.float64(), metadata={"unit": u} if u else None) for c, _, u in cols]
    pq.write_table(pa.table([pa.array(v) for _, v, _ in cols], schema=pa.schema(fields)), path)


def read_parquet(path: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq
    table = pq.read_table(path)
    header = table.column_names
    groups: dict[str, list[str]] = {}
    for name in header:
        groups.setdefault("t" if name == "time" else name.split(".", 1)[0], []).append(name)
    return {k: (np.column_stack([table[c].to_numpy() for c in cs]) if any("." in c for c in cs)
                else table[cs[0]].to_numpy()) for k, cs in groups.items()}


def label(name: str, unit: str | None) -> str:
    """``pos [m]``, or the name alone."""
    return f"{name} [{unit}]" if unit else name
