"""Gates: pass/fail checks declared in the scenario, evaluated on results and reference.

Each gate yields ``name``, ``passed``, ``value``, ``limit`` and ``detail``. A run that did
not complete fails every gate except ``completed`` reports the reason.
"""
from __future__ import annotations

import numpy as np

from .reference import Reference
from .results import Results
from .scenario import GateConfig


def _error(value, ref, metric: str) -> float:
    value, ref = np.asarray(value, float), np.asarray(ref, float)
    if metric == "rel_norm":
        return float(np.linalg.norm(value - ref) / max(np.linalg.norm(ref), 1e-300))
    return float(np.max(np.abs(value - ref)))


def evaluate(gate: GateConfig, res: Results, ref: Reference, verification: dict | None = None,
             optimal: dict | None = None) -> dict:
    """Evaluate one gate."""
    name = gate.name or gate.kind
    done = res.status == "completed"
    f, s = res.final, res.series
    out = {"name": name, "kind": gate.kind, "passed": False, "value": None, "limit": gate.tol, "detail": ""}
    if gate.kind == "completed":
        out.update(passed=done, value=res.status, limit="completed",
                   detail="" if done else res.failure.get("message", ""))
        return out
    if not done:
        out["detail"] = f"run failed: {res.failure.get('message', res.failure.get('reason'))}"
        return out
    if gate.kind in ("critic_weights", "actor_weights"):
        key = "critic_weights" if gate.kind == "critic_weights" else "actor_weights"
        v = _error(f[key], ref.critic_weights, gate.metric)
        out.update(value=v, passed=v <= gate.tol,
                   detail=f"{gate.metric} error of final {key.replace('_', ' ')} against the {ref.source} reference")
    elif gate.kind == "parameters":
        v = _error(f["parameters"], ref.theta, gate.metric)
        out.update(value=v, passed=v <= gate.tol, detail=f"{gate.metric} error of final parameter estimates")
    elif gate.kind == "final_state_norm":
        v = float(np.linalg.norm(f["state"]))
        out.update(value=v, passed=v <= gate.tol, detail="||x(T)||")
    elif gate.kind == "optimality_gap":
        rows = (optimal or {}).get("rows", [])
        gap = max((r["gap_learned"] for r in rows), default=float("nan"))
        converged = all(r["mesh_converged"] for r in rows)
        out.update(value=gap, passed=bool(rows) and converged and gap <= gate.tol,
                   detail=f"max over {len(rows)} initial states of (J_learned - J*)/J*; J* converged under mesh "
                          f"refinement: {converged}")
    elif gate.kind == "convergence_time":
        t_conv = convergence_time(s["t"], s["Wc"], ref.critic_weights, gate.within)
        if gate.expect == "converges":
            out.update(value=t_conv, passed=t_conv is not None and t_conv <= gate.tol,
                       detail=f"time from which the critic stays within {gate.within:.0%} (max norm) of the reference")
        else:
            out.update(value=t_conv, limit="never", passed=t_conv is None,
                       detail=f"the critic must not settle within {gate.within:.0%} of the reference in the run")
    elif gate.kind in ("gain_conditions", "decay_rate", "region_of_attraction"):
        ver = verification or {}
        if ver.get("skipped"):
            out["detail"] = f"verification skipped: {ver['skipped']}"
            return out
        if gate.kind == "gain_conditions":
            gc = ver.get("gain_conditions", {})
            worst = min((m["margin"] for m in gc.get("margins", {}).values()), default=float("nan"))
            out.update(value=worst, limit=0.0, passed=bool(gc.get("feasible")),
                       detail="smallest margin of eq:conditions1 (feasible when every margin is positive)")
        elif gate.kind == "decay_rate":
            ratio = (ver.get("decay_rate") or {}).get("ratio_to_lqr")
            v = abs(ratio - 1) if ratio is not None else float("nan")
            out.update(value=v, passed=bool(ratio is not None and v <= gate.tol),
                       detail=f"|alpha_learned / alpha_LQR - 1| (ratio {ratio})")
        else:
            roa = ver.get("region_of_attraction", {})
            out.update(value=roa.get("level"), limit=roa.get("V_hat_x0"), passed=bool(roa.get("x0_inside")),
                       detail="level of the estimated region of attraction; V_hat(x0) must lie below it")
    else:
        key = "history_lambda_min" if gate.kind == "history_rank" else "excitation"
        t = s["t"]
        window = s[key][t >= gate.after]
        v = float(np.min(window)) if len(window) else float("nan")
        eq = "eq:RankCond" if gate.kind == "history_rank" else "eq:PEFreeCond"
        limit = gate.tol or 0.0
        out.update(value=v, limit=limit, passed=bool(np.isfinite(v) and v > limit),
                   detail=f"min over t >= {gate.after:g} s of the minimum eigenvalue ({eq}); must exceed the limit")
    return out


def convergence_time(t, Wc, W_ref, within: float = 0.02):
    """First time from which ``max|Wc - W*| <= within * max|W*|`` holds to the end of the
    run, or None when it never settles."""
    W_ref = np.asarray(W_ref, float)
    err = np.max(np.abs(np.asarray(Wc) - W_ref), axis=1)
    ok = err <= within * max(np.max(np.abs(W_ref)), 1e-300)
    if not len(ok) or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t[0]) if not len(bad) else float(t[bad[-1] + 1])


def evaluate_all(gates: list[GateConfig], res: Results, ref: Reference, verification: dict | None = None,
                 optimal: dict | None = None) -> list[dict]:
    """Every gate of the scenario; a failed run also gets a ``completed`` gate."""
    out = [evaluate(g, res, ref, verification, optimal) for g in gates]
    if res.status != "completed" and not any(g.kind == "completed" for g in gates):
        out.insert(0, evaluate(GateConfig(kind="completed"), res, ref))
    return out
