"""Scenario gates as pytest tests: ``pytest scenarios/`` runs each scenario file once and
reports each of its gates as a test item.

Registered through the ``pytest11`` entry point, so installing cladp-verify makes it
available; it acts only on ``.toml`` files that are cladp-verify scenarios (files with a
``[plant]`` and a ``[system]`` table), which pytest collects only where it is pointed at
them (a project's ``testpaths`` keeps them out of its own suite). Per file: the scenario is
loaded at collection (a file that fails to load is a collection error with the loader's one
line), run once when its first item runs (:func:`cladp_verify.pipeline.run`, in this
process, shared by the file's items), and then one item ``run`` (fails when the run did not
complete) and one item per gate (its failure message gives the value and the limit; a gate
that could not be judged is skipped with the reason). ``-k``, ``-x``, ``-m cladp_verify``,
``--junitxml`` and pytest-xdist with ``--dist loadfile`` work as for any test.

Options: ``--cladp-set KEY=VALUE`` (repeatable) overrides every collected scenario as
``cladp-verify gate --set`` does; ``--cladp-out DIR`` saves each run's results folder and
report in ``DIR/<scenario name>``.
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from .errors import InputError

if TYPE_CHECKING:
    from .results import GateResult, Results
    from .scenario import Scenario

MARKER = "cladp_verify"
_TABLE = re.compile(r"^\s*\[(plant|system)\]", re.M)


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("cladp-verify", "cladp-verify scenarios as tests")
    group.addoption("--cladp-set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of every collected scenario (as `cladp-verify gate --set`; repeatable)")
    group.addoption("--cladp-out", metavar="DIR", default=None,
                    help="save each scenario's results folder and report.html in DIR/<scenario name>")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{MARKER}: a gate (or the run) of a cladp-verify scenario file")


def is_scenario(path: Path) -> bool:
    """Whether ``path`` is a cladp-verify scenario: a ``.toml`` file with ``[plant]`` and ``[system]``
    tables (a file that is not valid TOML counts when it has such a table header, so that its loader
    error is reported rather than the file ignored)."""
    if path.suffix != ".toml":
        return False
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return len(set(_TABLE.findall(text))) == 2
    return isinstance(data.get("plant"), dict) and isinstance(data.get("system"), dict)


def pytest_collect_file(file_path: Path, parent: pytest.Collector) -> pytest.Collector | None:
    if is_scenario(file_path):
        return ScenarioFile.from_parent(parent, path=file_path)
    return None


class ScenarioFile(pytest.File):
    """One scenario file: loaded at collection, run once for all its items."""

    scn: Scenario
    _results: Results | None = None
    _error: str | None = None

    def collect(self) -> list[pytest.Item]:
        from . import scenario
        self.scn = scenario.load(self.path, list(self.config.getoption("cladp_set")))
        items: list[pytest.Item] = [GateItem.from_parent(self, name="run", index=None)]
        seen: dict[str, int] = {}
        for k, gate in enumerate(self.scn.config.gates):
            if gate.kind == "completed":
                continue                                 # the `run` item says whether the run completed
            name = gate.name or gate.kind
            seen[name] = seen.get(name, 0) + 1
            items.append(GateItem.from_parent(self, name=name if seen[name] == 1 else f"{name}[{seen[name]}]",
                                              index=k))
        for item in items:
            item.add_marker(MARKER)
        return items

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> Any:
        if isinstance(excinfo.value, InputError):
            return excinfo.value.one_line()              # a scenario that does not load: its one line
        return super().repr_failure(excinfo)

    def results(self) -> Results:
        """The run of this file, made on the first call (an input error found by the run is kept
        and raised again for every item)."""
        if self._error is not None:
            raise InputError(self._error)
        if self._results is None:
            from . import pipeline
            try:
                self._results = pipeline.run(self.scn)
            except InputError as e:
                self._error = e.one_line()
                raise
            out = self.config.getoption("cladp_out")
            if out is not None:
                pipeline.save(self._results, Path(out) / pipeline.folder_name(self.scn.name),
                              self.scn.config.output.format)
        return self._results


class GateFailed(AssertionError):
    """A gate of a scenario that was judged and failed; its message is the failure line."""


def _num(v: float | str | None) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def failure_line(g: GateResult) -> str:
    """``critic_weights: value 0.0314, limit <= 0.02 (max_abs error of ...)``."""
    return f"{g.name}: value {_num(g.value)}, limit {g.relation} {_num(g.limit)}" + (f" ({g.detail})" if g.detail else "")


class GateItem(pytest.Item):
    """The run (``index`` None) or one gate (``index`` into the scenario's ``[[gates]]``) of a scenario file."""

    def __init__(self, *, index: int | None, **kw: Any) -> None:
        super().__init__(**kw)
        self.index = index

    def runtest(self) -> None:
        assert isinstance(self.parent, ScenarioFile)
        res = self.parent.results()
        if self.index is None:
            if res.status != "completed":
                assert res.failure is not None
                raise GateFailed(f"the run did not complete ({res.failure.reason}): {res.failure.message}")
            return
        gate = self._gate(res)
        if not gate.evaluated:
            pytest.skip(f"{gate.name}: not evaluated ({gate.detail})")
        if not gate.passed:
            raise GateFailed(failure_line(gate))

    def _gate(self, res: Results) -> GateResult:
        """This item's gate in ``res.gates``: the scenario's gates in order, after the ``completed`` gate
        that a failed run gets first (:func:`cladp_verify.gates.evaluate_all`)."""
        assert isinstance(self.parent, ScenarioFile) and self.index is not None
        configured = self.parent.scn.config.gates
        gates = res.gates[len(res.gates) - len(configured):]
        assert gates[self.index].kind == configured[self.index].kind
        return gates[self.index]

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> Any:
        if isinstance(excinfo.value, GateFailed):
            return str(excinfo.value)
        if isinstance(excinfo.value, InputError):
            return excinfo.value.one_line()
        return super().repr_failure(excinfo)

    def reportinfo(self) -> tuple[Path, int | None, str]:
        return self.path, None, f"{self.path.name}::{self.name}"
