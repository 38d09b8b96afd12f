"""cladp-verify benchmarks: every figure is a ratio, rate or count measured in this one run,
on this machine, printed with its target and whether it is met, and written to
benchmarks/results.json.

    python benchmarks/run.py                 # all of them (about 10 min on 2 cores)
    python benchmarks/run.py --only kernel allocations    # some, merged into results.json
    python benchmarks/run.py --long 100      # a shorter memory run

Timings are the median of repeated runs in this process after a warm-up run, so that one
scheduler hiccup does not decide a row.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).parent))

from cladp_verify import controller, controllers, kernel, scenario, simulation  # noqa: E402
from cladp_verify.fmu import build  # noqa: E402
from cladp_verify.supervisor import ONE_BLAS_THREAD  # noqa: E402

FLAGSHIP = ROOT / "scenarios" / "paper_two_state.toml"
ROBOT = ROOT / "scenarios" / "two_link_robot.toml"
README_SWEEP_SECONDS = 669.0          # the README's 200-run imex sweep on 2 workers, before the kernel
rows = []


def report(name, value, target, met, unit="", note=""):
    rows.append({"benchmark": name, "value": value, "unit": unit, "target": target, "met": bool(met), "note": note})
    print(f"{name:<58} {value:>10.3g} {unit:<5} target {target:<16} {'MET' if met else 'NOT MET'}  {note}", flush=True)


def median_time(fn, repeat: int = 3) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def open_loop_fmpy(scn, kind: str):
    """fmpy's own open loop of the scenario's FMU with its steps: simulate_fmu with the
    Euler solver at dt in Model Exchange, doStep at dt in Co-Simulation, output every dt."""
    from fmpy import simulate_fmu
    folder, _ = build.prepare(scn.fmu_path)
    cfg = scn.config
    x0 = dict(zip(scn.state_vars, cfg.plant.x0 or []))
    kw = dict(fmi_type="ModelExchange", solver="Euler", step_size=cfg.dt) if kind == "ME" else \
        dict(fmi_type="CoSimulation")
    return lambda: simulate_fmu(str(folder), stop_time=cfg.duration, output_interval=cfg.dt,
                                start_values={**dict(cfg.plant.parameters), **x0}, **kw)


FLAGSHIP_LOOP_TARGETS = {"ME": 0.6, "CS": 1.0}     # issue 28 (issue 16's were 2x for both)


def bench_closed_loop():
    """Rows 1-2: the closed loop against fmpy's open loop of the same FMU and steps."""
    for path, label, limit in ((FLAGSHIP, "flagship", 2.0), (ROBOT, "two-link robot", 5.0)):
        for kind in (("ME", "CS") if path == FLAGSHIP else ("ME",)):
            target = FLAGSHIP_LOOP_TARGETS[kind] if path == FLAGSHIP else limit
            scn = scenario.load(path, [f'plant.kind="{kind}"'])
            simulation.simulate(scenario.load(path, [f'plant.kind="{kind}"', "duration=0.2"]))   # warm caches
            res = simulation.simulate(scn)
            closed = median_time(lambda scn=scn: simulation.simulate(scn), 3 if path == FLAGSHIP else 1)
            fmpy_loop = open_loop_fmpy(scn, kind)
            fmpy_loop()
            opened = median_time(fmpy_loop, 3 if path == FLAGSHIP else 1)
            ratio = closed / opened
            report(f"{'1' if path == FLAGSHIP else '2'} {label} closed loop / fmpy open loop ({kind}, "
                   f"{scn.config.duration:g} s, {scn.config.dt * 1e3:g} ms)", ratio, f"<= {target:g}x",
                   ratio <= target and res.status == "completed" and res.settings.kernel == "c", "x",
                   f"closed {closed:.3f} s ({res.settings.kernel} kernel, fast loop {res.settings.fast_loop}), "
                   f"simulate_fmu {opened:.3f} s, {res.settings.steps} steps, "
                   f"{res.final.history_stack.replacements} stack replacements")


def bench_system():
    """Row 1s: the flagship's plant split into two FMUs (tests/fmus/two_state_x1, _x2,
    connected), its closed loop (the compiled kernel's fast loop, ME) against fmpy's open
    loop of the one FMU with the same steps (issue 30)."""
    import tomli_w
    sys.path.insert(0, str(ROOT / "tests"))
    import tomllib

    from foreign import own
    from systems import split_scenario
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        a, b = own("two_state_x1", out), own("two_state_x2", out)
        data = split_scenario(tomllib.loads(FLAGSHIP.read_text()), a, b)
        path = out / "split.toml"
        path.write_text(tomli_w.dumps(data))
        scn = scenario.load(path)
        simulation.simulate(scenario.load(path, ["duration=0.2"]))             # warm caches
        res = simulation.simulate(scn)
        closed = median_time(lambda: simulation.simulate(scn), 3)
        fmpy_loop = open_loop_fmpy(scenario.load(FLAGSHIP), "ME")
        fmpy_loop()
        opened = median_time(fmpy_loop, 3)
    ratio = closed / opened
    report("1s flagship split in two FMUs, closed loop / fmpy open loop of the one FMU (ME, 10 s, 1 ms)", ratio,
           "<= 2x", ratio <= 2 and res.status == "completed" and res.settings.fast_loop, "x",
           f"closed {closed:.3f} s ({res.settings.kernel} kernel, fast loop {res.settings.fast_loop}), "
           f"simulate_fmu {opened:.3f} s, {res.settings.steps} steps")


