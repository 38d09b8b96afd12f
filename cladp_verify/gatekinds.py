"""Gate kinds as a scenario declares them: each kind's name, relation, wording and what it
needs from the scenario, and the ``[[gates]]`` table (:class:`GateConfig`).

This is what the schema and the scenario's validation read; it knows nothing about runs.
How each kind's value is computed from a run's results is :mod:`cladp_verify.gates`,
which has one evaluator per kind declared here (a test holds the two to the same names).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


@dataclass(frozen=True)
class GateKind:
    """One kind of gate.

    ``needs`` lists what the scenario must provide: ``"tol"``, ``"verification"``
    (``verification.enabled``), ``"optimal_control"`` (``optimal_control.enabled``) or
    ``"theta"`` (``reference.theta``); ``relation`` says how value and limit compare
    (``<=``, ``<``, ``>``, ``==``).
    """

    relation: str
    description: str
    needs: tuple[str, ...] = ()
    tol_meaning: str = "the limit"


REGISTRY: dict[str, GateKind] = {
    "completed": GateKind("==", "the run completed (did not diverge or fail)"),
    "critic_weights": GateKind("<=", "error of the final critic weights against the reference", ("tol",)),
    "actor_weights": GateKind("<=", "error of the final actor weights against the reference", ("tol",)),
    "parameters": GateKind("<=", "error of the final parameter estimates against reference.theta", ("tol", "theta")),
    "final_state_norm": GateKind("<=", "||x(T)||", ("tol",)),
    "convergence_time": GateKind("<=", "time from which the critic stays within `within` of the reference",
                                 ("tol",), "the latest allowed convergence time, s"),
    "history_rank": GateKind(">", "min of lambda_min(sum_j Y_j'Y_j) after `after` (eq:RankCond)"),
    "extrapolation_rank": GateKind(">", "min of lambda_min(sum_i w_i w_i'/rho_i)/N after `after` (eq:PEFreeCond)"),
    "gain_conditions": GateKind(">", "smallest margin of the sufficient gain conditions eq:conditions1",
                                ("verification",)),
    "decay_rate": GateKind("<=", "|alpha_learned / alpha_LQR - 1| of the LMI decay rates (estimated, on the linearization at the origin)",
                           ("verification", "tol"), "allowed relative difference from LQR's"),
    "region_of_attraction": GateKind("<", "V_hat(x0) against the level of the region-of-attraction estimate",
                                     ("verification",)),
    "optimality_gap": GateKind("<=", "max (J_learned - J*)/J* over the optimal-control initial states",
                               ("optimal_control", "tol")),
}


class GateConfig(BaseModel):
    """One ``[[gates]]`` entry: a pass/fail check on the run."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    kind: Literal[tuple(REGISTRY)] = Field(  # type: ignore[valid-type]  # the choices come from the registry
        description="what is checked: " + "; ".join(f"`{k}`: {g.description}" for k, g in REGISTRY.items()))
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


NOT_EVALUATED = "not evaluated"


def verdict(gate: Any) -> str:
    """A gate result's verdict as every view shows it (a :class:`~cladp_verify.results.GateResult`
    or its ``results.json`` dict): ``pass``, ``FAIL``, or ``not evaluated`` for a gate that
    could not be judged (the run failed, the verification was skipped, no sample after
    ``after``): such a gate does not pass, but it was not measured failing either."""
    get = gate.get if isinstance(gate, dict) else lambda k, d=None: getattr(gate, k, d)
    return "pass" if get("passed") else ("FAIL" if get("evaluated", True) else NOT_EVALUATED)


def tally(gates: Any) -> dict[str, int]:
    """How many of ``gates`` (results or their dicts) have each :func:`verdict`:
    ``{"pass": p, "FAIL": f, "not evaluated": n}``."""
    counts = {"pass": 0, "FAIL": 0, NOT_EVALUATED: 0}
    for g in gates:
        counts[verdict(g)] += 1
    return counts


def overall(status: str, gates: Any) -> str:
    """A run's overall verdict in one phrase: ``PASS (7 of 7 gates passed)``, ``FAIL (2 of 7
    gates failed)`` (with how many could not be judged), or ``FAIL (the run failed; ...)``.
    It passes when it completed and every gate passed, as ``Results.passed``."""
    gates = list(gates)
    c, n = tally(gates), len(gates)
    of = f"of {n} gate{'' if n == 1 else 's'}"
    if status != "completed":
        return f"FAIL (the run {status}; {c['pass']} {of} passed)"
    if c["FAIL"] or c[NOT_EVALUATED]:
        parts = [f"{c['FAIL']} {of} failed"] if c["FAIL"] else []
        parts += [f"{c[NOT_EVALUATED]} {'' if parts else of + ' '}not evaluated"] if c[NOT_EVALUATED] else []
        return f"FAIL ({', '.join(parts)})"
    return f"PASS ({n} {of} passed)" if n else "PASS (completed, no gates)"
