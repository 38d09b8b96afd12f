"""Gates evaluated on a run's results: one evaluator per gate kind.

The kinds themselves (name, relation, wording, what each needs from the scenario) and the
``[[gates]]`` table are declared in :mod:`cladp_verify.gatekinds`, which the schema reads;
this module computes each kind's value from a run (:data:`EVALUATORS`) and compares it
with its limit. A run that did not complete fails every gate except ``completed``, which
reports the reason.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from .gatekinds import REGISTRY, GateConfig, GateKind, requirement_error
from .results import GateResult

if TYPE_CHECKING:
    from .findings import Verification
    from .results import Results

__all__ = ["EVALUATORS", "REGISTRY", "GateConfig", "GateKind", "convergence_time", "evaluate", "evaluate_all",
           "requirement_error"]


class Unjudged(str):
    """An evaluator's detail saying why the gate could not be judged (no verification, no
    sample in its window): the gate is recorded as not evaluated, not as measured failing."""


def _error(value, ref, metric: str) -> float:
    value, ref = np.asarray(value, float), np.asarray(ref, float)
    if metric == "rel_norm":
        return float(np.linalg.norm(value - ref) / max(float(np.linalg.norm(ref)), 1e-300))
    return float(np.max(np.abs(value - ref)))


def _weights(attr: str, words: str):
    def evaluate(gate, res):
        v = _error(getattr(res.final, attr), res.reference.critic_weights, gate.metric)
        return v, gate.tol, v <= gate.tol, f"{gate.metric} error of final {words} against the {res.reference.source} reference"
    return evaluate


def _parameters(gate, res):
    v = _error(res.final.parameters, res.reference.theta, gate.metric)
    return v, gate.tol, v <= gate.tol, f"{gate.metric} error of final parameter estimates"


def _final_state_norm(gate, res):
    v = float(np.linalg.norm(res.final.state))
    return v, gate.tol, v <= gate.tol, "||x(T)||"


def _optimality_gap(gate, res):
    rows = res.optimal_control.rows if res.optimal_control is not None else []
    gap = max((r["gap_learned"] for r in rows), default=float("nan"))
    converged = all(r["mesh_converged"] for r in rows)
    return (gap, gate.tol, bool(rows) and converged and gap <= gate.tol,
            f"max over {len(rows)} initial states of (J_learned - J*)/J*; J* converged under mesh refinement: {converged}")


def _convergence_time(gate, res):
    t_conv = convergence_time(res.series["t"], res.series["Wc"], res.reference.critic_weights, gate.within)
    if gate.expect == "converges":
        return (t_conv, gate.tol, t_conv is not None and t_conv <= gate.tol,
                f"time from which the critic stays within {gate.within:.0%} (max norm) of the reference")
    return (t_conv, "never", t_conv is None,
            f"the critic must not settle within {gate.within:.0%} of the reference in the run")


def _verification(res: Results) -> Verification | str:
    """The run's verification, or why it has none to judge: not run, or skipped."""
    ver = res.verification
    if ver is None:
        return Unjudged("verification was not run")
    return Unjudged(f"verification skipped: {ver.skipped}") if ver.skipped else ver


def _gain_conditions(gate, res):
    ver = _verification(res)
    if isinstance(ver, str):
        return None, 0.0, False, ver
    gc = ver.gain_conditions
    worst = min((m.margin for m in gc.margins.values()), default=float("nan")) if gc else float("nan")
    return worst, 0.0, bool(gc and gc.feasible), "smallest margin of eq:conditions1 (feasible when every margin is positive)"


def _decay_rate(gate, res):
    ver = _verification(res)
    if isinstance(ver, str):
        return None, gate.tol, False, ver
    ratio = ver.decay_rate.ratio_to_lqr if ver.decay_rate else None
    v = abs(ratio - 1) if ratio is not None else float("nan")
    return v, gate.tol, bool(ratio is not None and v <= gate.tol), f"|alpha_learned / alpha_LQR - 1| (ratio {ratio})"


def _region_of_attraction(gate, res):
    ver = _verification(res)
    if isinstance(ver, str):
        return None, None, False, ver
    roa = ver.region_of_attraction
    cert = roa.certificate if roa is not None else None
    if roa is not None and cert is not None and cert.certified:
        return (roa.V_hat_x0, cert.level, bool(cert.x0_inside),
                "V_hat(x0) must lie below the level of the certified region of attraction (interval branch and "
                "bound on the scenario's model)")
    return (roa and roa.V_hat_x0, roa and roa.level, bool(roa and roa.x0_inside),
            "V_hat(x0) must lie below the level of the estimated region of attraction (samples; not certified)")


def _rank(key: str, eq: str):
    def evaluate(gate, res):
        t = res.series["t"]
        window = res.series[key][t >= gate.after]
        limit = gate.tol or 0.0
        if not len(window):
            end = f"the run ended at t = {float(t[-1]):g} s" if len(t) else "nothing was recorded"
            return None, limit, False, Unjudged(f"no recorded sample at t >= {gate.after:g} s to judge ({end}): "
                                                "give the gate an earlier after, or run longer")
        v = float(np.min(window))
        return (v, limit, bool(np.isfinite(v) and v > limit),
                f"min over t >= {gate.after:g} s of the minimum eigenvalue ({eq}); must exceed the limit")
    return evaluate


def _completed(gate, res):
    done = res.status == "completed"
    return res.status, "completed", done, "" if done else res.failure.message


EVALUATORS: dict[str, Callable] = {
    "completed": _completed,
    "critic_weights": _weights("critic_weights", "critic weights"),
    "actor_weights": _weights("actor_weights", "actor weights"),
    "parameters": _parameters,
    "final_state_norm": _final_state_norm,
    "convergence_time": _convergence_time,
    "history_rank": _rank("history_lambda_min", "eq:RankCond"),
    "extrapolation_rank": _rank("excitation", "eq:PEFreeCond"),
    "gain_conditions": _gain_conditions,
    "decay_rate": _decay_rate,
    "region_of_attraction": _region_of_attraction,
    "optimality_gap": _optimality_gap,
}
"""``kind -> evaluate(gate, res)``, one per kind of :data:`gatekinds.REGISTRY`, returning
``(value, limit, passed, detail)``."""


def evaluate(gate: GateConfig, res: Results) -> GateResult:
    """Evaluate one gate on ``res`` (its reference, verification and optimal-control
    reference included)."""
    spec = REGISTRY[gate.kind]
    out = GateResult(name=gate.name or gate.kind, kind=gate.kind, limit=gate.tol, relation=spec.relation)
    if gate.kind != "completed" and res.status != "completed":
        assert res.failure is not None                  # a run that did not complete says why
        out.detail = f"run failed: {res.failure.message or res.failure.reason}"
        out.evaluated = False
        return out
    out.value, out.limit, passed, detail = EVALUATORS[gate.kind](gate, res)
    out.passed, out.detail = bool(passed), str(detail)
    out.evaluated = not isinstance(detail, Unjudged)
    if gate.kind == "convergence_time" and gate.expect != "converges":
        out.relation = "never"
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


def evaluate_all(gates: list[GateConfig], res: Results) -> list[GateResult]:
    """Every gate of the scenario; a failed run also gets a ``completed`` gate."""
    out = [evaluate(g, res) for g in gates]
    if res.status != "completed" and not any(g.kind == "completed" for g in gates):
        out.insert(0, evaluate(GateConfig(kind="completed"), res))
    return out