def bench_naive():
    """Row 2: against the straightforward per-point Python port of the published code."""
    from naive import NaiveController
    for path, label, seconds in ((FLAGSHIP, "flagship", 1.0), (ROBOT, "two-link robot", 1.0)):
        short = scenario.load(path, [f"duration={seconds}", 'controller.kernel="numpy"'])
        t_slow, slow = _timed(simulation.simulate, short, controller_class=NaiveController)
        full = scenario.load(path)
        t_full, fast = _timed(simulation.simulate, full)
        ref = simulation.simulate(scenario.load(path, [f"duration={seconds}", 'controller.kernel="numpy"']))
        short_c = simulation.simulate(scenario.load(path, [f"duration={seconds}"]))
        diff = max(float(np.max(np.abs(getattr(short_c.final, k) - getattr(slow.final, k))))
                   for k in ("critic_weights", "actor_weights", "parameters"))
        diff_ref = max(float(np.max(np.abs(getattr(ref.final, k) - getattr(slow.final, k))))
                       for k in ("critic_weights", "actor_weights", "parameters"))
        naive_full = t_slow * full.config.duration / seconds
        ratio = naive_full / t_full
        report(f"2 speed-up over per-point loops ({label})", ratio, ">= 20x", ratio >= 20 and diff <= 1e-9, "x",
               f"toolkit {t_full:.2f} s for {full.config.duration:g} s ({fast.settings.kernel} kernel); loops "
               f"{t_slow:.2f} s per {seconds:g} s (x{full.config.duration / seconds:g} = {naive_full:.0f} s, "
               f"extrapolated); weights after {seconds:g} s: kernel vs loops {diff:.1e}, numpy vs loops {diff_ref:.1e}")


def _timed(fn, *a, **k):
    t0 = time.perf_counter()
    out = fn(*a, **k)
    return time.perf_counter() - t0, out


def bench_points():
    """Row 3: the kernel's right-hand side with N extrapolation points (the robot, L = 10)."""
    from cladp_verify.extrapolation import box
    base = scenario.load(ROBOT)
    x = np.array([0.3, -0.2, 0.1, 0.05])
    per_step, numpy_rate = {}, None
    for N in (1000, 10000, 100000):
        base.__dict__["_points_and_design"] = (box([-0.5] * 4, [0.5] * 4, N, seed=0), None)   # cached property
        ctrl, z = controllers.build(base)
        assert isinstance(ctrl, kernel.CompiledController)
        zd, u = np.zeros(ctrl.layout.size), np.zeros(ctrl.model.m)
        args = (ctrl.ctx_ptr, 0.0, x.ctypes.data, z.ctypes.data, None, zd.ctypes.data, u.ctypes.data, None)
        ctrl.lib.cv_rates(*args)
        reps = max(20, 2_000_000 // N)
        f, a = ctrl.lib.cv_rates, args
        per_step[N] = median_time(lambda f=f, a=a, reps=reps: [f(*a) for _ in range(reps)], 5) / reps
        print(f"   N = {N:>6}: {per_step[N] * 1e6:9.1f} us per evaluation, {N / per_step[N] / 1e6:6.1f} M points/s")
        if N == 10000:
            ref, _ = controllers.build(scenario.load(ROBOT, ['controller.kernel="numpy"']))
            ref_ctrl = controller.Controller(ref.model, base.Q, base.R, base.gains, ctrl.points, ref.history)
            ref_ctrl.rates(x, z)
            numpy_rate = N / (median_time(lambda c=ref_ctrl, z=z: [c.rates(x, z) for _ in range(20)], 3) / 20)
    rate = 10000 / per_step[10000]
    report("3 point evaluations per second at N = 10 000, L = 10", rate / 1e6, ">= 15 M/s", rate >= 15e6, "M/s",
           f"compiled kernel, {per_step[10000] * 1e3:.3f} ms per right-hand side; the NumPy path "
           f"{numpy_rate / 1e6:.1f} M/s")
    growth = per_step[10000] / per_step[1000]
    growth2 = per_step[100000] / per_step[10000]
    report("3 cost growth N = 1 000 -> 10 000", growth, "<= 10.5x (linear)", growth <= 10.5, "x",
           f"and 10 000 -> 100 000: {growth2:.2f}x (the points' terms, 0.57 kB each, leave the caches)")


COMPILE = """
import sys, time, json
sys.path.insert(0, {root!r})
from cladp_verify import scenario, kernel
models = {{name: scenario.load(path).model for name, path in {paths!r}.items()}}
out = {{}}
for name, model in models.items():
    t0 = time.perf_counter()
    kernel.load(model)
    out[name] = time.perf_counter() - t0
print(json.dumps(out))
"""


def bench_compile():
    """Row 4: the kernel's compile (code generation, gcc, load) into an empty cache, and its
    load from the cache, each in a fresh process (so nothing is kept in memory)."""
    paths = {"flagship": str(FLAGSHIP), "two-link robot": str(ROBOT)}
    code = COMPILE.format(root=str(ROOT), paths=paths)
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "CLADP_VERIFY_CACHE": cache}
        for name in paths:                                    # the FMUs, so that only kernels are cold
            build.prepare(scenario.load(paths[name]).fmu_path)
        cold = json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                         check=True).stdout)
        cached = json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                           check=True).stdout)
    worst_cold, worst_cached = max(cold.values()), max(cached.values())
    report("4 kernel compile, cold (generate, gcc, load)", worst_cold, "<= 1 s", worst_cold <= 1.0, "s",
           ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in cold.items()))
    report("4 kernel load, cached", worst_cached * 1e3, "<= 50 ms", worst_cached <= 0.05, "ms",
           ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in cached.items()))


