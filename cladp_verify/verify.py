"""The verification engine: runs after a simulation, reads its results, never the reverse.

Collects the rank conditions over time, the constants and gain conditions of the paper
(:mod:`conditions`), the local decay-rate certificate, the region-of-attraction estimate
and the optimality gaps (:mod:`certificates`) into one JSON-ready dict.
"""
from __future__ import annotations

import numpy as np

from . import certificates, conditions
from .expressions import Program, parse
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


def _true_rates(scn: Scenario, X: np.ndarray, U: np.ndarray, theta_star: np.ndarray):
    """State derivatives of the true plant at (X, U): from the FMU's Model Exchange side
    when every controller state is an FMU state, else from the model with theta*."""
    from .fmu.plant import Plant
    try:
        plant = Plant(scn.fmu_path, "ME", instance_name="verification")
    except Exception:
        plant = None
    if plant is not None:
        with plant:
            plant.setup(dict(scn.config.plant.parameters))
            order = list(plant.info.states)
            if all(v in order for v in scn.state_vars):
                perm = np.array([order.index(v) for v in scn.state_vars])
                usel = plant.select(scn.input_vars)
                out = np.empty_like(X)
                full = np.empty(len(order))
                for i, (xi, ui) in enumerate(zip(X, U)):
                    full[perm] = xi
                    plant.set_states(full)
                    plant.set(usel, ui)
                    out[i] = plant.derivatives()[perm]
                return out, "FMU (Model Exchange derivatives)"
    t = scn.model.terms_at(X)
    return (t.f0 + np.einsum("inp,p->in", t.Y, theta_star) + np.einsum("inm,im->in", t.g, U),
            "the scenario's model with the true parameters")


def law_notes(scn: Scenario) -> list[str]:
    """Where the run's laws differ from those `eq:conditions1` were derived for."""
    ctl, notes = scn.config.controller, []
    if ctl.algorithm != "cl":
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


