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


def evaluate(gate: GateConfig, res: Results, ref: Reference) -> dict:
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


def evaluate_all(gates: list[GateConfig], res: Results, ref: Reference) -> list[dict]:
    """Every gate of the scenario; a failed run also gets a ``completed`` gate."""
    out = [evaluate(g, res, ref) for g in gates]
    if res.status != "completed" and not any(g.kind == "completed" for g in gates):
        out.insert(0, evaluate(GateConfig(kind="completed"), res, ref))
    return out