class ArrayCounter:
    """Counts NumPy's array-buffer allocations (a NEP 49 data-memory handler compiled from
    benchmarks/alloc_counter.c and installed with PyDataMem_SetHandler)."""

    def __init__(self):
        src = (Path(__file__).parent / "alloc_counter.c").read_text()
        self.lib = ctypes.CDLL(str(build.compile_library(lambda: src, "alloc-counter-" + str(hash(src)), "alloc")))
        api = ctypes.pythonapi
        api.PyCapsule_New.restype, api.PyCapsule_New.argtypes = ctypes.py_object, [ctypes.c_void_p, ctypes.c_char_p,
                                                                                   ctypes.c_void_p]
        api.PyCapsule_GetPointer.restype = ctypes.c_void_p
        api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
        from numpy._core import _multiarray_umath as mu
        table = api.PyCapsule_GetPointer(mu._ARRAY_API, None)
        set_handler = ctypes.c_void_p.from_address(table + 304 * ctypes.sizeof(ctypes.c_void_p)).value  # PyDataMem_SetHandler
        self._set = ctypes.PYFUNCTYPE(ctypes.py_object, ctypes.py_object)(set_handler)
        self._handler = api.PyCapsule_New(ctypes.addressof(ctypes.c_char.in_dll(self.lib, "cv_counting_handler")),
                                          b"mem_handler", None)
        self.count = ctypes.c_int64.in_dll(self.lib, "cv_allocations")

    def __call__(self, fn) -> int:
        old = self._set(self._handler)
        try:
            before = self.count.value
            fn()
            return self.count.value - before
        finally:
            self._set(old)


def bench_allocations():
    """Row 5: array allocations per step inside the master loop, from the difference between
    a 1 s and a 3 s run of the loop alone (its set-up allocates the same in both; the
    recorder's rows are preallocated, and the end of the run is outside the loop)."""
    counter = ArrayCounter()
    for kind in ("ME", "CS"):
        per = {}
        for kern in ("c", "numpy"):
            counts = {}
            for d in (1, 3):
                scn = scenario.load(FLAGSHIP, [f'plant.kind="{kind}"', f'controller.kernel="{kern}"',
                                               "output.record_every=1", f"duration={d}"])
                loops = simulation._LOOPS                 # one loop per kind, for both kernels
                inner = loops[kind]

                def counted(*a, inner=inner, d=d, counts=counts):
                    counts[d] = counter(lambda: inner(*a))
                loops[kind] = counted
                try:
                    res = simulation.simulate(scn)
                finally:
                    loops[kind] = inner
                assert res.settings.fast_loop == (kern == "c")
            per[kern] = (counts[3] - counts[1]) / 2000
        report(f"5 array allocations per step, compiled loop ({kind})", per["c"], "== 0", per["c"] == 0, "",
               f"the NumPy loop: {per['numpy']:.0f} per step (flagship, recording every step)")


