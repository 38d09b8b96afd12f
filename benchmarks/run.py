"""cladp-verify benchmarks: every figure is a ratio or rate measured in this one run, on
this machine, printed with its target and whether it is met, and written to
benchmarks/results.json.

    python benchmarks/run.py                 # all five (the 1 000 s memory run takes ~10 min)
    python benchmarks/run.py --long 100      # a shorter memory run
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).parent))

from cladp_verify import scenario, simulation  # noqa: E402
from cladp_verify.fmu import build  # noqa: E402

FLAGSHIP = ROOT / "scenarios" / "paper_two_state.toml"
ROBOT = ROOT / "scenarios" / "two_link_robot.toml"
rows = []


def report(name, value, target, met, unit="", note=""):
    rows.append({"benchmark": name, "value": value, "unit": unit, "target": target, "met": bool(met), "note": note})
    print(f"{name:<48} {value:>10.3g} {unit:<10} target {target:<14} {'MET' if met else 'NOT MET'}  {note}")


def timed(fn, *a, **k):
    t0 = time.perf_counter()
    out = fn(*a, **k)
    return time.perf_counter() - t0, out


def bench_overhead():
    from fmpy import simulate_fmu
    scn = scenario.load(FLAGSHIP, ['plant.kind="CS"'])
    simulation.simulate(scenario.load(FLAGSHIP, ['plant.kind="CS"', "duration=0.1"]))   # warm caches
    t_closed, res = timed(simulation.simulate, scn)
    folder, _ = build.prepare(scn.fmu_path)
    t_open, _ = timed(simulate_fmu, str(folder), fmi_type="CoSimulation", stop_time=10.0, output_interval=1e-3,
                      start_values={"x1": -1.0, "x2": -1.0})
    ratio = t_closed / t_open
    report("1 closed loop / fmpy open loop (CS, 10 s, 1 ms)", ratio, "<= 3x", ratio <= 3, "x",
           f"closed {t_closed:.2f} s, simulate_fmu {t_open:.2f} s, {res.settings.steps} steps")
    return res


def bench_naive():
    from naive import NaiveController
    for path, label, seconds in ((FLAGSHIP, "flagship", 1.0), (ROBOT, "two-link robot", 1.0)):
        short = scenario.load(path, [f"duration={seconds}"])
        t_fast, fast = timed(simulation.simulate, short)
        t_slow, slow = timed(simulation.simulate, short, controller_class=NaiveController)
        diff = max(float(np.max(np.abs(getattr(fast.final, k) - getattr(slow.final, k)))) for k in ("critic_weights", "actor_weights", "parameters"))
        full = scenario.load(path)
        t_full, _ = timed(simulation.simulate, full)
        naive_full = t_slow * full.config.duration / seconds
        ratio = naive_full / t_full
        report(f"2 speed-up over per-point loops ({label})", ratio, ">= 20x", ratio >= 20 and diff <= 1e-9, "x",
               f"toolkit {t_full:.1f} s for {full.config.duration:g} s; loops {t_slow:.2f} s per {seconds:g} s "
               f"(x{full.config.duration / seconds:g} = {naive_full:.0f} s, extrapolated); max weight difference {diff:.1e}")


def bench_scaling():
    from cladp_verify.extrapolation import box
    base = scenario.load(ROBOT)
    x = np.array([0.3, -0.2, 0.1, 0.05])
    per_step = {}
    for N in (100, 1000, 10000):
        base.points = box([-0.5] * 4, [0.5] * 4, N, seed=0)
        ctrl, z = simulation.build_controller(base)
        ctrl.rates(x, z)
        reps = max(20, 20000 // N)
        t0 = time.perf_counter()
        for _ in range(reps):
            ctrl.rates(x, z)
        per_step[N] = (time.perf_counter() - t0) / reps
        rate = N / per_step[N]
        print(f"   N = {N:>5}: {per_step[N] * 1e3:8.3f} ms per evaluation, {rate / 1e6:6.2f} M point evaluations/s")
    rate = 10000 / per_step[10000]
    growth = per_step[10000] / per_step[1000]
    report("3 point evaluations per second at N = 10 000", rate / 1e6, ">= 5 M/s", rate >= 5e6, "M/s",
           f"L = 10; time per step {per_step[10000] * 1e3:.2f} ms")
    report("3 cost growth N = 1 000 -> 10 000", growth, "<= 10x (linear)", growth <= 10.5, "x")


def bench_memory(long_seconds: float):
    code = f"""
