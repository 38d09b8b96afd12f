"""Gain synthesis for the sufficient conditions `eq:conditions1`, checked by re-running.

The conditions' constants (``c``, ``y``, ``Gamma_lower``, ``Z_bar``) come from a run, and
they move when the gains do; so a gain proposal is only worth printing once a run *with*
those gains passes the same check. :func:`propose` turns one run's verification into a
proposal; :func:`round_trip` alternates proposals and re-runs until a re-run passes, a
proposal is impossible, or a re-run fails.

Two facts of the analysis shape the proposals:

- ``k_theta`` enters the conditions only as ``k_theta * y`` (the identifier's Lyapunov
  function `eq:V0` weighs ``theta~`` by ``Gamma_theta^-1``), while the identifier's speed is
  ``k_theta Gamma_theta y``. A proposal that changes ``k_theta`` scales ``Gamma_theta`` the
  other way, so the identifier keeps the speed the scenario gave it and a large ``k_theta``
  does not make the run stiff.
- A large ``eta_a2`` satisfies its condition cheaply but, through the leakage of
  `eq:actorupdate`, shrinks the policy; :func:`conditions.self_consistent_equilibrium`
  says where the laws then settle in the plant's linearization (stable, but slow).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import conditions, integrators, laws
from .findings import GainConditions, ObservedZ

if TYPE_CHECKING:
    from .reference import Reference
    from .results import Failure, Results
    from .scenario import Scenario
    from .schema import ScenarioConfig


@dataclass
class Proposal:
    """Gains that satisfy `eq:conditions1` for one run's constants, and what they imply."""

    feasible: bool
    gains: dict = field(default_factory=dict)        # dotted scenario key -> value
    synthesis: dict = field(default_factory=dict)
    bias: dict | None = None
    limit: dict | None = None                        # conditions.largest_actor_fraction
    reason: str | None = None

    def overrides(self) -> list[str]:
        return assignments(self.gains)


@dataclass
class Round:
    """One re-run with a proposal's gains."""

    proposal: Proposal
    status: str
    failure: Failure | None
    gain_conditions: GainConditions | None
    observed_Z: ObservedZ | None
    out: str

    @property
    def passed(self) -> bool:
        return self.status == "completed" and bool(self.gain_conditions and self.gain_conditions.feasible)


def assignments(gains: dict) -> list[str]:
    """``--set`` items for ``{dotted key: value}``, with values rounded as printed, so a
    re-run uses exactly the gains the printed line gives."""
    return [f"{key}={_toml(value)}" for key, value in gains.items()]


def _toml(value) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return f"{float(value):.6g}"


def _scaled(value, factor: float):
    """``value`` (a scalar or a nested list, as the scenario wrote it) times ``factor``."""
    if isinstance(value, (list, tuple)):
        return [_scaled(v, factor) for v in value]
    return float(value) * factor


def propose(scn: Scenario, res: Results, ref: Reference | None, margin: float = 1.1) -> Proposal:
    """Synthesize gains from the run ``res`` of ``scn`` (its verification included) and
    its reference ``ref`` (which a verified run has)."""
    from .verify import chi_samples
    v = res.verification
    if v is None or v.skipped or ref is None:
        return Proposal(False, reason=v.skipped if v is not None else "the run was not verified")
    X, _, chi = chi_samples(scn, res.series)
    W_star = np.asarray(ref.critic_weights, float)
    theta = ref.theta if ref.theta is not None else np.asarray(res.final.parameters, float)
    c, extra = conditions.constants(scn, res.series, ref, theta, X, scn.config.verification.warmup, chi)
    g = scn.gains
    v_at = conditions.vartheta_map(scn, c, W_star, extra)

    syn = conditions.synthesize(c, v_at, g.eta_a1, g.eta_a2, margin)
    if not syn["feasible"]:
        return Proposal(False, synthesis=syn, reason=syn["reason"])
    gains = {"gains.eta_c2": syn["eta_c2"], "gains.eta_a2": syn["eta_a2"], "gains.k_theta": syn["k_theta"],
             "gains.Gamma_theta": _scaled(scn.config.gains.Gamma_theta, g.k_theta / syn["k_theta"])}
    if syn["q_min"] > c.q_lower:
        gains["system.Q"] = (np.asarray(scn.Q) * syn["q_min"] / c.q_lower).tolist()
    cert = v.decay_rate
    bias = None
    if cert is not None and cert.A is not None:
        bias = conditions.self_consistent_equilibrium(np.asarray(cert.A), np.asarray(cert.B), scn.Q, scn.R,
                                                      g.eta_a1 / (g.eta_a1 + syn["eta_a2"]))
    return Proposal(True, gains=gains, synthesis=syn, bias=bias, limit=conditions.largest_actor_fraction(c, v_at))