def bench_memory(long_seconds: float):
    """Row 6: the peak resident set of a long run, read as VmHWM in the child (getrusage's
    ru_maxrss keeps the parent's peak across exec on Linux, so it would count this
    process)."""
    code = f"""
import sys, json
sys.path.insert(0, {str(ROOT)!r})
from cladp_verify import scenario, simulation
res = simulation.simulate(scenario.load({str(FLAGSHIP)!r}, ["duration={long_seconds}"]))
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(json.dumps({{"rss_mb": hwm / 1024,
                   "rows": len(res.series["t"]), "every": res.settings.record_every, "wall": res.wall_time}}))
"""
    out = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    report(f"6 peak RSS, {long_seconds:g} s at 1 kHz, default recording", out["rss_mb"], "< 300 MB",
           out["rss_mb"] < 300, "MB", f"{out['rows']} rows (every {out['every']} steps), simulation {out['wall']:.1f} s")
    a = simulation.simulate(scenario.load(FLAGSHIP, ["duration=5", "output.record_every=1"])).final.critic_weights
    b = simulation.simulate(scenario.load(FLAGSHIP, ["duration=5", "output.record_every=97"])).final.critic_weights
    d = float(np.max(np.abs(a - b)))
    report("6 final weights, record every 1 vs every 97 steps", d, "== 0", d == 0.0, "max diff")


# a process as `cladp-verify` makes its own: one BLAS thread unless the caller set a count
CLI_ENV = {**ONE_BLAS_THREAD, **os.environ}
FLAGSHIP_LEVEL = 4.204014337800344      # the level the flagship certifies with chi the ball of radius 2.9
VERIFY_TARGETS = [("9 verification, flagship (2 states)", FLAGSHIP, 0.5),
                  ("9 verification, DC motor (3 states)", ROOT / "scenarios" / "dc_motor_lqr.toml", 30.0),
                  ("9 verification, two-link robot (4 states)", ROBOT, 120.0)]


def bench_verification():
    """Row 9 (issue 25): the verification engine's own time on a finished run, in a fresh
    process (the modules it uses imported and the run simulated before the clock starts;
    nothing shared from an earlier verification), the median of three such processes, with
    what it reached: every supremum over chi converged (proven) and a certified
    region-of-attraction level above 0 (the flagship's at least the level it certified
    before)."""
    code = """
import sys, json, time
sys.path.insert(0, {root!r})
from cladp_verify import scenario, pipeline, verify
from cladp_verify import bounds, certificate_format, intervals  # noqa: F401  (imported lazily by verify)
from cladp_verify.fmu import linearize  # noqa: F401
import cvxpy, control  # noqa: F401
scn = scenario.load({path!r}, [])
res = pipeline.run(scn, verification=False)
t0 = time.perf_counter()
v = verify.verify(scn, res, res.reference)
wall = time.perf_counter() - t0
kinds = v.constants.kinds if v.constants else {{}}
sups = {{k: kinds[k].bound.get("converged", False) for k in kinds if getattr(kinds[k], "bound", None)}}
cert = v.region_of_attraction.certificate if v.region_of_attraction else None
print(json.dumps({{"wall": wall, "sups": sups, "level": cert.level if cert and cert.certified else 0.0,
                   "kind": cert.kind if cert else "none"}}))
"""
    for name, path, limit in VERIFY_TARGETS:
        runs = []
        for _ in range(3):
            r = subprocess.run([sys.executable, "-c", code.format(root=str(ROOT), path=str(path))],
                               capture_output=True, text=True, env=CLI_ENV)
            if r.returncode:
                break
            runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
        if r.returncode:
            report(name, float("nan"), f"<= {limit:g} s", False, "s", f"failed: {r.stderr.strip().splitlines()[-1]}")
            continue
        walls = sorted(x["wall"] for x in runs)
        out = sorted(runs, key=lambda x: x["wall"])[1]                      # the median run
        unconverged = [k for k, ok in out["sups"].items() if not ok]
        floor = FLAGSHIP_LEVEL * (1 - 1e-9) if path == FLAGSHIP else 0.0
        met = out["wall"] <= limit and not unconverged and out["level"] > floor
        met = met and all(x["level"] == out["level"] for x in runs)
        report(name, out["wall"], f"<= {limit:g} s, sups converged, level > {floor:.4g}", met, "s",
               f"median of {', '.join(f'{w:.3g}' for w in walls)} s; level {out['level']:.4g} ({out['kind']}); "
               + (f"not converged: {', '.join(unconverged)}" if unconverged else "every supremum converged"))


def bench_startup():
    exe = [sys.executable, "-m", "cladp_verify", "--help"]

    def median(cmd):
        return median_time(lambda: subprocess.run(cmd, capture_output=True, check=True, cwd=ROOT), 5)
    t_help, t_np = median(exe), median([sys.executable, "-c", "import numpy"])
    report("7 `cladp-verify --help` / `python -c 'import numpy'`", t_help / t_np, "<= 3x", t_help / t_np <= 3, "x",
           f"{t_help * 1e3:.0f} ms vs {t_np * 1e3:.0f} ms")


SWEEP = ["--vary", "x0=uniform(-2,2)", "--vary", "plant.theta_scale=normal(1,0.1)", "--vary", "gains.eta_c2=[0.5,1,5]",
         "--set", 'plant.integrator="imex"']


