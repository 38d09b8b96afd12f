"""Gates: pass/fail checks declared in the scenario, evaluated on a run's results.

Every gate kind is one entry of :data:`REGISTRY`: what it needs from the scenario (checked
when the scenario is validated), how its value is computed and compared with its limit
(``relation``), and its wording. The schema (:class:`GateConfig`), the scenario's
validation, the evaluator and the report all read the registry; nothing else knows a
gate kind. A run that did not complete fails every gate except ``completed``, which
reports the reason.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .results import GateResult

if TYPE_CHECKING:
    from .results import Results


@dataclass(frozen=True)
class GateKind:
    """One kind of gate.

    ``needs`` lists what the scenario must provide: ``"tol"``, ``"verification"``
    (``verification.enabled``), ``"optimal_control"`` (``optimal_control.enabled``) or
    ``"theta"`` (``reference.theta``). ``evaluate(gate, res)`` returns ``(value, limit,
    passed, detail)``; ``relation`` says how value and limit compare.
    """

    relation: str
    description: str
    evaluate: Callable
    needs: tuple[str, ...] = ()
    tol_meaning: str = "the limit"


def _error(value, ref, metric: str) -> float:
    value, ref = np.asarray(value, float), np.asarray(ref, float)
    if metric == "rel_norm":
        return float(np.linalg.norm(value - ref) / max(np.linalg.norm(ref), 1e-300))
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


def _verification(res) -> tuple[object, str | None]:
    ver = res.verification
    if ver is None:
        return None, "verification was not run"
    return ver, (f"verification skipped: {ver.skipped}" if ver.skipped else None)


def _gain_conditions(gate, res):
    ver, why = _verification(res)
    if why:
        return None, 0.0, False, why
    gc = ver.gain_conditions or {}
    worst = min((m["margin"] for m in gc.get("margins", {}).values()), default=float("nan"))
    return worst, 0.0, bool(gc.get("feasible")), "smallest margin of eq:conditions1 (feasible when every margin is positive)"


def _decay_rate(gate, res):
    ver, why = _verification(res)
    if why:
        return None, gate.tol, False, why
    ratio = (ver.decay_rate or {}).get("ratio_to_lqr")
    v = abs(ratio - 1) if ratio is not None else float("nan")
    return v, gate.tol, bool(ratio is not None and v <= gate.tol), f"|alpha_learned / alpha_LQR - 1| (ratio {ratio})"


def _region_of_attraction(gate, res):
    ver, why = _verification(res)
    if why:
        return None, None, False, why
    roa = ver.region_of_attraction or {}
    cert = roa.get("certificate") or {}
    if cert.get("certified"):
        return (roa.get("V_hat_x0"), cert["level"], bool(cert.get("x0_inside")),
                "V_hat(x0) must lie below the level of the certified region of attraction (interval branch and "
                "bound on the scenario's model)")
    return (roa.get("V_hat_x0"), roa.get("level"), bool(roa.get("x0_inside")),
            "V_hat(x0) must lie below the level of the estimated region of attraction (samples; not certified)")


def _rank(key: str, eq: str):
    def evaluate(gate, res):
        t = res.series["t"]
        window = res.series[key][t >= gate.after]
        v = float(np.min(window)) if len(window) else float("nan")
        limit = gate.tol or 0.0
        return (v, limit, bool(np.isfinite(v) and v > limit),
                f"min over t >= {gate.after:g} s of the minimum eigenvalue ({eq}); must exceed the limit")
    return evaluate


def _completed(gate, res):
    done = res.status == "completed"
    return res.status, "completed", done, "" if done else res.failure.message


REGISTRY: dict[str, GateKind] = {
    "completed": GateKind("==", "the run completed (did not diverge or fail)", _completed),
    "critic_weights": GateKind("<=", "error of the final critic weights against the reference",
                               _weights("critic_weights", "critic weights"), ("tol",)),
    "actor_weights": GateKind("<=", "error of the final actor weights against the reference",
                              _weights("actor_weights", "actor weights"), ("tol",)),
    "parameters": GateKind("<=", "error of the final parameter estimates against reference.theta", _parameters,
                           ("tol", "theta")),
    "final_state_norm": GateKind("<=", "||x(T)||", _final_state_norm, ("tol",)),
    "convergence_time": GateKind("<=", "time from which the critic stays within `within` of the reference",
                                 _convergence_time, ("tol",), "the latest allowed convergence time, s"),
    "history_rank": GateKind(">", "min of lambda_min(sum_j Y_j'Y_j) after `after` (eq:RankCond)",
                             _rank("history_lambda_min", "eq:RankCond")),
    "extrapolation_rank": GateKind(">", "min of lambda_min(sum_i w_i w_i'/rho_i)/N after `after` (eq:PEFreeCond)",
                                   _rank("excitation", "eq:PEFreeCond")),
    "gain_conditions": GateKind(">", "smallest margin of the sufficient gain conditions eq:conditions1",
                                _gain_conditions, ("verification",)),
    "decay_rate": GateKind("<=", "|alpha_learned / alpha_LQR - 1| of the LMI decay-rate certificates", _decay_rate,
                           ("verification", "tol"), "allowed relative difference from LQR's"),
    "region_of_attraction": GateKind("<", "V_hat(x0) against the level of the region-of-attraction estimate",
                                     _region_of_attraction, ("verification",)),
    "optimality_gap": GateKind("<=", "max (J_learned - J*)/J* over the optimal-control initial states",
                               _optimality_gap, ("optimal_control", "tol")),
}


class GateConfig(BaseModel):
    """One ``[[gates]]`` entry: a pass/fail check on the run."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    kind: Literal[tuple(REGISTRY)] = Field(description="what is checked: " + "; ".join(
        f"`{k}`: {g.description}" for k, g in REGISTRY.items()))
    name: str | None = Field(None, description="name in reports and JUnit (default: the kind)")
    tol: float | None = Field(None, gt=0, description="the limit (see each kind; required by most)")
    metric: Literal["max_abs", "rel_norm"] = Field("max_abs", description="error metric of the weight and "
                                                   "parameter gates: max |error| or ||error|| / ||reference||")
    expect: Literal["converges", "does_not_converge"] = Field(
        "converges", description="convergence_time: whether the critic must settle or must not")
    within: float = Field(0.02, gt=0, description="convergence_time: band around the reference, relative to "
                                                  "max |W*|")
    after: float = Field(0.0, ge=0, description="rank gates: consider t >= after only")


