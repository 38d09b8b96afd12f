"""The verification engine: runs after a simulation, reads its results, never the reverse.

Collects the rank conditions over time, the constants and gain conditions of the paper
(:mod:`conditions`), the local decay-rate certificate, the region-of-attraction estimate
and the optimality gaps (:mod:`certificates`) into one :class:`~cladp_verify.results.Verification`.
"""
from __future__ import annotations

from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from . import certificates, conditions, laws
from . import reference as reference_mod
from .actor import policy_at
from .findings import (
    Attainability,
    ChiSummary,
    DecayRate,
    GainConditions,
    ObservedZ,
    Optimality,
    RankConditions,
    RegionOfAttraction,
    Verification,
)
from .model import sigma_g
from .records import from_json
from .results import Results

if TYPE_CHECKING:
    from .reference import Reference
    from .scenario import Scenario


def chi_samples(scn: Scenario, series: dict) -> tuple[np.ndarray, np.ndarray, dict]:
    """Samples of chi and of its boundary, and chi's description."""
    v = scn.config.verification
    n = scn.model.n
    x = series["x"][np.all(np.isfinite(series["x"]), axis=1)]
    if v.chi == "box":
        lower, upper = np.asarray(v.lower, float), np.asarray(v.upper, float)
        X = conditions.sample_chi("box", n, v.seed, v.samples, lower=lower, upper=upper)
        B = X.copy()
        face = np.random.default_rng(v.seed + 1).integers(0, 2 * n, len(B))
        B[np.arange(len(B)), face % n] = np.where(face < n, lower[face % n], upper[face % n])
        desc = {"kind": "box", "lower": lower.tolist(), "upper": upper.tolist()}
    else:
        radius = v.radius if v.radius is not None else 1.05 * float(np.max(np.linalg.norm(x, axis=1)))
        X = conditions.sample_chi("ball", n, v.seed, v.samples, radius=radius)
        B = X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-300) * radius
        desc = {"kind": "ball", "radius": radius,
                "source": "scenario" if v.radius is not None else "the ball the trajectory stays in (x 1.05)"}
    traj = x[:: max(1, len(x) // 2000)]
    if desc["kind"] == "ball":
        traj = traj[np.linalg.norm(traj, axis=1) <= desc["radius"]]
    return np.vstack([X, traj]), B, desc


def _true_rates(scn: Scenario, X: np.ndarray, U: np.ndarray, theta_star: np.ndarray, compiled: bool = False):
    """State derivatives of the true plant at (X, U): from the FMU's (or the system's)
    Model Exchange side when every FMU state is a controller state (with ``compiled``, the run's kernel makes
    the FMI calls: :func:`cladp_verify.kernel.rows_me`), else from the model with theta*."""
    from .errors import CladpError
    from .fmu.system import open_plant
    rows = None
    if compiled:
        from . import kernel
        try:
            rows = kernel.rows_me(kernel.load(scn.model))
        except CladpError:
            rows = None
    try:
        plant = open_plant(scn.plant_source, "ME", instance_name="verification", structural=scn.config.plant.structural)
    except CladpError:
        plant = None
    if plant is not None:
        with plant:
            plant.setup(dict(scn.config.plant.parameters))
            order = plant.state_order(scn.state_vars)
            if order is not None and len(order) == plant.n_states:
                usel = plant.select(scn.input_vars)
                return plant.rates_many(order, usel, X, U, rows), "FMU (Model Exchange derivatives)"
    t = scn.model.terms_at(X)
    return (t.f0 + np.einsum("inp,p->in", t.Y, theta_star) + np.einsum("inm,im->in", t.g, U),
            "the scenario's model with the true parameters")


def law_notes(scn: Scenario) -> list[str]:
    """Where the run's laws differ from those `eq:conditions1` were derived for."""
    ctl, notes = scn.config.controller, []
    if not laws.get(ctl.algorithm).conditions:
        notes.append(f"the run uses controller.algorithm = {ctl.algorithm!r}; eq:conditions1 are the paper's "
                     "conditions for its concurrent-learning laws, so they describe those laws with these gains")
    if ctl.actor != "full":
        notes.append("the run uses the reduced actor law Wa_dot = eta_a1 (Wc - Wa); eq:conditions1 are derived for "
                     "eq:actorupdate (with the eta_a2 leakage and the G_sigma terms), so they describe that law "
                     "with these gains, not this run")
    if ctl.laws != "paper":
        notes.append("the run uses the published code's laws (Gamma and theta updates differ from eq:criticupdate "
                     "and eq:ThetaUpdate); eq:conditions1 are derived for the paper's")
    return notes


class LearnedLoop:
    """The learned closed loop in exact form (:func:`certificate_format.closed_loop`: ``V_hat``
    and the field of the scenario's model with ``theta`` under the policy of ``Wa``) and its
    derivatives (:class:`bounds.ClosedLoop`), each built once for the decay proof and the
    region-of-attraction certificate (SymPy's differentiation is the costliest step of a
    small proof)."""

    def __init__(self, scn: Scenario, Wc, Wa, theta):
        self.scn, self.Wc, self.Wa, self.theta = scn, Wc, Wa, theta

    @cached_property
    def exact(self) -> tuple[Any, list]:
        from . import certificate_format
        return certificate_format.closed_loop(self.scn.model, np.linalg.inv(self.scn.R), self.Wc, self.Wa,
                                              np.asarray(self.theta, float))

    @cached_property
    def derivatives(self):
        from . import bounds
        V, F = self.exact
        return bounds.ClosedLoop(V, F, self.scn.model.symbols)


def verify(scn: Scenario, res: Results, ref: Reference) -> Verification:
    """Everything the verification engine reports, for results.json and the gates."""
    v, series = scn.config.verification, res.series
    out = Verification(samples_note="each figure carries its kind: proven (an interval bound over all of chi), "
                                    "certified (the region-of-attraction certificate, re-checkable with cladp-verify "
                                    "check), computed (exact for the run at its recorded instants) or estimated (from "
                                    "seeded samples of chi, or a floating-point solve)")
    if res.status != "completed" or not len(series.get("t", [])):
        out.skipped = "the run did not complete"
        return out
    t = series["t"]
    if t[-1] <= v.warmup:
        out.skipped = f"the run ({t[-1]:g} s) is not longer than verification.warmup ({v.warmup:g} s)"
        return out
    out.rank_conditions = _record(RankConditions, {
        "history": conditions.rank_summary(t, series["history_lambda_min"], v.warmup),
        "extrapolation": conditions.rank_summary(t, series["excitation"], v.warmup),
        "kind": "computed: eigenvalues of the recorded matrices at the recorded instants"})
    X, B, chi = chi_samples(scn, series)
    theta_star = ref.theta if ref.theta is not None else np.asarray(res.final.parameters, float)
    c, extra = conditions.constants(scn, series, ref, theta_star, X, v.warmup, chi)
    extra["X"] = X
    out.chi = _record(ChiSummary, {**chi, "samples": len(X), **_chi_check(chi, series, scn.points, c.Z_bar)})
    _gain_conditions(out, scn, ref, c, extra)
    loop = LearnedLoop(scn, np.asarray(res.final.critic_weights, float), np.asarray(res.final.actor_weights, float),
                       theta_star)
    A, B_ = _linearization(out, scn, ref, res.final.actor_weights, ref.theta, loop)
    _attainability(out, scn, ref, c, extra, A, B_)
    _region_and_optimality(out, scn, res, ref, X, B, theta_star, chi, loop, extra["terms"])
    return out


def _record(tp, data: dict):
    """The engine's dict ``data`` as the record ``tp`` (a key the record lacks is an error)."""
    return from_json(tp, data, strict=True)


def _chi_check(chi: dict, series: dict, points: np.ndarray, Z_bar: float) -> dict:
    """Whether chi holds what the theorem needs it to: the trajectory, the extrapolation
    points (their terms are bounded by suprema over chi) and the ball of radius Z_bar."""
    x = series["x"][np.all(np.isfinite(series["x"]), axis=1)]
    if chi["kind"] == "ball":
        r = chi["radius"]
        inside = lambda P: bool(np.all(np.linalg.norm(P, axis=1) <= r * (1 + 1e-12))) if len(P) else True
        ball_ok = Z_bar <= r
    else:
        lo, hi = np.asarray(chi["lower"]), np.asarray(chi["upper"])
        inside = lambda P: bool(np.all((P >= lo) & (P <= hi))) if len(P) else True
        ball_ok = bool(np.all(-lo >= Z_bar) and np.all(hi >= Z_bar))
    res = {"contains_trajectory": inside(x), "contains_points": inside(points), "contains_Z_bar_ball": ball_ok}
    res["large_enough"] = all(res.values())
    if not res["large_enough"]:
        res["verdict"] = ("chi is too small for the theorem: it must contain "
                          + ", ".join(w for w, ok in (("the trajectory", res["contains_trajectory"]),
                                                      ("the extrapolation points", res["contains_points"]),
                                                      ("the ball of radius Z_bar", res["contains_Z_bar_ball"]))
                                      if not ok))
    return res


def _certified_region(scn: Scenario, chi: dict, loop: LearnedLoop, estimate: float, V0: float, x0
                      ) -> tuple[dict, dict | None]:
    """The region of attraction as a certificate: ``dV_hat/dt < 0`` on ``{V_hat <= level}``
    in chi but at the origin (where a Hessian core is proven; else minus a small ball
    about the origin), proven by interval branch and bound on the scenario's true model
    ``f0 + Y theta* + g u`` under the learned policy (`eq:Vu`)."""
    from . import bounds, certificate_format
    model = scn.model
    if not np.isfinite(estimate) or estimate <= 0:
        return {"certified": False, "level": 0.0, "note": "no sampled level to certify"}, None
    V, F = loop.exact
    region = (bounds.Chi.ball(model.n, chi["radius"]) if chi["kind"] == "ball"
              else bounds.Chi.box(chi["lower"], chi["upper"]))
    r_min = 0.01 * float(np.min(region.upper - region.lower)) / 2
    limit = scn.config.verification.time_limit
    cert = bounds.region_of_attraction(region, V, F, model.symbols, estimate, r_min, time_limit=limit,
                                       loop=loop.derivatives)
    core = cert.core
    if core is not None:
        where = ("dV_hat/dt < 0 on the sublevel set in chi but at the origin: outside the core box by interval "
                 "forms (natural, mean-value, second-order Taylor), inside it (the box "
                 + " x ".join(f"[{a:.3g}, {b:.3g}]" for a, b in zip(core.lower.tolist(), core.upper.tolist()))
                 + ") by the Hessian of dV_hat/dt, proven negative definite on every box of its cover, with "
                   "F(0) = 0 and grad V_hat(0) = 0")
    else:
        where = (f"dV_hat/dt < 0 on the sublevel set in chi minus the ball of radius r_min = {cert.r_min:.3g} (no Hessian "
                 f"core: {cert.reason or 'not found'})")
    out = {"certified": cert.certified, "kind": "certified" if cert.certified else "not certified",
           "level": cert.level, "r_min": cert.r_min, "boxes": cert.boxes,
           "x0_inside": bool(cert.certified and V0 < cert.level), "dynamics": "the scenario's model with the true "
           "parameters", "how": "proven by interval branch and bound (NumPy interval arithmetic rounded outward, "
           "elementary functions from arb balls, every constant the exact rational of its double): " + where
           + ", and V_hat > level on chi's boundary; the cover is in verification/region_of_attraction.json, "
             "re-checked in arb ball arithmetic by cladp-verify check", "time_limit": limit}
    if cert.timed_out:
        out["note"] = (f"not certified within {limit:g} s (verification.time_limit): the search stopped; "
                       + (f"the largest level proven by then is {cert.level:.6g}" if cert.certified else
                          "no level was proven by then"))
    elif not cert.certified and cert.reason:
        out["note"] = f"not certified: {cert.reason}"
    document = (certificate_format.document(region, V, F, list(model.symbols), cert.level, cert.r_min, cert.cover,
                                            x0=[float(v) for v in x0], core=core) if cert.certified else None)
    return out, document


def _gain_conditions(out: Verification, scn: Scenario, ref: Reference, c, extra) -> None:
    """Constants, varthetas and `eq:conditions1` with the ultimate bound; observed ||Z||."""
    g = scn.gains
    th = conditions.varthetas(scn, c, ref.critic_weights, extra)
    ratio, ratio_info = conditions.class_k_ratio(scn, c, ref, extra["X"])
    gc = conditions.gain_conditions(c, th, g.eta_a1, g.eta_a2, g.eta_c2, g.k_theta,
                                    float(np.linalg.eigvalsh(g.k_x)[0]), ratio)
    gc["class_k"] = ratio_info
    gc["verdict"] = conditions.verdict(gc, c)
    gc["notes"] += law_notes(scn)
    out.constants = c
    if ref.theta is None:
        out.constants.notes.append("no reference.theta: the final estimates stand in for theta*")
    out.varthetas = th
    th.kinds = {k: ("estimated" if "samples" in uses else "from the constants: " + ", ".join(uses))
                for k, uses in conditions.vartheta_uses(c).items()}
    out.gain_conditions = _record(GainConditions, gc)
    Z = extra["Z"]
    out.observed_Z = ObservedZ(initial=float(Z[0]), max=float(np.max(Z)), tail_max=float(np.max(Z[int(0.9 * len(Z)):])))


def _decay_proof(scn: Scenario, theta, loop: LearnedLoop, learned: dict | None = None) -> dict:
    """The learned policy's decay rate proven on the exact linearization at the origin of
    the scenario's model with the true parameters under the policy `eq:Vu` (the closed loop
    the region-of-attraction certificate is about): the symbolic Jacobian of that field at
    the origin in exact rationals, the LMI solved on it in floats, and its ``P`` re-checked
    in exact rational arithmetic (:func:`certificates.prove_decay`). The ``P`` of the
    ``learned`` certificate (on the FMU's linearization) is tried first: where the FMU is
    the model, it is a proof already and no second LMI is solved. ``loop`` is the learned
    closed loop with the true parameters (its field depends on ``Wa`` and theta only)."""
    from fractions import Fraction

    import sympy as sp

    if theta is None:
        return {"note": "not proven: the true parameters (reference.theta) are not given"}
    origin = {s: 0 for s in scn.model.symbols}
    try:
        J = sp.Matrix(loop.derivatives.dF).subs(origin)
    except (ArithmeticError, TypeError, ValueError) as e:     # a field SymPy cannot differentiate at 0
        return {"note": f"not proven: the closed loop's Jacobian at the origin: {type(e).__name__}: {e}"}
    if not all(e.is_Rational for e in J):
        return {"note": "not proven: the closed loop's Jacobian at the origin is not rational (irrational constants)"}
    A = [[Fraction(int(e.p), int(e.q)) for e in J.row(i)] for i in range(J.rows)]
    Af = np.array([[float(a) for a in row] for row in A])
    rate = learned if learned and learned.get("alpha") and learned.get("P") is not None else None
    if rate is None or not certificates.prove_decay(A, np.asarray(rate["P"]), rate["alpha"]):
        rate = certificates.decay_rate(Af)
    if not rate["alpha"] or not certificates.prove_decay(A, np.asarray(rate["P"]), rate["alpha"]):
        return {"note": "not proven: the LMI on the exact linearization has no solution that the exact check accepts"}
    return {"alpha": rate["alpha"], "A": Af.tolist(), "P": rate["P"],
            "how": "proven for the linearization: A'P + PA + 2 alpha P < 0 and P > 0 checked in exact rational "
                   "arithmetic (LDL' pivots), A the exact Jacobian at the origin of the scenario's model with the true "
                   "parameters under the learned policy, P and alpha the exact values of the LMI solution's doubles"}


def _linearization(out: Verification, scn: Scenario, ref: Reference, Wa, theta, loop: LearnedLoop):
    """The local certificate `decay_rate`: the closed-loop linearization under the final
    policy, on the true plant (the LQR reference's linearization or the FMU's), and the
    learned policy's rate proven on the model's exact linearization (:func:`_decay_proof`)."""
    A = B = None
    cert: dict = {}
    if ref.source == "lqr":
        A, B = np.asarray(ref.detail["A"]), np.asarray(ref.detail["B"])
        cert["linearization"] = ref.detail.get("linearization")
    else:
        from .errors import CladpError
        try:
            A, B, cert["linearization"] = reference_mod.linearization(scn)
        except CladpError as e:
            cert["note"] = f"no linearization: {e}"
    if A is not None and B is not None:             # set together
        from .lqr import lqr
        Rinv = np.linalg.inv(scn.R)
        K = certificates.policy_gain(scn.model, Rinv, np.asarray(Wa, float))
        learned = certificates.decay_rate(A + B @ K)
        lqr_rate = certificates.decay_rate(A - B @ lqr(A, B, scn.Q, scn.R).K)
        cert = {"linearization": cert.get("linearization"), "A": A.tolist(), "B": B.tolist(),
                "K_reference": certificates.policy_gain(scn.model, Rinv, ref.critic_weights).tolist(),
                "K_learned": K.tolist(), "learned": learned, "lqr": lqr_rate,
                "ratio_to_lqr": (learned["alpha"] / lqr_rate["alpha"]) if learned["alpha"] and lqr_rate["alpha"]
                else None,
                "kind": "estimated: an interior-point LMI solve on the linearization at the origin (local; the "
                        "reference's or the FMU's finite-difference A and B), checked with floating-point eigenvalues",
                "proof": _decay_proof(scn, theta, loop, learned)}
    out.decay_rate = _record(DecayRate, cert)
    return A, B


def _attainability(out: Verification, scn: Scenario, ref: Reference, c, extra, A, B) -> None:
    """What the sufficient conditions `eq:conditions1` cost: the largest actor fraction any
    gains meeting them allow, the leakage ratio that forces, and where the laws settle in
    the linearization at that fraction (the self-consistent equilibrium)."""
    limit = conditions.largest_actor_fraction(c, conditions.vartheta_map(scn, c, ref.critic_weights, extra))
    alpha = limit["alpha"]
    att = {"alpha_upper_bound": alpha, "ratio_c_to_b7W": limit.get("ratio_c_to_b7W"),
           "eta_a2_over_eta_a1_at_least": (1 / alpha - 1) if alpha > 0 else float("inf"),
           "kind": "computed from the run's constants (as strong as they are); the equilibrium on the linearization",
           "note": "alpha = eta_a1/(eta_a1 + eta_a2) is the fraction of the critic the leakage of eq:actorupdate "
                   "leaves the actor; the bound holds for every eta_a1 and zeta_1 with this run's constants"}
    if A is not None:
        eq = conditions.self_consistent_equilibrium(A, B, scn.Q, scn.R, min(alpha, 1.0))
        att["equilibrium_at_bound"] = eq
        att["P_star_norm"] = float(np.linalg.norm(conditions.self_consistent_equilibrium(A, B, scn.Q, scn.R, 1.0)
                                                  .get("P_norm", np.nan)))
        if eq.get("stabilizing"):
            att["verdict"] = (f"with this run's constants (c and Gamma from t = warmup on, the suprema on chi), "
                              f"any gains meeting eq:conditions1 need eta_a2/eta_a1 >= {1 / alpha - 1:.3g}; at that "
                              f"ratio the self-consistent equilibrium of the laws on the linearization (G_sigma terms "
                              f"left out; an equilibrium computed, not a run) is a stable closed loop whose slowest "
                              f"mode has time constant {eq['time_constant']:.3g} s, with ||P|| = "
                              f"{eq['P_norm']:.3g} against {att['P_star_norm']:.3g} at the optimum")
    out.attainability = _record(Attainability, att)


def _region_and_optimality(out: Verification, scn: Scenario, res: Results, ref: Reference, X, B, theta_star,
                           chi: dict, loop: LearnedLoop, t_X=None):
    """The region-of-attraction estimate of the learned value function under the learned
    policy, and the policy and value errors against the reference; the reference policy is
    `eq:u*def`, ``u* = -1/2 R^-1 g' grad V*``, from the reference's gradient. ``t_X`` are
    the model's terms at ``X`` where the caller has them."""
    model, Rinv, series = scn.model, np.linalg.inv(scn.R), res.series
    Wa, Wc = np.asarray(res.final.actor_weights, float), np.asarray(res.final.critic_weights, float)
    t_X = t_X if t_X is not None else model.terms_at(X)
    Bg = sigma_g(t_X)
    U = policy_at(Rinv, Bg, Wa)
    F, source = _true_rates(scn, X, U, theta_star, compiled=res.settings.kernel == "c")
    V = model.sigma_at(X) @ Wc
    Vdot = np.einsum("iln,l,in->i", t_X.dsigma, Wc, F)
    x0 = series["x"][0]
    V0 = float((model.sigma_at(x0[None]) @ Wc)[0])
    boundary = float(np.min(model.sigma_at(B) @ Wc))
    roa = {**certificates.region_of_attraction(V, Vdot, X, V0, boundary), "dynamics": source, "kind": "estimated",
           "how": "dV_hat/dt < 0 at the samples of the sublevel set"}
    roa["certificate"], out.certificate_file = _certified_region(scn, chi, loop, roa["level"], V0, x0)
    out.region_of_attraction = _record(RegionOfAttraction, roa)

    V_ref, dV = reference_mod.value(scn, ref, X)
    u_ref = -0.5 * np.einsum("mk,ink,in->im", Rinv, t_X.g, dV)
    V_ref_x0 = float(reference_mod.value(scn, ref, x0[None])[0][0])
    du = np.linalg.norm(U - u_ref, axis=1)
    dV_ = np.abs(V - V_ref)
    x, u = series["x"], series["u"]
    run_cost = np.einsum("in,nk,ik->i", x, scn.Q, x) + np.einsum("im,mk,ik->i", u, scn.R, u)
    out.optimality = _record(Optimality, {
        "sup_policy_error": float(np.max(du)),
        "sup_policy_error_relative": float(np.max(du) / max(np.max(np.linalg.norm(u_ref, axis=1)), 1e-300)),
        "sup_value_error": float(np.max(dV_)),
        "sup_value_error_relative": float(np.max(dV_) / max(np.max(np.abs(V_ref)), 1e-300)),
        "realised_cost": float(np.trapezoid(run_cost, series["t"])), "reference_value_x0": V_ref_x0, "V_hat_x0": V0,
        "reference": ref.source, "note": "realised cost integrates x'Qx + u'Ru over the run's duration",
        "kind": "estimated: suprema over the samples of chi"})