def bench_sweep():
    """Row 8: the README's flagship sweep (200 runs, imex, 2 local workers, every run with
    the full verification engine), and 2 workers over 1 on 100 of those runs (issue 28's
    definition: with runs of about 0.6 s, 20 runs measured the cluster's start-up more
    than the workers' scaling)."""
    from cladp_verify.cli import main as cli
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        cli(["sweep", str(FLAGSHIP), "--runs", "200", *SWEEP, "--workers", "2", "--out", d, "--no-progress", "-q"])
        wall = time.perf_counter() - t0
        summary = json.loads((Path(d) / "sweep.json").read_text())
    speedup = README_SWEEP_SECONDS / wall
    report("8 flagship 200-run imex sweep, 2 workers: 669 s / this", speedup, ">= 8x", speedup >= 8, "x",
           f"{wall:.1f} s (cluster start-up included); {summary['runs'] - summary['failed']}/{summary['runs']} "
           f"completed, failures {summary['failure_reasons']}")
    times = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            cli(["sweep", str(FLAGSHIP), "--runs", "100", *SWEEP, "--workers", str(workers), "--out", d,
                 "--no-progress", "-q"])
            times[workers] = time.perf_counter() - t0
    s = times[1] / times[2]
    report("8 sweep speed-up, 2 workers over 1 (100 of those runs)", s, ">= 1.8x", s >= 1.8, "x",
           f"{times[1]:.1f} s on 1 worker, {times[2]:.1f} s on 2 (start-up included)")


