"""The ``cladp-verify`` command line.

Data flows one way: scenario -> reference -> simulation -> results -> gates -> saved
files. User errors print one line naming the file and key and exit with code 2
(``--debug`` shows the traceback); a failed gate exits ``gate`` with 1.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from . import __version__
from .errors import CladpError, InputError

EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.print_usage(sys.stderr)
        print(f"cladp-verify: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_INPUT)


EXAMPLES = {
    None: """examples:
  cladp-verify run scenarios/paper_two_state.toml --out reports/flagship
  cladp-verify gate scenarios/*.toml --junit reports/gates.xml
  cladp-verify verify scenarios/paper_two_state.toml
  cladp-verify init plant.fmu -o plant.toml
exit codes: 0 success, 1 a run or gate failed, 2 bad input, 130 interrupted""",
    "run": """examples:
  cladp-verify run scenarios/paper_two_state.toml
  cladp-verify run scenarios/paper_two_state.toml --set gains.eta_c2=2.0 --set duration=20 --format csv
  cladp-verify run scenarios/paper_two_state.toml --strict      # exit 1 when a gate fails""",
    "check": """examples:
  cladp-verify run scenarios/paper_two_state.toml --out reports/flagship
  cladp-verify check reports/flagship          # re-proves verification/region_of_attraction.json
exit codes: 0 the certificate holds, 1 it is refused, 2 not a certificate""",
    "gate": """examples:
  cladp-verify gate scenarios/*.toml --junit reports/gates.xml --out-root reports""",
    "sweep": """examples:
  cladp-verify sweep scenarios/paper_two_state.toml --runs 200 --vary 'x0=uniform(-2,2)' --min-success 0.7""",
    "verify": """examples:
  cladp-verify verify scenarios/paper_two_state.toml""",
    "tune": """examples:
  cladp-verify tune scenarios/first_order_conditions.toml""",
    "init": """examples:
  cladp-verify init plant.fmu -o plant.toml && cladp-verify run plant.toml""",
    "simulate": """examples:
  cladp-verify simulate fmus/two_state.fmu --stop-time 5 --step-size 1e-3 --start x1=0.5 --output-file out.csv
  cladp-verify simulate fmus/mass_spring_damper.fmu --fmi-type ME --solver euler --input-file u.csv
(the input CSV is fmpy's: a "time" column, then one column per FMU input)""",
    "fmu": """examples:
  cladp-verify fmu inspect fmus/dc_motor.fmu                   # variables, units, kinds, platforms
  cladp-verify fmu build fmus/dc_motor.fmu -o dc_motor.binary.fmu""",
    "fmu inspect": """examples:
  cladp-verify fmu inspect fmus/dc_motor.fmu
  cladp-verify fmu inspect fmus/dc_motor.fmu --json
  cladp-verify fmu inspect plant3.fmu --structural n=2       # FMI 3.0: array sizes for that structural parameter""",
    "fmu build": """examples:
  cladp-verify fmu build fmus/dc_motor.fmu                     # writes fmus/dc_motor.binary.fmu
  cladp-verify fmu build fmus/dc_motor.fmu -o dc_motor.binary.fmu""",
    "report": """examples:
  cladp-verify report reports/paper_two_state --index reports/index.html""",
    "export": """examples:
  cladp-verify export reports/paper_two_state -o policy.fmu && cladp-verify fmu inspect policy.fmu
  cladp-verify export reports/paper_two_state -o policy.fmu --ssp closed_loop.ssp
  cladp-verify export reports/paper_two_state -o policy3.fmu --fmi 3
  cladp-verify export scenarios/paper_two_state.toml --learning -o controller.fmu --ssp learning_loop.ssp""",
}


def _common() -> _Parser:
    """The flags every command takes, before or after its name."""
    c = _Parser(add_help=False)
    c.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    c.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="no progress bars and no warnings on stderr")
    c.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                   help="progress bars even when stderr is not a terminal")
    return c


def _parser() -> argparse.ArgumentParser:
    fmt = argparse.RawDescriptionHelpFormatter
    p = _Parser(prog="cladp-verify", description="Verify concurrent-learning approximate optimal "
                "regulation controllers on FMU plants.", epilog=EXAMPLES[None], formatter_class=fmt,
                parents=[_common()])
    p.add_argument("--version", action="version", version=f"cladp-verify {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _commands(sub)

    run = sub.add_parser("run", help="run one scenario, print a summary, write results")
    run.add_argument("scenario", help="the scenario file (TOML)")
    run.add_argument("--out", help="results folder (default: reports/<scenario name>)")
    run.add_argument("--strict", action="store_true", help="exit 1 when a gate fails (default: only a failed run)")
    run.add_argument("--time-limit", type=float, metavar="S",
                     help="stop the run after S seconds of wall time (the supervising process kills it)")
    run.add_argument("--standalone", action="store_true", help="plotly.js and the figures plain, not packed (1.5 MB more; for a browser without DecompressionStream)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a scenario key, e.g. gains.eta_c2=2.0 (repeatable)")
    run.add_argument("--format", choices=("npz", "csv", "parquet"), help="time-series format (default: scenario's)")
    run.add_argument("--isolate", action="store_true",
                     help="the default: the run (and with it the FMU) is supervised in a child process, so a native "
                          "crash, exit or hang of the FMU is recorded as a failed run instead of ending cladp-verify")
    run.add_argument("--no-isolate", action="store_true",
                     help="run in this process (no supervision: a crash of the FMU ends cladp-verify, and "
                          "--time-limit is then refused)")

    gate = sub.add_parser("gate", help="run scenarios and exit 0 when every gate passes, 1 otherwise")
    gate.add_argument("scenarios", nargs="+", help="scenario files")
    gate.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="applied to every scenario")
    gate.add_argument("--standalone", action="store_true", help="plotly.js and the figures plain, not packed (1.5 MB more; for a browser without DecompressionStream)")
    gate.add_argument("--time-limit", type=float, metavar="S", help="per scenario, seconds of wall time")
    gate.add_argument("--no-isolate", action="store_true",
                      help="run the scenarios in this process (by default each runs supervised in a child "
                           "process, so an FMU that crashes, exits or hangs fails only its scenario)")
    gate.add_argument("--out-root", default="reports", help="folder for each scenario's results")
    gate.add_argument("--junit", help="write a JUnit XML file, one test case per gate")

    ver = sub.add_parser("verify", help="run a scenario with the verification engine and print its findings")
    ver.add_argument("scenario", help="the scenario file (TOML)")
    ver.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    ver.add_argument("--out", help="results folder (default: reports/<scenario name>)")
    ver.add_argument("--no-isolate", action="store_true", help="run in this process (no supervision, as run's)")

    tune = sub.add_parser("tune", help="smallest gains meeting the paper's sufficient conditions, as a --set line")
    tune.add_argument("scenario", help="the scenario file (TOML)")
    tune.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    tune.add_argument("--out", help="results folder of the run the constants come from (re-runs go to OUT/tune/round-K)")
    tune.add_argument("--rounds", type=int, default=3, help="re-runs with proposed gains before giving up, at least 1 (default 3)")
    tune.add_argument("--margin", type=float, default=1.1,
                      help="each gain is this factor above its bound, since the constants move with the gains (default 1.1)")

    sw = sub.add_parser("sweep", help="run many variations of a scenario on Dask and report the distribution")
    sw.add_argument("scenario", help="the scenario file (TOML)")
    sw.add_argument("--min-success", type=float, metavar="RATE",
                    help="exit 1 when the fraction of runs passing every gate is below RATE (0..1)")
    sw.add_argument("--runs", type=int, help="number of runs (default: the scenario's [sweep] runs)")
    sw.add_argument("--vary", action="append", default=[], metavar="KEY=SPEC",
                    help="uniform(a,b), normal(mu,sigma), loguniform(a,b), grid(a,b,n) or [v1,v2,...]; "
                         "KEY is x0, plant.theta_scale or any scenario key (repeatable)")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="applied to every run")
    sw.add_argument("--seed", type=int, help="seed of the draws (default: the scenario's [sweep] seed)")
    sw.add_argument("--out", help="sweep folder (default: reports/sweep_<scenario name>)")
    sw.add_argument("--scheduler", help="address of an existing dask.distributed scheduler")
    sw.add_argument("--workers", type=int, help="local workers (default: one per core)")
    sw.add_argument("--time-limit", type=float, help="seconds after which a run is stopped and recorded as failed")
    sw.add_argument("--resume", action="store_true", help="continue an interrupted sweep in --out")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")

    rep = sub.add_parser("report", help="rebuild HTML reports (and an index) from saved results")
    rep.add_argument("results", nargs="+", help="results folders written by run or gate")
    rep.add_argument("--index", help="also write an index page here")
    rep.add_argument("--standalone", action="store_true", help="plotly.js and the figures plain, not packed (1.5 MB more; for a browser without DecompressionStream)")

    chk = sub.add_parser("check", help="re-check a results folder's region-of-attraction certificate with an "
                         "independent checker (arb balls, exact rationals; no code shared with the prover)")
    chk.add_argument("results", help="a results folder (or its verification/region_of_attraction.json)")

    exp = sub.add_parser("export", help="a run's learned policy (FMI 2.0 or 3.0, ME and CS) or a scenario's learning "
                         "controller (--learning, FMI 2.0 CS) as an FMU with a binary")
    exp.add_argument("source", help="a results folder written by run or gate (the policy), or with --learning a "
                     "scenario file (or a results folder: its scenario)")
    exp.add_argument("-o", "--output", required=True, help="the .fmu file to write")
    exp.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                     help="FMI version of the FMU (default 2); the SSP file's controller is always FMI 2.0")
    exp.add_argument("--learning", action="store_true",
                     help="export the learning controller (observer, identifier, critic, actor), not a frozen policy")
    exp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="with --learning from a scenario file: override a scenario key")
    exp.add_argument("--ssp", help="also write the closed loop (the plant FMU, or every component FMU of a plant made of several, with the exported FMU, wired) as this .ssp file")

    ini = sub.add_parser("init", help="write a starting scenario for an FMU (states, inputs, basis, points, LQR)")
    ini.add_argument("fmu", help="the FMU (.fmu archive or unzipped folder)")
    ini.add_argument("-o", "--output", help="scenario file to write (default: <model name>.toml here)")
    ini.add_argument("--kind", choices=("ME", "CS"), help="plant.kind (default: ME where the FMU has it)")
    ini.add_argument("--structural", action="append", default=[], metavar="NAME=VALUE",
                     help="FMI 3.0 structural parameter for plant.structural (repeatable)")
    ini.add_argument("--control", action="append", default=[], metavar="INPUT",
                     help="an FMU input that is the control (repeatable; default: the inputs that start at 0, the "
                     "others held at their start values)")
    ini.add_argument("--force", action="store_true", help="overwrite an existing scenario file")

    fmu = sub.add_parser("fmu", help="inspect or build FMUs")
    fsub = _commands(fmu.add_subparsers(dest="fmu_command", required=True, parser_class=_Parser), "fmu ")
    ins = fsub.add_parser("inspect", help="print an FMU's facts")
    ins.add_argument("path", help="the FMU (.fmu archive or unzipped folder)")
    ins.add_argument("--json", action="store_true", help="print JSON")
    ins.add_argument("--structural", action="append", default=[], metavar="NAME=VALUE",
                     help="evaluate array sizes with this structural parameter value (FMI 3.0; repeatable)")
    bld = fsub.add_parser("build", help="compile a source FMU into a .fmu with a binary")
    bld.add_argument("path", help="the source FMU")
    bld.add_argument("-o", "--output", help="the FMU to write (default: <name>.binary.fmu beside it)")
    _add_simulate(sub)
    return p


def _commands(sub: Any, prefix: str = "") -> Any:
    """``sub`` (subparsers) whose every command gets the common flags and its examples
    (``EXAMPLES[prefix + name]``), the nested ``fmu inspect`` as the top-level ones."""
    add = sub.add_parser

    def add_parser(name: str, **kw: Any) -> _Parser:
        fmt = argparse.RawDescriptionHelpFormatter
        return add(name, parents=[_common()], epilog=EXAMPLES.get(prefix + name), formatter_class=fmt, **kw)
    sub.add_parser = add_parser
    return sub


def _add_simulate(sub) -> None:
    """``simulate``: the FMU alone, with the options of ``fmpy simulate`` where they overlap."""
    from .openloop import INTEGRATORS
    sim = sub.add_parser("simulate", help="simulate an FMU alone (open loop), as `fmpy simulate` does")
    sim.add_argument("fmu", help="the FMU (.fmu archive or unzipped folder)")
    sim.add_argument("--fmi-type", choices=("ME", "CS", "ModelExchange", "CoSimulation"),
                     help="the FMU's kind to run (default: CS where the FMU has it, as fmpy)")
    sim.add_argument("--stop-time", type=float, metavar="T", help="end time (default: the FMU's default experiment, or 1)")
    sim.add_argument("--step-size", type=float, metavar="H",
                     help="master step: the CS communication step, the ME integrator's step (default: the output "
                          "interval, else the default experiment's step)")
    sim.add_argument("--output-interval", type=float, metavar="DT",
                     help="time between output rows, a multiple of the step (default: the step)")
    sim.add_argument("--solver", choices=INTEGRATORS, default="rk4",
                     help="ME integrator (default rk4; euler is fmpy's Euler when the step is the output interval)")
    sim.add_argument("--start", action="append", default=[], metavar="NAME=VALUE",
                     help="start value of a variable, set before initialization (repeatable)")
    sim.add_argument("--input-file", metavar="CSV", help="inputs over time in fmpy's CSV format (linear between rows)")
    sim.add_argument("--output-variables", nargs="+", metavar="NAME",
                     help="variables to record (default: the FMU's outputs, else its states)")
    sim.add_argument("--output-file", metavar="CSV", help="write the result as fmpy writes it (time, then the variables)")


OPTIONS = {"quiet": False, "verbose": False}       # the common flags of the command being run


ESTIMATE_AFTER = 2.0       # seconds of stepping measured before the simulation's length is estimated
ESTIMATE_ABOVE = 60.0      # off a terminal, the estimate is said only for a simulation longer than this


def simulation_estimate(first: tuple[int, float], now: tuple[int, float], n: int) -> float | None:
    """Seconds the whole simulation of ``n`` steps takes, from the rate measured between two
    progress calls ``(step, perf_counter())``: the first call's time is the clock's start,
    so the imports, the reference and the loop's set-up before it do not count as steps
    (issue 28: they made a 4.7 s simulation "about 143 s"). None before a step was timed."""
    (k0, t0), (k, t) = first, now
    if k <= k0 or t <= t0:
        return None
    return (t - t0) / (k - k0) * n               # the steps before k0 taken to cost what later ones do


def progress_bar(label: str):
    """A ``progress(k, n)`` callback drawing a tqdm bar on stderr when it is a terminal
    (or with ``--verbose``), silent otherwise or with ``--quiet``; and a closer."""
    show = not OPTIONS["quiet"] and (OPTIONS["verbose"] or sys.stderr.isatty())
    if not show:
        if OPTIONS["quiet"]:
            return None, lambda: None
        first: list[tuple[int, float]] = []
        said: list[bool] = []

        def estimate(k, n):             # no bar off a terminal: one line when the simulation will take long
            now = time.perf_counter()
            if not first:
                first.append((k, now))
                return
            total = simulation_estimate(first[0], (k, now), n)
            if not said and now - first[0][1] > ESTIMATE_AFTER and total is not None:
                if total > ESTIMATE_ABOVE:
                    print(f"{label}: the simulation will take about {total:.{0 if total >= 10 else 1}f} s "
                          f"({n} steps)", file=sys.stderr)
                said.append(True)
        return estimate, lambda: None
    bar = _Bar(label)
    return bar, bar.close


class _Bar:
    """The run's progress bar on stderr: the simulation's steps, then the phase the command
    is in (``label: verification``), so the bar never stands still at a step count while
    the verification or the report takes its seconds. ``bar(k, n)`` is the simulation's
    ``progress``; ``bar.phase`` is a :data:`cladp_verify.pipeline.Phase`."""

    def __init__(self, label: str):
        from tqdm import tqdm

        from .text import printable, raw_stream
        self.label = printable(label)
        self.tqdm = tqdm(total=None, desc=self.label, unit="step", file=raw_stream(sys.stderr), leave=False,
                         mininterval=0.5)

    def __call__(self, k: int, n: int) -> None:
        if self.tqdm.total is None:
            self.tqdm.total = n
        self.tqdm.update(k - self.tqdm.n)

    def phase(self, name: str, seconds: float | None) -> None:
        if seconds is None:                  # a phase starts: the bar says which
            if name != "simulation":         # no step count or rate for a phase that takes no steps
                self.tqdm.bar_format = "{desc} [{elapsed}]"
            else:
                self.tqdm.bar_format = None
            self.tqdm.set_description_str(f"{self.label}: {name}", refresh=True)
        elif name == "simulation" and self.tqdm.total is not None:
            self.tqdm.update(self.tqdm.total - self.tqdm.n)     # the last steps after the last progress call
            self.tqdm.refresh()

    def close(self) -> None:
        self.tqdm.close()


def phase_printer(label: str):
    """With ``--verbose`` (and not ``--quiet``): a ``phase(name, seconds)`` that prints
    ``label: name 0.123 s`` on stderr as each phase of a run ends; else None."""
    if OPTIONS["quiet"] or not OPTIONS["verbose"]:
        return None

    from tqdm import tqdm

    from .text import printable, raw_stream

    def phase(name: str, seconds: float | None) -> None:         # above the progress bar (on its stream)
        if seconds is not None:
            tqdm.write(f"{printable(label)}: {name} {seconds:.3g} s", file=raw_stream(sys.stderr))
    return phase


def run_scenario(path: str, overrides: list[str], out: str | None, fmt: str | None = None,
                 verification: bool | None = None, standalone: bool = False, shared=None, warn: bool = True,
                 scn=None):
    """Load (unless ``scn`` is the scenario loaded already), run, verify, gate and save one
    scenario (:func:`pipeline.run_file`), printing the scenario's warnings (with ``warn``);
    returns ``(Results, results folder)``."""
    from . import pipeline
    progress, close = progress_bar(Path(path).stem)
    phases = [p for p in (getattr(progress, "phase", None), phase_printer(Path(path).stem)) if p is not None]

    def phase(name: str, seconds: float | None) -> None:
        for p in phases:
            p(name, seconds)
    try:
        res, out_dir = pipeline.run_file(path, overrides, out, fmt, verification=verification, progress=progress,
                                         standalone=standalone, shared=shared, phase=phase if phases else None,
                                         scn=scn)
    finally:
        close()
    if warn:
        _warn(res)
    return res, out_dir


def _warn(res) -> None:
    """The run's warnings on stderr, unless ``--quiet``."""
    if not OPTIONS["quiet"]:
        for w in res.warnings:
            print(f"warning: {w}", file=sys.stderr)


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):                          # non-finite values are stored as strings ("nan")
        return "[" + ", ".join(_fmt(float(x)) if isinstance(x, (int, float)) and not isinstance(x, bool) else _fmt(x)
                               for x in v) + "]"
    return str(v)


def print_summary(s: dict, out_dir, command_wall: float | None = None, strict: bool | None = None) -> None:
    """The summary table of one run, from its ``results.json`` content; ``command_wall``
    is the whole command's wall time (loading, reference, verification and writing too).
    It ends with the overall verdict (:func:`gatekinds.overall`); ``strict`` False (``run``
    without ``--strict``) says there that a failed gate of a completed run exits 0."""
    from .gatekinds import overall, verdict
    f = s["final"]
    st = s["settings"]
    wall = (f"{command_wall:.1f} s wall, of which simulation {s['wall_time']:.1f} s" if command_wall is not None
            else f"simulation {s['wall_time']:.1f} s wall")
    kernel = f", {st['kernel']} kernel" if st.get("kernel") else ""
    if st.get("learning") is False:
        kernel += ", frozen policy (nothing learns)"
    if st.get("identifier") == "integral":
        kernel += ", integral identifier"
    print(f"scenario  {s['scenario']['name']}  ({s['status']}, {wall}, "
          f"{st.get('kind', '?')}, {st.get('laws', '?')} laws{kernel})")
    if s.get("failure"):
        print(f"FAILED    {s['failure']['message']}")
    ref = s.get("reference") or {}
    rows = [("t final", f.get("time")), ("critic Wc", f.get("critic_weights")), ("actor Wa", f.get("actor_weights")),
            ("reference W", ref.get("critic_weights")), ("theta", f.get("parameters"))]
    if ref.get("parameters") is not None:
        rows.append(("theta true", ref["parameters"]))
    rows.append(("x final", f.get("state")))
    for name, value in rows:
        print(f"  {name:<12}{_fmt(value)}")
    if s["gates"]:
        print(f"  {'gate':<22}{'value':>12}{'limit':>15}  result")
        for g in s["gates"]:
            limit = f"{g.get('relation', '')} {_fmt(g['limit'])}".strip()
            print(f"  {g['name']:<22}{_fmt(g['value']):>12}{limit:>15}  {verdict(g)}")
    print(f"  results   {Path(out_dir) / 'results.json'}")
    print(f"  report    {Path(out_dir) / 'report.html'}")
    line = overall(s["status"], s["gates"])
    if strict is False and s["status"] == "completed" and line.startswith("FAIL"):
        line += "; exit code 0 without --strict"
    print(f"verdict: {line}")


def _child(path, overrides, out, fmt, shared=None, options=None, standalone=False, verification=None, scn=None):
    """The work of a supervised run (:func:`run_isolated`), in the child: run and save;
    the Results go back to the parent (None when they do not pickle: it reads the folder).
    ``scn`` is the parent's loaded scenario when the child is forked (not loaded twice)."""
    import pickle
    OPTIONS.update(options or {})
    res, _ = run_scenario(path, overrides, out, fmt, shared=shared, standalone=standalone, warn=False,
                          verification=verification, scn=scn)          # the parent warns
    try:
        pickle.dumps(res)
    except Exception:  # noqa: BLE001 - any pickling failure: the parent loads results.json instead
        return None
    return res


def run_isolated(path: str, overrides: list[str], out: str | Path | None, fmt: str | None,
                 time_limit: float | None = None, shared=None, standalone: bool = False, scn=None,
                 verification: bool | None = None):
    """:func:`run_scenario` in a supervised child process (:func:`supervisor.call`). A
    child that dies (a native crash in the FMU), ends the process early (an FMU that
    calls ``exit``) or exceeds ``time_limit`` seconds (it is killed) is a failed run with
    reason ``crash`` or ``timeout``, whose truthful ``results.json`` the parent writes.
    Input errors, interrupts and failed writes (a full disk) raise here as they would in
    this process. ``scn`` is the scenario when the caller has loaded it already. Returns
    ``(Results, results folder)``."""
    from . import pipeline, results, supervisor
    from .scenario import load
    scn = scn if scn is not None else load(path, overrides)     # input errors surface here, in the parent
    out = Path(out) if out else pipeline.default_out(scn)
    started = time.time()
    try:
        outcome = supervisor.call(_child, (path, overrides, str(out), fmt, shared, dict(OPTIONS), standalone,
                                           verification, scn if supervisor.forks() else None), time_limit)
    except KeyboardInterrupt:
        if not _saved_since(out, started):         # the child was killed before it saved: say so in the folder
            how = "SIGTERM" if SIGNALS["terminated"] else "Ctrl-C"
            _save_failed(scn, overrides, out, fmt, "interrupted", f"interrupted ({how}) before the run had saved its "
                         "results (it was stopped, or killed when it did not stop within the grace)", standalone, shared)
        raise
    if outcome is None or isinstance(outcome, results.Results):
        res = outcome if outcome is not None else results.load(out)
        _warn(res)
        return res, out
    if isinstance(outcome, supervisor.Raised):
        if isinstance(outcome.error, (CladpError, KeyboardInterrupt, OSError)):
            raise outcome.error
        print(outcome.trace, file=sys.stderr)       # a fault of the toolkit, not of the FMU: said as such
        reason, why = "error", ("internal error in cladp-verify (please report it): "
                                f"{type(outcome.error).__name__}: {outcome.error}")
    elif outcome.reason == "timeout":
        reason, why = "timeout", f"the run exceeded the time limit of {time_limit:g} s and was stopped"
    else:
        reason, why = "crash", (f"the plant process ended ({outcome.how}) before the run finished; the FMU crashed "
                                "or exited")
    res, out = _save_failed(scn, overrides, out, fmt, reason, why, standalone, shared)
    _warn(res)
    return res, out


def _saved_since(out: Path, started: float) -> bool:
    """Whether a run saved ``out/results.json`` after ``started`` (a wall-clock time)."""
    try:
        return (out / "results.json").stat().st_mtime >= started - 1
    except OSError:
        return False


def _save_failed(scn, overrides, out: Path, fmt, reason: str, why: str, standalone: bool, shared):
    """The truthful results folder of a supervised run that could not save its own: a
    failed run with ``reason``; returns ``(Results, out)``."""
    from . import pipeline, results
    from .simulation import requested_settings
    res = results.Results(scenario=results.ScenarioInfo(**scn.describe()), status="failed", series={},
                          final=results.Final(), settings=requested_settings(scn, isolated=True,
                                                                             overrides=list(overrides)),
                          fmu={"path": str(scn.fmu_path)}, failure=results.Failure(reason, why),
                          warnings=list(scn.warnings))
    return res, pipeline.save(res, out, fmt or scn.config.output.format, standalone=standalone, shared=shared)


def _cmd_run(args) -> int:
    started = time.perf_counter()
    if args.time_limit is not None and not args.time_limit > 0:
        raise InputError("--time-limit must be a positive number of seconds", key="--time-limit")
    from .scenario import load
    scn = load(args.scenario, args.set)
    limit = args.time_limit if args.time_limit is not None else scn.config.time_limit
    if args.no_isolate and args.isolate:
        raise InputError("--isolate and --no-isolate contradict each other", key="--no-isolate")
    if args.no_isolate and args.time_limit is not None:
        raise InputError("--time-limit needs the supervised run (a hang inside the FMU is only stopped from "
                         "outside); drop --no-isolate", key="--time-limit")
    if args.no_isolate:
        res, out = run_scenario(args.scenario, args.set, args.out, args.format, standalone=args.standalone)
    else:
        res, out = run_isolated(args.scenario, args.set, args.out, args.format, limit, standalone=args.standalone,
                                scn=scn)
    print_summary(res.as_dict(), out, time.perf_counter() - started, strict=args.strict)
    if res.failure is not None and res.failure.reason == "interrupted":
        return _interrupted()
    ok = res.passed if args.strict else res.status == "completed"
    return EXIT_OK if ok else EXIT_FAILED


def _loadable(paths: list[str], sets: list[str]) -> tuple[list[tuple[str, str]], list[tuple[str, InputError]]]:
    """Each scenario of a gate loaded (validated) before anything runs: ``(path, folder
    name)`` of those that load, and ``(path, error)`` of those that do not (bad input, an
    FMU that cannot be read), so that one broken scenario does not stop the others."""
    from .pipeline import folder_name
    from .scenario import load
    good, bad = [], []
    for p in paths:
        try:
            good.append((p, folder_name(load(p, sets).name)))
        except InputError as e:
            bad.append((p, e))
    return good, bad


def _cmd_gate(args) -> int:
    good, bad = _loadable(args.scenarios, args.set)
    def line(file: str, e: InputError) -> str:
        return e.one_line() if e.file == file else f"{file}: {e.one_line()}"
    if not good:                  # nothing can run: bad input, one line per scenario
        if len(bad) == 1:
            raise bad[0][1]
        for file, e in bad:
            print(f"cladp-verify: error: {line(file, e)}", file=sys.stderr)
        return EXIT_INPUT
    for file, e in bad:
        print(f"gate: not run: {line(file, e)}", file=sys.stderr)
    names = [name for _, name in good]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"two scenarios would write to the same folder {twice[0]!r} (their names); give them "
                         "distinct names", key="gate")
    if args.no_isolate and args.time_limit is not None:
        raise InputError("--time-limit needs the supervised runs (a hang inside the FMU is only stopped from "
                         "outside); drop --no-isolate", key="--time-limit")
    _claim_gate_outputs(Path(args.out_root), names, args.junit)
    suites: list = []
    started = time.time()
    try:
        return _gate_all(args, good, bad, suites)
    except KeyboardInterrupt:
        if args.debug:
            raise
        root = Path(args.out_root)
        kept = [root / n for n in names[:len(suites) + 1] if _saved_since(root / n, started)]
        _write_overview(kept, root)
        how = "stopped (SIGTERM)" if SIGNALS["terminated"] else "interrupted (Ctrl-C)"
        print(f"cladp-verify: gate {how}; the {len(kept)} scenario folder(s) written so far are kept in {root}",
              file=sys.stderr)
        return _interrupted()


def _gate_all(args, good: list[tuple[str, str]], bad: list, suites: list) -> int:
    """Run every scenario of ``gate`` that loaded (``good``: path and folder name; appending
    to ``suites``), write JUnit (with ``bad``, those that did not) and the index."""
    from .scenario import load
    ok = not bad
    for path, name in good:
        started = time.perf_counter()
        if args.no_isolate:
            res, out = run_scenario(path, args.set, str(Path(args.out_root) / name), standalone=args.standalone,
                                    shared=Path(args.out_root))
        else:
            scn = load(path, args.set)
            limit = args.time_limit if args.time_limit is not None else scn.config.time_limit
            res, out = run_isolated(path, args.set, str(Path(args.out_root) / name), None, limit,
                                    shared=Path(args.out_root), standalone=args.standalone, scn=scn)
        wall = time.perf_counter() - started
        print_summary(res.as_dict(), out, wall)
        suites.append((name, res, wall))
        ok &= res.passed
        if res.failure is not None and res.failure.reason == "interrupted":
            _write_overview([Path(args.out_root) / n for n, *_ in suites], Path(args.out_root))
            print(f"gate: interrupted; the {len(suites)} scenario(s) run so far are kept in {args.out_root}",
                  file=sys.stderr)
            return _interrupted()
    if args.junit:
        write_junit(args.junit, suites, bad)
    _write_overview([Path(args.out_root) / name for name, *_ in suites], Path(args.out_root))
    print(f"gate: {sum(r.passed for _, r, _ in suites)}/{len(suites) + len(bad)} scenarios passed"
          + (f" ({len(bad)} could not be run: bad input)" if bad else "")
          + f"; index {Path(args.out_root) / 'index.html'}")
    return EXIT_OK if ok else EXIT_FAILED


def _claim_gate_outputs(root: Path, names: list[str], junit: str | None) -> None:
    """Refuse, before anything runs, a gate whose outputs would replace the user's files:
    each scenario's folder under ``root`` must be new, empty or a results folder, the files
    ``root`` gets beside them (index, summary, history, plotly.js) new or the toolkit's, and
    ``--junit`` an ordinary file."""
    from .files import check_writable, claim_file, output_file
    from .overview import HISTORY, PLOTLY_FILE
    for name in names:
        check_writable(root / name)
    for name in ("index.html", "summary.md", HISTORY, PLOTLY_FILE):
        claim_file(root / name, "--out-root")
    if junit:
        output_file(junit, "--junit")
    import os
    if os.environ.get("GITHUB_STEP_SUMMARY"):       # appended to at the end: a FIFO there would hang the gate
        output_file(os.environ["GITHUB_STEP_SUMMARY"], "GITHUB_STEP_SUMMARY")


def _write_overview(run_dirs: list[Path], root: Path) -> None:
    """index.html and summary.md under ``root``; the summary is appended to
    $GITHUB_STEP_SUMMARY when that is set."""
    import os

    from .overview import append_history, markdown_summary, write_index
    append_history(root, run_dirs)
    write_index(run_dirs, root / "index.html")
    md = markdown_summary(run_dirs)
    from .files import write_text
    write_text(root / "summary.md", md)
    target = os.environ.get("GITHUB_STEP_SUMMARY")
    if target:
        with open(target, "a", encoding="utf-8") as f:
            f.write("## cladp-verify\n\n" + md)


def _print_verification(v) -> None:
    """The verification's description (:func:`findings.describe`), as the HTML report has it."""
    from .findings import describe
    if v is not None and v.skipped:
        print(f"verification skipped: {v.skipped}")
        return
    sections = describe(v)
    if sections:
        print(f"  {v.samples_note}")
    for sec in sections:
        print(f"  {sec.title}" + (f" ({sec.note})" if sec.note else ""))
        for r in sec.rows:
            print(f"    {r.label}: {r.value}" + (f" (needs {r.limit})" if r.limit else "")
                  + (f" [{r.kind}]" if r.kind else "") + (f"; {r.note}" if r.note else ""))


def _cmd_verify(args) -> int:
    if args.no_isolate:
        res, out = run_scenario(args.scenario, args.set, args.out, verification=True)
    else:                                      # supervised, as run: a crash of the FMU is a failed run
        res, out = run_isolated(args.scenario, args.set, args.out, None, verification=True)
    d = res.as_dict()
    print_summary(d, out)
    _print_verification(res.verification)
    return EXIT_OK if res.status == "completed" else EXIT_FAILED


def _print_round(k: int, rnd) -> None:
    _print_proposal(rnd.proposal, k)
    g = rnd.gain_conditions
    if rnd.status != "completed":
        print(f"  re-run ({rnd.out}): FAILED, {rnd.failure.message or rnd.failure.reason}")
        return
    print(f"  re-run ({rnd.out}): completed; eq:conditions1 on the re-run's constants "
          f"{'feasible' if g and g.feasible else 'NOT satisfied'}"
          + "".join(f"; {k} margin {_fmt(m.margin)}" for k, m in (g.margins if g else {}).items()))
    if g is not None and g.radius is not None:
        print(f"  ultimate bound: ||Z|| <= {_fmt(g.radius)} (observed ||Z||: max "
              f"{_fmt(rnd.observed_Z.max if rnd.observed_Z else None)})")


def _cmd_tune(args) -> int:
    """Propose gains for `eq:conditions1` and re-run with them until a re-run passes."""
    from . import scenario, tuning
    from .files import write_text
    from .results import json_safe
    if args.rounds < 1:
        raise InputError("--rounds must be at least 1: tune only reports gains a re-run has checked", key="--rounds")
    if not args.margin >= 1.0:
        raise InputError("--margin must be at least 1 (each gain is this factor above its bound)", key="--margin")
    cfg = scenario.load(args.scenario, args.set).config
    refused = tuning.refusal(cfg)
    if refused is not None:
        key, value, want = refused
        raise InputError(f"tune synthesizes gains for the paper's concurrent-learning laws with the full actor law "
                         f"eq:actorupdate, and this scenario has {key} = {value!r}; add --set '{key}=\"{want}\"' "
                         "to tune those laws", file=args.scenario, key=key)
    def supervised(path, sets, folder):            # each run in a supervised child, as run's
        return run_isolated(path, sets, str(folder) if folder is not None else None, None, verification=True)
    res, out = supervised(args.scenario, args.set, args.out)
    v = res.verification
    if v is None:                                  # the run crashed or timed out: nothing to tune from
        print(f"tune: the run failed ({res.failure.reason}): {res.failure.message}")
        return EXIT_FAILED
    if v.skipped:
        print(f"tune: {v.skipped}")
        return EXIT_FAILED
    gc = v.gain_conditions
    print(f"current gains: eq:conditions1 {'feasible' if gc.feasible else 'NOT satisfied'} on the run in {out}")
    for name, m in gc.margins.items():
        print(f"  {name:<8} value {_fmt(m.value):>10}  needs > {_fmt(m.bound):>10}")
    last, rounds = tuning.round_trip(args.scenario, args.set, res, Path(out) / "tune", args.rounds, args.margin,
                                     on_round=_print_round, runner=supervised)
    write_text(Path(out) / "tune" / "tune.json", json.dumps(json_safe(tuning.summary(gc, last, rounds)), indent=2))
    if rounds and rounds[-1].passed:
        print(f"tune: a re-run with these gains passes eq:conditions1 (round {len(rounds)}):")
        print(" ".join(f"--set '{o}'" for o in rounds[-1].proposal.overrides()))
        return EXIT_OK
    if not last.feasible:
        print(f"tune: no gains satisfy the sufficient conditions for this run's constants: {last.reason}")
        return EXIT_FAILED
    if rounds[-1].status == "completed":
        _print_proposal(last, len(rounds) + 1)
        print(f"tune: after {len(rounds)} re-run(s) the check still fails on the re-run's constants; "
              "run tune again from the last round, or raise --margin")
        return EXIT_FAILED
    print("tune: the gains that satisfy eq:conditions1 for this run's constants do not give a working run.")
    for line in tuning.why_rerun_failed(cfg, rounds[-1].proposal):
        print(f"  {line}")
    return EXIT_FAILED


def _print_proposal(p, k: int) -> None:
    s = p.synthesis
    print(f"round {k}: gains that satisfy eq:conditions1 with margin x{_fmt(s['margin'])} "
          f"(zeta_1 = {_fmt(s['zeta_1'])}, zeta_2 = {_fmt(s['zeta_2'])}):")
    print("  " + " ".join(f"--set '{o}'" for o in p.overrides()))
    if s["eta_a2_bound"] <= 0:
        print(f"  eta_a2: its bound {_fmt(s['eta_a2_bound'])} is not positive, so the scenario's value is kept")
    if "system.Q" in p.gains:
        print("  Q is scaled up so that q > vartheta_1: that changes the cost, so the optimal value changes too "
              "(an lqr reference is recomputed for the re-run; an analytic reference.value is not)")
    b = p.bias
    if b is not None and b.get("stabilizing") is not None:
        print(f"  actor fraction from the leakage: alpha = {_fmt(b['alpha'])}; at the self-consistent equilibrium of the "
              f"linearization the closed loop is {'stable' if b['stabilizing'] else 'UNSTABLE'}, slowest eigenvalue "
              f"{_fmt(b['slowest_eigenvalue'])}")


def _cmd_sweep(args) -> int:
    from . import sweep
    if args.min_success is not None and not 0 <= args.min_success <= 1:
        raise InputError("--min-success is a fraction between 0 and 1", key="--min-success")
    for key, value, ok in (("--workers", args.workers, lambda v: v >= 1), ("--runs", args.runs, lambda v: v >= 1),
                           ("--time-limit", args.time_limit, lambda v: v > 0)):
        if value is not None and not ok(value):
            raise InputError(f"{key} must be positive, got {value:g}", key=key)
    show = not (args.no_progress or args.quiet) and (args.verbose or sys.stderr.isatty())
    try:
        scn, out, summary = sweep.run(args.scenario, args.set, args.vary, args.runs, args.seed, args.out, args.resume,
                                      workers=args.workers, scheduler=args.scheduler, time_limit=args.time_limit,
                                      progress=show)
    except sweep.Interrupted as e:
        print(f"cladp-verify: sweep {'stopped (SIGTERM)' if SIGNALS['terminated'] else 'interrupted (Ctrl-C)'}; "
              f"finished rows are kept in {e.rows}; continue with --resume", file=sys.stderr)
        return _interrupted()
    print(f"sweep {scn.name}: {summary['runs']} runs, {summary['failed']} failed "
          f"({', '.join(f'{k} {v}' for k, v in summary['failure_reasons'].items()) or 'none'}), "
          f"{summary['wall_time']:.1f} s wall")
    print(f"  {'gate':<24}{'passed':>8}{'rate':>8}   95 % interval")
    for name, r in summary["success"].items():
        print(f"  {name:<24}{r['passed']:>5}/{r['runs']:<3}{r['rate']:>7.1%}   [{r['ci95'][0]:.1%}, {r['ci95'][1]:.1%}]")
    print(f"  rows      {out / 'runs.csv'}")
    print(f"  report    {out / 'sweep.html'}")
    rate = summary["success"]["all gates"]["rate"]
    if args.min_success is not None and not rate >= args.min_success:
        print(f"sweep: {rate:.1%} of the runs passed every gate, below --min-success {args.min_success:.1%}")
        return EXIT_FAILED
    return EXIT_OK


def _cmd_export(args) -> int:
    from . import export
    from .files import output_file
    out, source = Path(args.output), Path(args.source)
    if out.suffix != ".fmu":
        raise InputError("the output must be a .fmu file", file=str(out), key="--output")
    if args.ssp and not args.ssp.endswith(".ssp"):
        raise InputError("the SSP file must end in .ssp", file=args.ssp, key="--ssp")
    output_file(out, "--output")                     # a folder or a FIFO there: refused before anything is built
    if args.ssp:
        output_file(args.ssp, "--ssp")
    if not args.learning:
        if source.is_file():
            raise InputError("the policy comes from a run: give its results folder, or add --learning to export the "
                             "scenario's learning controller", file=str(source))
        if args.set:
            raise InputError("--set applies to --learning from a scenario file; a run's policy keeps its scenario",
                             file=str(source), key="--set")
        loaded = export.run(source)                  # the run and its scenario, loaded and checked once
        res, _, Wa = loaded
        if args.ssp:
            export.plant_outputs(loaded[1])          # a state no output carries: refused before anything is written
        fmu = export.write_policy(*loaded, out, fmi=args.fmi)
        print(fmu)
        if args.ssp:
            print(export.policy_ssp(loaded, args.ssp, policy=fmu if args.fmi == 2 else None))
        sets = [*res.settings.overrides, "controller.learning=false", f"initial.Wa=[{', '.join(repr(float(w)) for w in Wa)}]"]
        print("the same frozen policy in a toolkit run: cladp-verify run " + res.scenario.path + " "
              + " ".join(f"--set '{o}'" for o in sets), file=sys.stderr)
        return EXIT_OK
    if source.is_dir():
        if args.set:
            raise InputError("--set applies to a scenario file; a run's scenario keeps its overrides", file=str(source),
                             key="--set")
        scn = export.scenario_of(source)[1]
    else:
        from .scenario import load
        scn = load(source, args.set)
    if args.ssp:
        export.plant_outputs(scn)
    fmu = export.learning_fmu(scn, out, fmi=args.fmi)
    print(fmu)
    if args.ssp:
        print(export.learning_ssp(scn, args.ssp, controller=fmu if args.fmi == 2 else None))
        if scn.config.history.start < scn.config.dt:
            how = f"--set history.start={scn.config.dt!r}" + (f" (exporting from {scn.path})" if source.is_dir() else "")
            print(f"note: a Jacobi master such as fmpy's simulate_ssp gives the controller x = 0 before its first "
                  f"exchange; {how} keeps that measurement out of the history stack", file=sys.stderr)
    return EXIT_OK


def _cmd_report(args) -> int:
    from .files import claim, output_file
    from .overview import write_index, write_report
    dirs = [Path(d) for d in args.results]
    for d in dirs:
        if not (d / "results.json").is_file():
            raise InputError("no results.json in this folder", file=str(d))
        claim(d, key="results")                      # its report.html (and plotly.js) replace only the toolkit's
    if args.index:
        output_file(args.index, "--index")
    for d in dirs:
        print(write_report(d, standalone=args.standalone))
    if args.index:
        print(write_index(dirs, Path(args.index)))
    return EXIT_OK


def write_junit(path: str, suites, bad=()) -> None:
    """JUnit XML (junit-xml): one test suite per scenario with its real wall time; a
    ``run`` case that is an ``<error>`` when the run failed before the gates could be
    judged, and one case per gate: a ``<failure>`` when it failed, ``<skipped>`` when it
    could not be evaluated. A scenario that could not be loaded (``bad``: path and error)
    is a suite named for its file whose ``load`` case is an ``<error>`` with the reason."""
    from junit_xml import TestCase, TestSuite, to_xml_report_string

    from .files import write_text
    from .text import printable
    out = []
    for file, err in bad:
        case = TestCase("load", classname=Path(file).stem, elapsed_sec=0.0)
        case.add_error_info(message=f"{file}: the scenario could not be loaded (bad input)", output=err.one_line())
        out.append(TestSuite(Path(file).stem, [case], package="cladp-verify", timestamp=None))
    for name, res, wall in suites:
        name = printable(name)                         # XML holds no ESC; C1 and CR are escaped alike
        run = TestCase("run", classname=name, elapsed_sec=wall, status=res.status)
        if res.status != "completed":
            run.add_error_info(message=f"the run failed ({res.failure.reason})",
                               output=printable(res.failure.message, keep_newlines=True))
        cases = [run]
        for g in res.gates:
            if g.kind == "completed":
                continue
            case = TestCase(printable(g.name), classname=name, elapsed_sec=0.0)
            if not g.evaluated:
                case.add_skipped_info(message=printable(g.detail))
            elif not g.passed:
                case.add_failure_info(message=f"value {_fmt(g.value)}, limit {g.relation} {_fmt(g.limit)}",
                                      output=printable(g.detail, keep_newlines=True))
            cases.append(case)
        out.append(TestSuite(name, cases, package="cladp-verify", timestamp=None))
    write_text(path, to_xml_report_string(out, prettyprint=True, encoding="utf-8"))


def _cmd_check(args) -> int:
    """``cladp-verify check``: :mod:`cladp_verify.check` on the certificate file."""
    from . import check
    path = Path(args.results)
    from .results import CERTIFICATE_FILE
    file = path / CERTIFICATE_FILE if path.is_dir() else path
    if not file.exists():                           # a FIFO or a folder there: refused by check_file, unread
        raise InputError(f"{file}: no region-of-attraction certificate here (run with verification enabled and a "
                         "certified level)", key="results")
    start = time.perf_counter()
    try:
        verdict = check.check_file(path)
    except check.CertificateError as e:
        raise InputError(f"{file}: {e}", key="results") from None
    took = time.perf_counter() - start
    word = "accepted" if verdict.accepted else "REFUSED"
    print(f"certificate {word}: {verdict.reason} ({verdict.leaves} leaves, {verdict.boxes_checked} boxes checked, "
          f"{took:.2f} s; arb ball arithmetic at 53 bits, exact rational distances)")
    return 0 if verdict.accepted else EXIT_FAILED


def _cmd_fmu(args) -> int:
    from .fmu import build, info
    if args.fmu_command == "build":
        out = build.build_fmu(args.path, args.output)
        print(out)
        return EXIT_OK
    if Path(args.path).suffix == ".ssp":                # a system of FMUs: its components and connections
        from .fmu import system
        sys_facts = system.load_facts(Path(args.path), driven=False)
        if args.json:
            print(json.dumps({**sys_facts.info.as_dict(), "components": {n: str(p) for n, p in
                                                                         sys_facts.spec.components.items()},
                              "connections": [str(c) for c in sys_facts.order]}, indent=2))
        else:
            from .text import printable
            print("\n".join(printable(line) for line in system.describe(sys_facts)))
        return EXIT_OK
    folder, _ = build.prepare(args.path)
    facts = info.read_info(folder, args.path, dict(_structural(item) for item in args.structural))
    d = facts.as_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return EXIT_OK
    from .text import printable
    print("\n".join(printable(line) for line in facts.describe()))     # a name with a newline stays on its line
    return EXIT_OK


def _cmd_simulate(args) -> int:
    from .openloop import Request, simulate, start_values, write_csv
    kind = {"ModelExchange": "ME", "CoSimulation": "CS"}.get(args.fmi_type, args.fmi_type)
    absolute = lambda p: Path(p).absolute() if p is not None else None
    out = absolute(args.output_file)
    if out is not None:
        from .files import output_file
        output_file(out, "--output-file")            # refused before the run: a folder, a FIFO, a device
    req = Request(fmu=Path(args.fmu), kind=kind, stop_time=args.stop_time, step_size=args.step_size,
                  output_interval=args.output_interval, start=start_values(args.start), inputs=absolute(args.input_file),
                  outputs=args.output_variables, integrator=args.solver)
    result = simulate(req)
    if out is not None:
        write_csv(result, out)
    names = list(result.dtype.names or ())[1:]
    print(f"{len(result)} rows, t = {result['time'][0]:g} .. {result['time'][-1]:g} s" + (f"; wrote {out}" if out else ""))
    for n in names:
        print(f"  {n:<24} final {_fmt(float(result[n][-1]))}")
    return EXIT_OK


def _cmd_init(args) -> int:
    from . import scaffold
    from .files import write_text
    from .fmu.info import read_info
    structural = dict(_structural(item) for item in args.structural)
    from .fmu.build import prepare
    if Path(args.fmu).suffix == ".ssp":                 # a system of FMUs, named by its SSP
        name = scaffold.identifier(Path(args.fmu).stem, set()).lower()
    else:
        folder, _ = prepare(args.fmu)
        name = scaffold.identifier(read_info(folder, args.fmu).model_name, set()).lower()
    out = Path(args.output or f"{name}.toml").absolute()
    from .files import output_file
    output_file(out, "--output")                     # a folder or a FIFO is refused, even with --force
    if out.exists() and not args.force:
        raise InputError("the scenario file exists; use --force to overwrite it", file=str(out), key="--output")
    text = scaffold.scenario_text(args.fmu, out, args.kind, structural, args.control)
    write_text(out, text)
    from .placeholders import MARKER, find
    left = find(text)
    if left:
        print(f"wrote {out}; still to fill in (marked {MARKER}): {', '.join(p.describe() for p in left)}; run refuses "
              "the scenario until each is written and its marker deleted")
    else:
        print(f"wrote {out}; run it with: cladp-verify run {out}")
    return EXIT_OK


def _structural(item: str) -> tuple[str, int]:
    name, _, value = item.partition("=")
    if not value.strip().isdigit():
        raise InputError(f"--structural expects NAME=INTEGER, got {item!r}", key="--structural")
    return name.strip(), int(value)


PATH_ARGS = ("scenario", "scenarios", "results", "source", "fmu", "path", "out", "out_root", "junit", "output",
             "index", "ssp")


def _absolute(args) -> None:
    """Every path the user gave (and the cache folder) made absolute once, at start: an FMU
    that calls ``chdir()`` during a run cannot move where results are written or which
    files are read afterwards."""
    import os
    for name in PATH_ARGS:
        value = getattr(args, name, None)
        if isinstance(value, str):
            setattr(args, name, os.path.abspath(value))
        elif isinstance(value, list):
            setattr(args, name, [os.path.abspath(v) for v in value])
    if os.environ.get("CLADP_VERIFY_CACHE"):
        os.environ["CLADP_VERIFY_CACHE"] = os.path.abspath(os.environ["CLADP_VERIFY_CACHE"])


# terminated: SIGTERM arrived (the exit code is then 143, not 130); own_process: main() runs as the command
# (argv from the command line), so it may install signal handlers and replace the standard streams
SIGNALS = {"terminated": False, "own_process": False}


def _terminate(signum, frame):
    """SIGTERM raises :class:`Terminated`, an interrupt: the run stops as on Ctrl-C, what
    finished is kept, and every ``finally`` ends the children it started (no orphan)."""
    from .errors import Terminated
    SIGNALS["terminated"] = True
    raise Terminated


def _interrupted() -> int:
    """The exit code of a command stopped by a signal: 143 after SIGTERM, 130 after Ctrl-C."""
    return EXIT_TERMINATED if SIGNALS["terminated"] else EXIT_INTERRUPTED


def _own_streams() -> None:
    """``sys.stdout`` and ``sys.stderr`` write through private copies of fds 1 and 2: an
    FMU that closes (or reopens) the process's fd 1 or 2 cannot take the toolkit's summary
    and messages with it (a closed fd 1 made the summary's print raise after the run)."""
    import io
    import os
    for name, fd in (("stdout", 1), ("stderr", 2)):
        old = getattr(sys, name)
        if old is None or getattr(old, "fileno", None) is None:
            continue
        try:
            old.flush()
            if old.fileno() != fd:
                continue
            copy = os.dup(fd)
        except (OSError, ValueError, io.UnsupportedOperation):
            continue
        setattr(sys, name, io.TextIOWrapper(io.FileIO(copy, "w"), encoding=old.encoding, errors=old.errors,
                                            line_buffering=old.line_buffering))


def _output_failed(e: OSError) -> str:
    """The one line for a write that failed: a full disk, a closed or broken stream."""
    import errno
    import os
    where = f"{e.filename}: " if e.filename else "writing the output: "
    hint = {errno.ENOSPC: "; the disk is full (what was written before is kept, nothing half-written)",
            errno.EDQUOT: "; the disk quota is exceeded", errno.EROFS: "", errno.EBADF: " (a closed stream?)",
            errno.EPIPE: " (the reader went away)"}.get(e.errno or 0, "")
    if e.filename is None and SIGNALS["own_process"]:   # stdout failed: what is left in its buffer must not
        try:                                              # fail again at exit (in the command's own process only)
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, sys.stdout.fileno())
            os.close(null)
        except (OSError, ValueError, AttributeError):
            pass
    return f"{where}{e.strerror or e}{hint}"


def _single_threaded_blas() -> None:
    """One BLAS thread (:data:`supervisor.ONE_BLAS_THREAD`) unless the user set a count,
    before NumPy loads: on a loaded machine the threads' hand-offs cost several times the
    work (the flagship's L-BFGS-B on chi's boundary: 0.1 s single-threaded against 0.5 to
    0.9 s with two threads, measured while another process used both cores)."""
    import os

    from .supervisor import ONE_BLAS_THREAD
    for key, value in ONE_BLAS_THREAD.items():
        os.environ.setdefault(key, value)


def main(argv: list[str] | None = None) -> int:
    import signal
    if argv is None:
        SIGNALS["own_process"] = True
        _single_threaded_blas()
        _own_streams()
        if hasattr(signal, "SIGPIPE"):
            signal.signal(signal.SIGPIPE, signal.SIG_DFL)    # `cladp-verify ... | head` ends quietly
        signal.signal(signal.SIGTERM, _terminate)
        signal.signal(signal.SIGINT, signal.default_int_handler)   # even when started with SIGINT ignored (`&`)
    args = _parser().parse_args(argv)
    _absolute(args)
    for flag in ("debug", "quiet", "verbose"):
        setattr(args, flag, getattr(args, flag, False))
    OPTIONS.update(quiet=args.quiet, verbose=args.verbose)
    commands = {"run": _cmd_run, "gate": _cmd_gate, "report": _cmd_report, "sweep": _cmd_sweep,
                "verify": _cmd_verify, "tune": _cmd_tune, "fmu": _cmd_fmu, "init": _cmd_init,
                "export": _cmd_export, "check": _cmd_check, "simulate": _cmd_simulate}
    from .text import PrintableStream
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = PrintableStream(sys.stdout), PrintableStream(sys.stderr)   # no control characters
    try:
        return _command(commands[args.command], args)
    finally:
        sys.stdout, sys.stderr = streams


def _command(command, args) -> int:
    """Run one command; an error is one line on stderr and its exit code."""
    try:
        code = command(args)
        sys.stdout.flush()                         # a full disk or a closed stdout is said here, not at exit
        return code
    except KeyboardInterrupt:
        if args.debug:
            raise
        how = "stopped (SIGTERM)" if SIGNALS["terminated"] else "interrupted (Ctrl-C)"
        print(f"cladp-verify: {how}; what finished is kept", file=sys.stderr)
        return _interrupted()
    except InputError as e:
        if args.debug:
            raise
        from .errors import BuildError
        from .text import printable  # one line, whatever names from an FMU it quotes
        print(f"cladp-verify: error: {printable(e.one_line(), keep_newlines=isinstance(e, BuildError))}",
              file=sys.stderr)
        return EXIT_INPUT
    except CladpError as e:
        if args.debug:
            raise
        print(f"cladp-verify: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as e:                           # a full disk, a closed or broken stream: one line, exit 1
        if args.debug:
            raise
        message = _output_failed(e)
        try:
            print(f"cladp-verify: error: {message}", file=sys.stderr)
        except (OSError, ValueError):
            pass
        return EXIT_FAILED


if __name__ == "__main__":
    raise SystemExit(main())