def round_trip(path: str, overrides: list[str], first: Results, out: Path, rounds: int = 3,
               margin: float = 1.1, on_round=None, runner=None) -> tuple[Proposal, list[Round]]:
    """Propose gains from the run ``first`` and re-run with them, up to ``rounds`` times.

    Each re-run goes through ``runner(path, overrides, folder) -> (Results, folder)``
    (default :func:`cladp_verify.pipeline.run_file` with verification on; the command line
    gives its supervised runner) into ``out/round-<k>``. After a re-run that completes but fails the check, the next
    proposal comes from the re-run's constants. Returns the last proposal and the rounds
    run; the last round passed when ``rounds[-1].passed``.
    """
    from . import pipeline, scenario
    done: list[Round] = []
    tuned: dict = {}
    res = first
    while True:
        scn = scenario.load(path, overrides + assignments(tuned))
        prop = propose(scn, res, res.reference, margin)
        if not prop.feasible or len(done) >= rounds:
            return prop, done
        tuned.update(prop.gains)
        folder = out / f"round-{len(done) + 1}"
        sets = overrides + assignments(tuned)
        res, _ = (runner(path, sets, folder) if runner is not None
                  else pipeline.run_file(path, sets, folder, verification=True))
        ver = res.verification
        rnd = Round(prop, res.status, res.failure, ver.gain_conditions if ver else None,
                    ver.observed_Z if ver else None, str(folder))
        done.append(rnd)
        if on_round is not None:
            on_round(len(done), rnd)
        if rnd.passed or res.status != "completed":
            return prop, done


def summary(first: GainConditions, last: Proposal, rounds: list[Round]) -> dict:
    """What ``tune`` found, for ``tune.json``: the first run's check, each round's proposal
    and re-run, and the verdict."""
    def prop(p: Proposal) -> dict:
        return {"feasible": p.feasible, "gains": p.gains, "synthesis": p.synthesis, "actor_bias": p.bias,
                "attainability": p.limit, "reason": p.reason}
    return {"first_run": first,
            "rounds": [{"proposal": prop(r.proposal), "out": r.out, "status": r.status, "failure": r.failure,
                        "gain_conditions": r.gain_conditions, "observed_Z": r.observed_Z, "passed": r.passed}
                       for r in rounds],
            "last_proposal": prop(last),
            "passed": bool(rounds and rounds[-1].passed),
            "set": rounds[-1].proposal.overrides() if rounds and rounds[-1].passed else None}



def refusal(cfg: ScenarioConfig) -> tuple[str, str, str] | None:
    """``(key, value, wanted)`` when the scenario's laws are not those `eq:conditions1`
    are derived for (the concurrent-learning laws with the full actor law), else None."""
    ctl = cfg.controller
    if not laws.get(ctl.algorithm).conditions:
        return "controller.algorithm", ctl.algorithm, next(n for n, law in laws.BUILTIN.items() if law.conditions)
    if ctl.actor != "full":
        return "controller.actor", ctl.actor, "full"
    return None


def why_rerun_failed(cfg: ScenarioConfig, p: Proposal) -> list[str]:
    """Why a re-run with the gains of ``p`` (which satisfy `eq:conditions1` for the first
    run's constants) did not work, as far as the computation says: an explicit
    integrator's instability on the actor's leakage mode, and what the leakage does to the
    controller at the self-consistent equilibrium of the linearization."""
    b, lim = p.bias, p.limit
    lines = []
    rate = cfg.gains.eta_a1 + p.gains["gains.eta_a2"]
    integ = integrators.INTEGRATORS[cfg.plant.integrator]
    if not integ.adaptive and integ.explicit_in("Wa") and rate * cfg.dt > 2:
        lines.append(f"The actor's leakage mode decays at eta_a1 + eta_a2 = {_g(rate)} /s, so {integ.name} at "
                     f"dt = {_g(cfg.dt)} is unstable on it (rate * dt = {_g(rate * cfg.dt)} > 2); an implicit "
                     "integrator (--set 'plant.integrator=\"radau\"' or \"bdf\") can take it.")
    if b is not None and b.get("stabilizing") is not None:
        lines.append(f"Their leakage holds the actor at alpha = eta_a1/(eta_a1 + eta_a2) = {_g(b['alpha'])} of the "
                     "critic; at the self-consistent equilibrium of the plant's linearization (G_sigma terms left out) "
                     + (f"the closed loop is stable, but its slowest mode has time constant {_g(b['time_constant'])} s "
                        f"and ||P|| = {_g(b['P_norm'])}: a controller that meets the conditions this way is practically "
                        "inert" if b["stabilizing"] else "the closed loop is not stable"))
    if lim is not None:
        lines.append(f"For every eta_a1 and zeta_1, eq:conditions1 with these constants allow at most alpha < "
                     f"{_g(lim['alpha'])} (eta_a2/eta_a1 > {_g(1 / lim['alpha'] - 1 if lim['alpha'] else None)}), with "
                     f"c / (b_7 W) = {_g(lim.get('ratio_c_to_b7W'))}.")
    return lines


def _g(v) -> str:
    return "n/a" if v is None else f"{v:.4g}"