def _pyc(present: bool) -> dict:
    """The environment of a whole-process timing with the toolkit's bytecode ``present``
    (compiled with ``compileall``, as ``pip install`` leaves it) or absent (every module of
    cladp_verify compiled from source in each process: an editable install run with
    ``PYTHONDONTWRITEBYTECODE=1``). Either way nothing is written during the timing."""
    import shutil
    package = ROOT / "cladp_verify"
    if present:
        subprocess.run([sys.executable, "-m", "compileall", "-q", str(package)], check=True,
                       env={k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"})
    else:
        for cache in package.rglob("__pycache__"):
            shutil.rmtree(cache, ignore_errors=True)
    return {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": str(ROOT)}


def _wall(cmd, env, cwd=ROOT) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, check=True)
    return time.perf_counter() - t0


def _fmpy_simulate_cmd(scn, csv: Path) -> list[str]:
    """``fmpy simulate`` of the scenario's FMU as a user types it: ME, Euler at dt, output
    every dt, the scenario's parameters and x0 as start values, CSV written; the FMU is
    the one ``cladp-verify`` built from its sources (fmpy runs binaries only)."""
    cfg = scn.config
    folder, _ = build.prepare(scn.fmu_path)
    start = {**dict(cfg.plant.parameters), **dict(zip(scn.state_vars, cfg.plant.x0 or []))}
    fmpy = Path(sys.executable).with_name("fmpy")
    return [str(fmpy), "simulate", str(folder), "--interface-type", "ModelExchange", "--solver", "Euler",
            "--step-size", repr(cfg.dt), "--output-interval", repr(cfg.dt), "--stop-time", repr(cfg.duration),
            "--output-file", str(csv), "--start-values", *[str(x) for kv in start.items() for x in kv]]


def bench_command(pairs: int = 5):
    """Issue 28: the flagship's whole ``cladp-verify run`` (load, reference, simulation,
    verification, report; ``-q``) against ``fmpy simulate`` of the same FMU and steps, each
    a whole process, run pair by pair (alternating), the median of the pairs' ratios; with
    the toolkit's bytecode present (as installed by pip) and absent."""
    scn = scenario.load(FLAGSHIP)
    exe = Path(sys.executable).with_name("cladp-verify")
    for present in (True, False):
        env = _pyc(present)
        ratios, ours, theirs = [], [], []
        with tempfile.TemporaryDirectory() as d:
            run_cmd = [str(exe), "run", str(FLAGSHIP), "--out", str(Path(d) / "run"), "-q"]
            fmpy_cmd = _fmpy_simulate_cmd(scn, Path(d) / "fmpy.csv")
            cvxpy_cmd = [sys.executable, "-c", "import cvxpy"]        # what the run's gain and LMI checks import
            _wall(run_cmd, env), _wall(fmpy_cmd, env)                     # warm the FMU and kernel caches
            floor = []
            for _ in range(pairs):
                ours.append(_wall(run_cmd, env))
                theirs.append(_wall(fmpy_cmd, env))
                ratios.append(ours[-1] / theirs[-1])
                floor.append(_wall(cvxpy_cmd, env) / theirs[-1])
        r = statistics.median(ratios)
        report(f"28 flagship `cladp-verify run` / `fmpy simulate`, whole processes (bytecode "
               f"{'present' if present else 'absent'})", r, "<= 2x", r <= 2, "x",
               f"median of {pairs} pairs; run {statistics.median(ours):.2f} s, fmpy {statistics.median(theirs):.2f} s "
               f"(ME, Euler {scn.config.dt * 1e3:g} ms, {scn.config.duration:g} s, CSV); a process that only imports "
               f"cvxpy: {statistics.median(floor):.2f}x fmpy's whole simulate")
    _pyc(True)


RUN_MODULES = """
import sys, json, tempfile
sys.path.insert(0, {root!r})
from cladp_verify.cli import main
with tempfile.TemporaryDirectory() as d:
    code = main(["run", {path!r}, "--out", d + "/run", "-q", "--no-isolate"])
print(json.dumps([m for m in sys.modules if m != "__main__"]))     # in import order
"""
IMPORT_ALL = """
import importlib, json, sys
for name in json.load(open(sys.argv[1])):
    try:
        importlib.import_module(name)
    except Exception:
        pass
"""


def bench_imports(repeat: int = 5):
    """Issue 28: importing every module a flagship ``run`` has imported by its end (listed
    from ``sys.modules`` of a ``--no-isolate`` run), as a whole process, against ``python -c
    "import numpy"``, medians of alternating runs, the toolkit's bytecode present;
    ``-X importtime`` names the largest top-level imports."""
    env = _pyc(True)
    out = subprocess.run([sys.executable, "-c", RUN_MODULES.format(root=str(ROOT), path=str(FLAGSHIP))], env=env,
                         capture_output=True, text=True, check=True, cwd=ROOT).stdout
    modules = json.loads(out.strip().splitlines()[-1])
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump(modules, f)
    try:
        cmd = [sys.executable, "-c", IMPORT_ALL, f.name]
        numpy_cmd = [sys.executable, "-c", "import numpy"]
        floors = {name: [sys.executable, "-c", f"import {name}"] for name in ("cvxpy", "sympy")}
        _wall(cmd, env), _wall(numpy_cmd, env)
        ours, theirs = [], []
        alone: dict[str, list[float]] = {name: [] for name in floors}
        for _ in range(repeat):
            ours.append(_wall(cmd, env))
            theirs.append(_wall(numpy_cmd, env))
            for name, floor in floors.items():
                alone[name].append(_wall(floor, env))
        trace = subprocess.run([sys.executable, "-X", "importtime", "-c", IMPORT_ALL, f.name], env=env,
                               capture_output=True, text=True, check=True).stderr
    finally:
        os.unlink(f.name)
    top = []
    for line in trace.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and not parts[2].startswith("  ") and parts[1].strip().isdigit():
            top.append((int(parts[1]), parts[2].strip()))
    top.sort(reverse=True)
    t_all, t_np = statistics.median(ours), statistics.median(theirs)
    r = t_all / t_np
    report("28 import of everything a flagship `run` needs / `python -c 'import numpy'`", r, "<= 3x", r <= 3, "x",
           f"{t_all * 1e3:.0f} ms vs {t_np * 1e3:.0f} ms ({len(modules)} modules); largest (-X importtime, "
           f"cumulative): " + ", ".join(f"{name} {us / 1e3:.0f} ms" for us, name in top[:6])
           + "; alone, as whole processes: " + ", ".join(
               f"`import {name}` {statistics.median(ts) * 1e3:.0f} ms ({statistics.median(ts) / t_np:.1f}x)"
               for name, ts in alone.items()))


PHASES = """
import sys, json, time
sys.path.insert(0, {root!r})
from cladp_verify import scenario, pipeline, reference, simulation, gates, verify
import cvxpy, scipy.linalg, tempfile  # noqa: F401  (imports are issue 28's import row, not this one)
scn = scenario.load({path!r}, {sets!r})
out = {{}}
t0 = time.perf_counter(); ref = reference.resolve(scn); out["reference"] = time.perf_counter() - t0
t0 = time.perf_counter(); res = simulation.simulate(scn); out["simulation"] = time.perf_counter() - t0
res.settings.overrides = list(scn.overrides); res.reference = ref
t0 = time.perf_counter(); res.verification = verify.verify(scn, res, ref); out["verification"] = time.perf_counter() - t0
t0 = time.perf_counter()
res.gates = gates.evaluate_all(scn.config.gates, res)
res.maps = pipeline._maps(scn, res)
with tempfile.TemporaryDirectory() as d:
    pipeline.save(res, d + "/run", scn.config.output.format)
out["report"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def bench_phases(repeat: int = 3):
    """Issue 28: the flagship's phases as a ``run`` pays them, each process fresh (its
    imports done before the clock starts): the verification engine (its first call in the
    process) and the report (gates, maps, results.json, report.html) against the
    simulation of the same process; medians over ``repeat`` processes."""
    env = _pyc(True)
    code = PHASES.format(root=str(ROOT), path=str(FLAGSHIP), sets=[])
    runs = [json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                      check=True).stdout.strip().splitlines()[-1]) for _ in range(repeat)]
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    v, rep = (statistics.median(r[k] / r["simulation"] for r in runs) for k in ("verification", "report"))
    note = ", ".join(f"{k} {t:.3f} s" for k, t in med.items())
    report("28 flagship verification / its simulation (same process)", v, "<= 5x", v <= 5, "x", note)
    report("28 flagship report / its simulation (same process)", rep, "<= 2x", rep <= 2, "x",
           "report = gates, maps, results.json and report.html")


SWEEP_RUNS = 1000


def _proc_tree_watch(cmd: list[str], every: float = 0.25) -> dict:
    """Run ``cmd`` as a process and poll it and every process under it (the Dask workers,
    their supervised children) until it ends: its wall time, and per process the last
    VmHWM (peak resident set, a high-water mark, so polling misses only what a process
    grew in its last ``every`` seconds) and own CPU seconds (utime + stime) seen."""
    import psutil
    tick = os.sysconf("SC_CLK_TCK")
    seen: dict[int, dict] = {}

    def look(pid: int) -> None:
        try:
            with open(f"/proc/{pid}/status") as f:
                hwm = next(int(line.split()[1]) for line in f if line.startswith("VmHWM"))
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            cpu = (int(fields[11]) + int(fields[12])) / tick
        except (OSError, StopIteration, IndexError, ValueError):
            return
        entry = seen.setdefault(pid, {"mb": 0.0, "cpu": 0.0})
        entry["mb"], entry["cpu"] = max(entry["mb"], hwm / 1024), max(entry["cpu"], cpu)

    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    top = psutil.Process(proc.pid)
    while proc.poll() is None:
        look(proc.pid)
        try:
            for child in top.children(recursive=True):
                look(child.pid)
        except psutil.Error:
            pass
        time.sleep(every)
    out, err = proc.communicate()
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"{cmd} exited {proc.returncode}: {err[-2000:]}")
    children = [v for k, v in seen.items() if k != proc.pid]
    return {"wall": time.perf_counter() - t0, "parent_mb": seen.get(proc.pid, {"mb": float("nan")})["mb"],
            "children_mb": max((c["mb"] for c in children), default=float("nan")),
            "cpu": sum(v["cpu"] for v in seen.values()), "processes": len(seen), "stdout": out}


def _sweep_cmd(runs: int, workers: int, out: str, args: list[str]) -> list[str]:
    return [sys.executable, "-c", f"import sys; sys.path.insert(0, {str(ROOT)!r}); from cladp_verify.cli import main; "
            f"sys.exit(main({['sweep', str(FLAGSHIP), '--runs', str(runs), *args, '--workers', str(workers), '--out', out, '--no-progress', '-q']!r}))"]


def _load() -> str:
    return "load " + "/".join(f"{x:.1f}" for x in os.getloadavg())


def bench_sweep_per_run(runs: int | None = None):
    """Issue 28: the flagship ``imex`` sweep (row 8's variations) on 2 local workers,
    verification as the scenario sets it: worker time per run (wall x workers / runs,
    the cluster's start included) against one such run's simulation alone (median of 7 in
    this process, after a warm-up; the smaller of the medians before and after the sweep).
    The note gives the CPU seconds per run of the whole
    process tree too (the sweep, its workers and their children), which the machine's
    other tenants do not inflate as they do the wall time, and the load average."""
    runs = runs or SWEEP_RUNS
    scn = scenario.load(FLAGSHIP, ['plant.integrator="imex"'])
    simulation.simulate(scn)
    sims = [median_time(lambda: simulation.simulate(scn), 7)]
    before = _load()
    with tempfile.TemporaryDirectory() as d:
        w = _proc_tree_watch(_sweep_cmd(runs, 2, d + "/s", SWEEP))
        summary = json.loads((Path(d) / "s" / "sweep.json").read_text())
    sims.append(median_time(lambda: simulation.simulate(scn), 7))
    sim = min(sims)        # the simulation's cost on a quiet minute (0.16 to 0.29 s on this machine within minutes)
    per = w["wall"] * 2 / runs
    r = per / sim
    report(f"28 flagship {runs}-run imex sweep, 2 workers: worker time per run / one simulation", r, "<= 3x", r <= 3,
           "x", f"{w['wall']:.1f} s wall, {per:.3f} s per run x worker; CPU {w['cpu'] / runs:.3f} s per run "
                f"({w['cpu'] / runs / sim:.2f}x); simulation alone {sim:.3f} s (medians of 7 before and after: "
                f"{sims[0]:.3f}, {sims[1]:.3f} s); "
                f"{summary['runs'] - summary['failed']}/{summary['runs']} completed; {before} before, {_load()} after")


PLAN_RUNS = 100_000        # the plan alone (seeded draws and overrides of every run, validated at the extremes)
PLAN_SWEEP_RUNS = (1000, 10_000)     # the plan run on 2 workers, rows streamed to runs.csv
PLAN_ONLY = """
import sys, json
sys.path.insert(0, {root!r})
from cladp_verify import sweep
scn, specs, jobs, runs, seed = sweep._jobs({path!r}, ["duration=0.1"], ["x0=uniform(-2,2)"], {runs}, None)
count = sum(1 for _ in jobs)              # every job drawn, as the sweep draws them
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(json.dumps({{"mb": hwm / 1024, "jobs": count}}))
"""


def bench_plan_memory(runs: int | None = None, sweep_runs: list[int] | tuple[int, ...] | None = None):
    """Issue 28: the peak resident set (VmHWM) of a process that plans ``runs`` flagship
    runs of 0.1 s (the plan alone, 10^5 by default: validated at its extremes and every
    job drawn), and, for each size of ``sweep_runs``, of the sweep that plans, runs on 2
    local workers and summarizes them (its process, and the largest process under it:
    a Dask worker or a worker's supervised child; polled from /proc). Memory flat in the
    number of runs is what lets a 10^5-run sweep stay within the target."""
    runs = runs or PLAN_RUNS
    t0 = time.perf_counter()
    plan = json.loads(subprocess.run([sys.executable, "-c", PLAN_ONLY.format(root=str(ROOT), path=str(FLAGSHIP),
                                                                               runs=runs)],
                                     capture_output=True, text=True, check=True, cwd=ROOT).stdout.strip().splitlines()[-1])
    report(f"28 peak memory of a {runs}-run plan (runs of 0.1 s), planned alone, VmHWM", plan["mb"], "<= 500 MB",
           plan["mb"] <= 500, "MB", f"{plan['jobs']} jobs drawn in {time.perf_counter() - t0:.0f} s")
    for n in sweep_runs or PLAN_SWEEP_RUNS:
        before = _load()
        with tempfile.TemporaryDirectory() as d:
            w = _proc_tree_watch(_sweep_cmd(n, 2, d + "/s", ["--vary", "x0=uniform(-2,2)", "--set", "duration=0.1"]))
            rows = sum(1 for _ in open(Path(d) / "s" / "runs.csv")) - 1
        peak = max(w["parent_mb"], w["children_mb"])
        report(f"28 peak memory of a {n}-run sweep (runs of 0.1 s) on 2 workers, VmHWM", peak, "<= 500 MB", peak <= 500,
               "MB", f"sweep process {w['parent_mb']:.0f} MB, largest process under it {w['children_mb']:.0f} MB "
                     f"({w['processes']} processes); {rows} rows; {w['wall']:.0f} s wall, "
                     f"{w['wall'] * 2 / n * 1000:.0f} ms per run x worker; {before} before, {_load()} after")


BENCHES = {"command": bench_command, "imports": bench_imports, "phases": bench_phases,
           "sweep_per_run": bench_sweep_per_run, "plan_memory": bench_plan_memory,
           "closed_loop": bench_closed_loop, "system": bench_system, "naive": bench_naive, "points": bench_points, "compile": bench_compile,
           "allocations": bench_allocations, "memory": None, "startup": bench_startup, "sweep": bench_sweep,
           "verification": bench_verification}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--long", type=float, default=1000.0, help="simulated seconds of the memory run")
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHES), help="run only these (merged into results.json)")
    ap.add_argument("--sweep-runs", type=int, default=SWEEP_RUNS, help="runs of the sweep_per_run row (issue 28: 1000)")
    ap.add_argument("--plan-runs", type=int, default=PLAN_RUNS, help="runs of the plan_memory row's plan (10^5)")
    ap.add_argument("--plan-sweep-runs", type=int, nargs="+", default=list(PLAN_SWEEP_RUNS),
                    help="runs of the plan_memory row's sweeps, one row each (1000 10000)")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}, kernel compiler {os.environ.get('CC', 'cc')}")
    t0 = time.perf_counter()
    for name in args.only or BENCHES:
        if name == "memory":
            bench_memory(args.long)
        elif name == "sweep_per_run":
            bench_sweep_per_run(args.sweep_runs)
        elif name == "plan_memory":
            bench_plan_memory(args.plan_runs, args.plan_sweep_runs)
        else:
            BENCHES[name]()
    out = Path(__file__).parent / "results.json"
    previous = json.loads(out.read_text())["results"] if args.only and out.exists() else []
    mine = {r["benchmark"] for r in rows}
    merged = [r for r in previous if r["benchmark"] not in mine] + rows
    merged.sort(key=lambda r: r["benchmark"])
    out.write_text(json.dumps({"machine": {"arch": platform.machine(), "cores": os.cpu_count(),
                                           "python": platform.python_version(), "numpy": np.__version__},
                               "measured": time.strftime("%Y-%m-%d"), "wall_seconds": round(time.perf_counter() - t0),
                               "results": merged}, indent=2))
    print(f"wrote {out} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