def requirement_error(gate: GateConfig, has: dict[str, bool]) -> tuple[str, str] | None:
    """``(key suffix, message)`` when the scenario lacks what ``gate`` needs, else None;
    ``has`` says whether verification, optimal_control and theta are there."""
    spec = REGISTRY[gate.kind]
    needs_tol = "tol" in spec.needs and not (gate.kind == "convergence_time" and gate.expect != "converges")
    if needs_tol and gate.tol is None:
        return "tol", f"a {gate.kind} gate needs tol ({spec.tol_meaning})"
    words = {"verification": "verification.enabled = true", "optimal_control": "optimal_control.enabled = true",
             "theta": "reference.theta (the true parameters)"}
    for need in spec.needs:
        if need != "tol" and not has[need]:
            return "kind", f"a {gate.kind} gate needs {words[need]}"
    return None


def evaluate(gate: GateConfig, res: Results) -> GateResult:
    """Evaluate one gate on ``res`` (its reference, verification and optimal-control
    reference included)."""
    spec = REGISTRY[gate.kind]
    out = GateResult(name=gate.name or gate.kind, kind=gate.kind, limit=gate.tol, relation=spec.relation)
    if gate.kind != "completed" and res.status != "completed":
        out.detail = f"run failed: {res.failure.message or res.failure.reason}"
        out.evaluated = False
        return out
    out.value, out.limit, passed, out.detail = spec.evaluate(gate, res)
    out.passed = bool(passed)
    out.evaluated = not out.detail.startswith("verification ")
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