def verify(scn: Scenario, summary: dict, series: dict, ref: Reference) -> dict:
    """Everything the verification engine reports, for results.json and the gates."""
    v = scn.config.verification
    out: dict = {"samples_note": "suprema over chi are estimated from seeded samples; they are estimates, not proofs"}
    if summary["status"] != "completed" or not len(series.get("t", [])):
        return {**out, "skipped": "the run did not complete"}
    t = series["t"]
    if t[-1] <= v.warmup:
        return {**out, "skipped": f"the run ({t[-1]:g} s) is not longer than verification.warmup ({v.warmup:g} s)"}
    out["rank_conditions"] = {
        "history": conditions.rank_summary(t, series["history_lambda_min"], v.warmup),
        "extrapolation": conditions.rank_summary(t, series["excitation"], v.warmup)}
    X, B, chi = chi_samples(scn, series)
    out["chi"] = {**chi, "samples": len(X)}
    W_star = np.asarray(ref.critic_weights, float)
    theta_star = ref.theta if ref.theta is not None else np.asarray(summary["final"]["parameters"], float)
    model, Rinv = scn.model, np.linalg.inv(scn.R)

    # constants, varthetas and the gain conditions
    c, extra = conditions.constants(scn, series, W_star, theta_star, X, v.warmup, ref.source)
    th = conditions.varthetas(scn, c, W_star, extra)
    g = scn.gains
    gc = conditions.gain_conditions(c, th, g.eta_a1, g.eta_a2, g.eta_c2, g.k_theta)
    gc["notes"] += law_notes(scn)
    out["constants"] = {k: val for k, val in c.__dict__.items()}
    if ref.theta is None:
        out["constants"]["notes"].append("no reference.theta: the final estimates stand in for theta*")
    out["varthetas"] = th.__dict__
    out["gain_conditions"] = gc
    Z = extra["Z"]
    tail = Z[int(0.9 * len(Z)):]
    out["observed_Z"] = {"initial": float(Z[0]), "max": float(np.max(Z)), "tail_max": float(np.max(tail))}

    # local certificate: closed-loop linearization under the final policy, on the true plant
    Wa, Wc = np.asarray(summary["final"]["actor_weights"], float), np.asarray(summary["final"]["critic_weights"], float)
    cert = {}
    A = B_ = None
    if ref.source == "lqr":
        A, B_ = np.asarray(ref.detail["A"]), np.asarray(ref.detail["B"])
    else:
        try:
            from .fmu.linearize import linearize
            lin = linearize(scn.fmu_path, scn.input_vars, scn.config.plant.parameters, states=scn.state_vars)
            A, B_ = lin.A, lin.B
        except Exception as e:                                  # noqa: BLE001 - reported, not hidden
            cert["note"] = f"no linearization: {e}"
    if A is not None:
        from .lqr import lqr
        K = certificates.policy_gain(model, Rinv, Wa)
        learned = certificates.decay_rate(A + B_ @ K)
        base = lqr(A, B_, scn.Q, scn.R)
        lqr_rate = certificates.decay_rate(A - B_ @ base.K)
        cert = {"A": np.asarray(A).tolist(), "B": np.asarray(B_).tolist(),
                "K_reference": certificates.policy_gain(model, Rinv, W_star).tolist(),
                "K_learned": K.tolist(), "learned": learned, "lqr": lqr_rate,
                "ratio_to_lqr": (learned["alpha"] / lqr_rate["alpha"]) if learned["alpha"] and lqr_rate["alpha"] else None}
    out["decay_rate"] = cert

    # can eq:conditions1 hold at all with an actor that still stabilizes the plant?
    limit = conditions.largest_actor_fraction(c, conditions.vartheta_map(scn, c, W_star, extra))
    att = {"alpha_upper_bound": limit["alpha"], "ratio_c_to_b7W": limit.get("ratio_c_to_b7W"),
           "alpha_min_stabilizing": None, "attainable_with_stabilizing_actor": None,
           "note": "alpha = eta_a1/(eta_a1 + eta_a2) is the fraction of the critic the leakage of eq:actorupdate "
                   "leaves the actor; the bound holds for every eta_a1 and zeta_1 with this run's constants"}
    if A is not None:
        need = conditions.actor_bias(A, B_, np.asarray(cert["K_reference"]), g.eta_a1, g.eta_a2)["alpha_min"]
        att["alpha_min_stabilizing"] = need
        att["attainable_with_stabilizing_actor"] = bool(need is not None and limit["alpha"] > need)
    out["attainability"] = att

    # region of attraction of the learned value function under the learned policy
    t_X = model.terms_at(X)
    Bg = np.einsum("iln,inm->ilm", t_X.dsigma, t_X.g)
    from .actor import policy_at
    U = policy_at(Rinv, Bg, Wa)
    F, source = _true_rates(scn, X, U, theta_star)
    V = model.sigma_at(X) @ Wc
    Vdot = np.einsum("iln,l,in->i", t_X.dsigma, Wc, F)
    x0 = series["x"][0]
    V0 = float((model.sigma_at(x0[None]) @ Wc)[0])
    boundary = float(np.min(model.sigma_at(B) @ Wc))
    roa = certificates.region_of_attraction(V, Vdot, X, x0, V0, boundary)
    out["region_of_attraction"] = {**roa, "dynamics": source}

    # optimality against the reference
    if ref.source == "analytic":
        expr = parse(scn.config.reference.value, {**scn.symbols, **scn.definitions}, str(scn.path), "reference.value")
        syms = list(scn.symbols.values())
        vals = Program([expr] + [expr.diff(s) for s in syms], syms).vector(X)
        V_ref, dV = vals[:, 0], vals[:, 1:]
        u_ref = -0.5 * np.einsum("mk,ink,in->im", Rinv, t_X.g, dV)
        V_ref_x0 = float(Program([expr], syms).vector(x0[None])[0, 0])
    else:
        V_ref = model.sigma_at(X) @ W_star
        u_ref = policy_at(Rinv, Bg, W_star)
        V_ref_x0 = float((model.sigma_at(x0[None]) @ W_star)[0])
    du = np.linalg.norm(U - u_ref, axis=1)
    dV_ = np.abs(V - V_ref)
    run_cost = np.einsum("in,nk,ik->i", series["x"], scn.Q, series["x"]) + np.einsum("im,mk,ik->i", series["u"], scn.R, series["u"])
    J = float(np.trapezoid(run_cost, t)) if hasattr(np, "trapezoid") else float(np.trapz(run_cost, t))
    out["optimality"] = {
        "sup_policy_error": float(np.max(du)), "sup_policy_error_relative": float(np.max(du) / max(np.max(np.linalg.norm(u_ref, axis=1)), 1e-300)),
        "sup_value_error": float(np.max(dV_)), "sup_value_error_relative": float(np.max(dV_) / max(np.max(np.abs(V_ref)), 1e-300)),
        "realised_cost": J, "reference_value_x0": V_ref_x0, "V_hat_x0": V0,
        "reference": ref.source, "note": "realised cost integrates x'Qx + u'Ru over the run's duration"}
    return out