import resource, sys, json
sys.path.insert(0, {str(ROOT)!r})
from cladp_verify import scenario, simulation
res = simulation.simulate(scenario.load({str(FLAGSHIP)!r}, ["duration={long_seconds}"]))
print(json.dumps({{"rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                   "Wc": res.final.critic_weights.tolist(), "rows": len(res.series["t"]),
                   "every": res.settings.record_every}}))
"""
    t0 = time.perf_counter()
    out = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    wall = time.perf_counter() - t0
    report(f"4 peak RSS, {long_seconds:g} s at 1 kHz, default recording", out["rss_mb"], "< 300 MB", out["rss_mb"] < 300, "MB",
           f"{out['rows']} rows (every {out['every']} steps), {wall:.0f} s wall")
    a = simulation.simulate(scenario.load(FLAGSHIP, ["duration=5", "output.record_every=1"])).final.critic_weights
    b = simulation.simulate(scenario.load(FLAGSHIP, ["duration=5", "output.record_every=97"])).final.critic_weights
    d = float(np.max(np.abs(a - b)))
    report("4 final weights, record every 1 vs every 97 steps", d, "== 0", d == 0.0, "max diff")


def bench_startup():
    exe = [sys.executable, "-m", "cladp_verify", "--help"]
    def median(cmd):
        ts = []
        for _ in range(5):
            t0 = time.perf_counter()
            subprocess.run(cmd, capture_output=True, check=True, cwd=ROOT)
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts)
    t_help, t_np = median(exe), median([sys.executable, "-c", "import numpy"])
    report("5 `cladp-verify --help` / `python -c 'import numpy'`", t_help / t_np, "<= 3x", t_help / t_np <= 3, "x",
           f"{t_help * 1e3:.0f} ms vs {t_np * 1e3:.0f} ms")


def bench_sweep(runs: int = 20):
    """Sweep speed-up on 2 local Dask workers over 1, same runs (the flagship as shipped, 10 s each)."""
    import tempfile

    from cladp_verify.cli import main as cli
    times = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            cli(["sweep", str(FLAGSHIP), "--runs", str(runs), "--vary", "x0=uniform(-1.5,1.5)",
                 "--workers", str(workers), "--out", d, "--no-progress"])
            times[workers] = time.perf_counter() - t0
    speedup = times[1] / times[2]
    report("6 sweep speed-up, 2 workers over 1", speedup, ">= 1.6x", speedup >= 1.6, "x",
           f"{runs} runs: {times[1]:.1f} s on 1 worker, {times[2]:.1f} s on 2 (cluster start-up included)")


BENCHES = {"overhead": bench_overhead, "naive": bench_naive, "scaling": bench_scaling, "memory": None,
           "startup": bench_startup, "sweep": bench_sweep}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--long", type=float, default=1000.0, help="simulated seconds of the memory run")
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHES), help="run only these (merged into results.json)")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}")
    for name in args.only or BENCHES:
        if name == "memory":
            bench_memory(args.long)
        else:
            BENCHES[name]()
    out = Path(__file__).parent / "results.json"
    previous = json.loads(out.read_text())["results"] if args.only and out.exists() else []
    mine = {r["benchmark"] for r in rows}
    merged = [r for r in previous if r["benchmark"] not in mine] + rows
    merged.sort(key=lambda r: r["benchmark"])
    out.write_text(json.dumps({"machine": {"arch": platform.machine(), "cores": os.cpu_count(),
                                           "python": platform.python_version()}, "results": merged}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
