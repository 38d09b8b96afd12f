"""The paper's conditions, checked on a run: rank conditions over time, the constants of
the stability analysis on the compact set chi, vartheta_1..7 and the sufficient gain
conditions `eq:conditions1` with the free constants chosen by a convex program.

The stability analysis evaluated here: the identifier's Lyapunov function `eq:V0` with
its bounds `eq:V0bound` and derivative `eq:V0dot1`, `eq:V0dot2`, `eq:V0dot3` (whence
``k_theta y`` in the conditions); the Bellman errors written in the estimation errors,
`eq:delta4` and `eq:deltai2`, whose terms the varthetas bound; the Lipschitz constants
`eq:Lipschitz` and the regressor bound `eq:RegBound`; the infimum `eq:cbar`; the closed
loop's Lyapunov function `eq:VL` with its class-K bounds `eq:VLBound`; the conditions
`eq:conditions1` (with the state bound ``Z_bar`` in place of ``||x(t)||`` of
`eq:conditions2`) and the derivative bound `eq:VLdot`.

Suprema over chi are estimated by dense seeded sampling (the sample count is reported);
a sampled supremum is an estimate, never a proof, and the report says so.
"""
from __future__ import annotations

import functools
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from . import extrapolation
from . import reference as reference_mod
from .findings import ConstantKind, Constants, Varthetas
from .model import g_sigma, sigma_g

if TYPE_CHECKING:
    from .reference import Reference
    from .scenario import Scenario


# ---- rank conditions over time ----------------------------------------------------

def rank_summary(t: np.ndarray, values: np.ndarray, warmup: float) -> dict:
    """Infimum after ``warmup`` and the first time the quantity became positive
    (`eq:RankCond` for the history stack, `eq:PEFreeCond`/`eq:cbar` for the points)."""
    t, v = np.asarray(t), np.asarray(values)
    pos = np.flatnonzero(v > 0)
    after = v[t >= warmup]
    return {"infimum_after_warmup": float(np.min(after)) if len(after) else None, "warmup": warmup,
            "first_positive_time": float(t[pos[0]]) if len(pos) else None,
            "final": float(v[-1]) if len(v) else None, "positive_throughout_after_warmup": bool(len(after) and np.min(after) > 0)}


# ---- the compact set chi and the constants on it ------------------------------------

def sample_chi(kind: str, n: int, seed: int, count: int, radius=None, lower=None, upper=None) -> np.ndarray:
    """Seeded uniform samples of chi (a ball about the origin or a box)."""
    if kind == "box":
        return extrapolation.box(lower, upper, count, seed)
    return extrapolation.ball(np.zeros(n), radius, count, seed)


def _spec(M: np.ndarray) -> np.ndarray:
    """Spectral norms of a stack of matrices (N, a, b) at samples
    (:func:`cladp_verify.bounds.spectral_norms`: the smaller Gram matrix, in closed form
    when it is 1 x 1 or 2 x 2)."""
    from .bounds import spectral_norms
    M = np.asarray(M, float)
    if M.ndim != 3 or 0 in M.shape:
        return np.linalg.norm(M, ord=2, axis=(1, 2))
    return spectral_norms(M)


def _spec_gram(A: np.ndarray, Rinv: np.ndarray) -> np.ndarray:
    """Spectral norms of ``A R^-1 A'`` for a stack ``A`` (N, a, m): ``||A R^-1/2||^2``, a
    Gram matrix of the (usually few) inputs instead of an ``a x a`` one."""
    w, Q = np.linalg.eigh(Rinv)
    half = (Q * np.sqrt(np.maximum(w, 0.0))) @ Q.T
    return _spec(np.einsum("nam,mk->nak", A, half)) ** 2


PROVEN = "proven"        # an upper (or lower) bound with an argument behind it: interval branch and bound
COMPUTED = "computed"    # exact for the run: eigenvalues of recorded matrices, at the recorded instants
ESTIMATED = "estimated"  # sampled: a supremum over samples of chi, or the largest ||Z(t)|| seen


def constants(scn: Scenario, series: dict, ref: Reference, theta_star: np.ndarray, X: np.ndarray,
              warmup: float, chi: dict | None = None) -> tuple[Constants, dict]:
    """The constants on chi and from the run's series. With ``chi`` (its description:
    a ball's ``radius`` or a box's ``lower``/``upper``) the suprema over chi are proven
    upper bounds (:mod:`cladp_verify.bounds`), with the sampled values (rows of ``X``)
    beside them; without it they are the sampled estimates."""
    model, notes = scn.model, []
    W_star = np.asarray(ref.critic_weights, float)
    t = model.terms_at(X)
    nx = np.linalg.norm(X, axis=1)
    keep = nx > 1e-9
    f = t.f0 + np.einsum("inp,p->in", t.Y, theta_star)
    L_f = float(np.max(np.linalg.norm(f[keep], axis=1) / nx[keep]))
    L_Y = float(np.max(_spec(t.Y[keep]) / nx[keep]))
    Rinv = np.linalg.inv(scn.R)
    Bg = sigma_g(t)
    G_sigma = g_sigma(Bg, Rinv)
    sup_dsigma = float(np.max(_spec(t.dsigma)))
    sup_G_sigma = float(np.max(_spec_gram(Bg, Rinv)))
    G = np.einsum("inm,mk,ijk->inj", t.g, Rinv, t.g)                                  # g R^-1 g'
    sup_G = float(np.max(_spec_gram(t.g, Rinv)))
    # reconstruction error eps = V* - W*'sigma and its gradient
    V, dV = reference_mod.value(scn, ref, X)
    if ref.source != "analytic":
        notes.append("eps and eps' are measured against the reference's own quadratic value function; "
                     "that this is V* on chi is an assumption (exact for a linear plant)")
    eps = V - model.sigma_at(X) @ W_star
    eps_grad = dV - np.einsum("iln,l->in", t.dsigma, W_star)
    s = series
    after = s["t"] >= warmup
    Gamma_lower = float(np.nanmin(s["gamma_min"][after])) if "gamma_min" in s else float("nan")
    y_lower = float(np.nanmin(s["history_lambda_min"][after]))
    c_lower = float(np.nanmin(s["excitation"][after]))
    # ||Z|| = ||[x, Wc~, Wa~, x~, theta~]|| observed over the run
    Z = np.sqrt(np.sum(s["x"] ** 2, 1) + np.sum((W_star - s["Wc"]) ** 2, 1) + np.sum((W_star - s["Wa"]) ** 2, 1)
                + np.sum((s["x"] - s["x_hat"]) ** 2, 1) + np.sum((theta_star - s["theta"]) ** 2, 1))
    c = Constants(L_f=L_f, L_Y=L_Y, sup_dsigma=sup_dsigma, sup_G_sigma=sup_G_sigma,
                  eps_bar=float(np.max(np.abs(eps))), eps_prime=float(np.max(np.linalg.norm(eps_grad, axis=1))),
                  W_bar=float(np.linalg.norm(W_star)), Gamma_lower=Gamma_lower, nu=scn.gains.nu,
                  y_lower=y_lower, c_lower=c_lower, q_lower=float(np.linalg.eigvalsh(scn.Q)[0]),
                  Z_bar=float(np.max(Z[after])), samples=len(X), notes=notes, sup_G=sup_G)
    c.run_infima = {"c_lower": float(np.nanmin(s["excitation"])), "y_lower": float(np.nanmin(s["history_lambda_min"])),
                    "Gamma_lower": float(np.nanmin(s["gamma_min"])) if "gamma_min" in s else float("nan")}
    _kinds(c, scn, ref, theta_star, chi)
    extra = {"Z": Z, "eps_grad": eps_grad, "G_sigma": G_sigma, "G": G, "terms": t}
    return c, extra


def _kinds(c: Constants, scn: Scenario, ref: Reference, theta_star: np.ndarray, chi: dict | None) -> None:
    """Replace the sampled suprema with proven bounds where chi is given, and record for
    every constant what it is."""
    run = "the run's smallest value at the recorded instants from t = warmup on"
    c.kinds = {"W_bar": ConstantKind(COMPUTED, "||W*|| of the reference"),
               "q_lower": ConstantKind(COMPUTED, "lambda_min(Q)"), "nu": ConstantKind(COMPUTED, "the gain"),
               "Gamma_lower": ConstantKind(COMPUTED, f"lambda_min(Gamma): {run}"),
               "y_lower": ConstantKind(COMPUTED, f"lambda_min(sum_j Yj'Yj) (eq:RankCond): {run}"),
               "c_lower": ConstantKind(COMPUTED, f"eq:cbar: {run}"),
               "Z_bar": ConstantKind(ESTIMATED, "the largest ||Z(t)|| observed from t = warmup on, standing in "
                                                "for the paper's v_l^-1(v_l_bar(.))")}
    sampled = {k: getattr(c, k) for k in ("L_f", "L_Y", "sup_dsigma", "sup_G_sigma", "sup_G", "eps_bar", "eps_prime")}
    for k, v in sampled.items():
        c.kinds[k] = ConstantKind(ESTIMATED, f"largest value over {c.samples} samples of chi", sampled=v)
    if chi is None:
        return
    from . import bounds
    region = (bounds.Chi.ball(scn.model.n, chi["radius"]) if chi["kind"] == "ball"
              else bounds.Chi.box(chi["lower"], chi["upper"]))
    v_star = analytic_value(scn) if ref.source == "analytic" else None
    cc = bounds.ChiConstants(scn.model, np.linalg.inv(scn.R), theta_star, v_star, ref.critic_weights)
    for k in sampled:
        b = getattr(cc, k)(region)
        if b is None:
            c.kinds[k].how += "; not proven: the reference is not an analytic V*"
            continue
        if not np.isfinite(b.upper):
            c.kinds[k].how += "; not proven: no finite interval bound (F(0) != 0, or a singular expression)"
            continue
        setattr(c, k, max(b.upper, sampled[k]))
        c.kinds[k] = ConstantKind(PROVEN, f"interval branch and bound over {b.boxes} "
                                  f"{'box' if b.boxes == 1 else 'boxes'} covering chi",
                                  sampled=sampled[k], bound=b.as_dict())


def varthetas(scn: Scenario, c: Constants, W_star: np.ndarray, extra: dict) -> Varthetas:
    """vartheta_1 ... vartheta_7 of the stability analysis. ``vartheta_5`` is bounded with
    `eq:RegBound` (``||omega/rho|| <= 1/(2 sqrt(nu Gamma_lower))``), and the sums over the
    extrapolation points use the scenario's points. ``vartheta_4`` .. ``vartheta_6`` hold
    maxima over samples of chi of terms in ``eps'``, ``g R^-1 g'`` and ``G_sigma``; where
    those suprema are proven (:func:`eps_terms_proven`) they are bounded by them instead."""
    k = scn.gains
    root = np.sqrt(c.nu * c.Gamma_lower)
    model = scn.model
    P = model.terms_at(scn.points)
    Rinv = np.linalg.inv(scn.R)
    N = len(scn.points)
    sig_Y = _spec(np.einsum("iln,inp->ilp", P.dsigma, P.Y))
    G_i = _spec(g_sigma(sigma_g(P), Rinv))
    v1 = k.eta_c1 * c.L_f * c.eps_prime / (4 * root)
    v2 = float(np.sum(k.eta_c2 * sig_Y * c.W_bar / (4 * N * root)))
    v3 = c.L_Y * k.eta_c1 * c.W_bar * c.sup_dsigma / (4 * root)
    t = extra["terms"]
    G = extra["G"]                                                          # g R^-1 g' at the samples
    eg = extra["eps_grad"]
    G_eps = np.einsum("in,inj,ij->i", eg, G, eg)
    v7 = k.eta_c1 * c.sup_G_sigma / (8 * root) + float(np.sum(k.eta_c2 * G_i / (8 * N * root)))
    far = float(np.max(np.linalg.norm(scn.points, axis=1))) if N else 0.0
    if eps_terms_proven(c):
        # the sampled maxima below, bounded by the proven suprema on chi (rounded upward):
        # |eps' G eps'| <= ||G|| ||eps'||^2, |W' sigma' G eps'| <= ||W|| ||sigma'|| ||G|| ||eps'||,
        # ||1/2 W' G_sigma + 1/2 eps' G sigma''|| <= (||W|| ||G_sigma|| + ||eps'|| ||G|| ||sigma'||) / 2
        Gs, ep = c.sup_G, c.eps_prime
        v4 = _up(Gs * ep * ep / 4)
        Delta_bar = _up(0.5 * c.W_bar * c.sup_dsigma * Gs * ep + v4 + ep * c.L_f * far) if N else 0.0
        v5 = _up(k.eta_c1 * (2 * c.W_bar * c.sup_dsigma * Gs * ep + Gs * ep * ep) / (8 * root)
                 + k.eta_c2 * Delta_bar / (2 * root))
        v6 = _up(0.5 * (c.W_bar * c.sup_G_sigma + ep * Gs * c.sup_dsigma) + v7 * c.W_bar ** 2 + k.eta_a2 * c.W_bar)
        return Varthetas(v1, v2, v3, v4, v5, v6, v7)
    v4 = float(np.max(np.abs(G_eps))) / 4
    cross = np.einsum("l,iln,inj,ij->i", W_star, t.dsigma, G, eg)            # W' sigma' G eps'
    # Delta_i at the points is bounded by the same sampled sups (eps' on chi)
    Delta_bar = 0.5 * c.W_bar * c.sup_dsigma * float(np.max(_spec(G))) * c.eps_prime + v4 + c.eps_prime * c.L_f * far \
        if N else 0.0
    v5 = k.eta_c1 * float(np.max(np.abs(2 * cross + G_eps))) / (8 * root) + k.eta_c2 * Delta_bar / (2 * root)
    half = 0.5 * np.einsum("l,ilj->ij", W_star, extra["G_sigma"]) + 0.5 * np.einsum(
        "in,inj,ilj->il", eg, G, t.dsigma)
    v6 = float(np.max(np.linalg.norm(half, axis=1))) + v7 * c.W_bar ** 2 + k.eta_a2 * c.W_bar
    return Varthetas(v1, v2, v3, v4, v5, v6, v7)


def _up(x: float) -> float:
    """``x`` moved up past the rounding of the few float operations that made it."""
    return float(np.nextafter(x * (1 + 1e-12), np.inf))


def eps_terms_proven(c: Constants) -> bool:
    """Whether vartheta_4 .. vartheta_6 can be bounded by proven suprema instead of their
    sampled terms: ``eps'`` (against an analytic V*) and ``sup ||g R^-1 g'||`` proven."""
    kinds = c.kinds
    return all(name in kinds and kinds[name].kind == PROVEN for name in ("eps_prime", "sup_G", "sup_dsigma",
                                                                          "sup_G_sigma", "L_f"))


def vartheta_map(scn: Scenario, c: Constants, W_star: np.ndarray, extra: dict):
    """``eta_c2 -> Varthetas`` for ``scn`` with only eta_c2 changed (vartheta_2 and
    vartheta_7 are affine in it), as :func:`synthesize` and the bounds below need."""
    import copy
    from dataclasses import replace

    def v_at(eta_c2: float) -> Varthetas:
        other = copy.copy(scn)
        other.gains = replace(scn.gains, eta_c2=eta_c2)
        return varthetas(other, c, W_star, extra)
    return v_at


def gain_conditions(c: Constants, v: Varthetas, eta_a1, eta_a2, eta_c2, k_theta, k_x_min: float = np.inf,
                    class_k_ratio: float | None = None) -> dict:
    """The four sufficient conditions of `eq:conditions1`, with zeta_1, zeta_2 chosen by a
    convex program (cvxpy; ``s = 1/(2 zeta_2)``) that maximizes the smallest relative
    margin; the solver's answer and the best point of a coarse global grid are then polished
    on local grids (:func:`_polish`). Returns the margins, the feasibility verdict, ``iota``
    and the radius beyond which ``dV_L/dt < 0`` (`eq:VLdot`), the ultimate bound on ``||Z||``."""
    import cvxpy as cp
    W, Z, y, cb = c.W_bar, c.Z_bar, c.y_lower, c.c_lower
    out: dict[str, Any] = {"zeta_1": None, "zeta_2": None, "feasible": False, "margins": {}, "notes": []}
    m3 = c.q_lower - v.v1
    if not (y > 0 and cb > 0 and np.isfinite(y) and np.isfinite(cb)):
        out["notes"].append("a rank condition is not positive on the run, so eq:conditions1 cannot hold")
        out["margins"] = {"q": {"value": c.q_lower, "bound": v.v1, "margin": m3}}
        return out
    g1 = max(eta_a2, 1e-12)
    coefficients = {                # the three margins, m = a - b * (term), as _margin_program takes them
        "a1": (eta_a2 + eta_a1 / 2 - v.v7 * W) / g1, "b1": v.v7 * W / g1,
        "a2": (k_theta - v.v3 * Z / y) / k_theta, "b2": v.v2 / y / k_theta,
        "a4": (eta_c2 - (eta_a1 + 2 * (v.v1 + v.v3 * Z)) / (2 * cb)) / eta_c2,
        "b4": v.v7 * W / 2 / (2 * cb) / eta_c2, "c4": 2 * v.v2 / (2 * cb) / eta_c2}
    start = []
    status = "not solved: a coefficient is not finite or has the wrong sign"
    if all(np.isfinite(x) for x in coefficients.values()) and min(coefficients["b1"], coefficients["b2"],
                                                                     coefficients["b4"], coefficients["c4"]) >= 0:
        prob, params, z1, s = _margin_program()
        for name, value in coefficients.items():
            params[name].value = float(value)
        for solver in (cp.CLARABEL, None):
            try:
                with warnings.catch_warnings():          # an inaccurate solution is polished below
                    warnings.simplefilter("ignore", UserWarning)
                    prob.solve(solver=solver, warm_start=False) if solver else prob.solve(warm_start=False)
            except cp.error.SolverError:
                continue
            if z1.value is not None and s.value is not None:
                start.append((float(z1.value), float(1 / (2 * s.value))))
                break
        status = prob.status
    # a coarse global grid as well: the solver can stop short on badly scaled constants
    grid = np.logspace(-8, 8, 33)
    G1, G2 = np.meshgrid(grid, 1 / (2 * grid), indexing="ij")
    M = _relative_margin(G1, G2, c, v, eta_a1, eta_a2, eta_c2, k_theta)
    k = np.unravel_index(int(np.nanargmax(M)), M.shape)
    start.append((float(G1[k]), float(G2[k])))
    zeta1, zeta2 = max((_polish(a, b, c, v, eta_a1, eta_a2, eta_c2, k_theta) for a, b in start),
                       key=lambda z: float(_relative_margin(z[0], z[1], c, v, eta_a1, eta_a2, eta_c2, k_theta)))
    b1, b2, b4 = (float(b) for b in _bounds(zeta1, zeta2, c, v, eta_a1))
    margins = {"eta_a2": {"value": eta_a2, "bound": b1, "margin": eta_a2 - b1},
               "k_theta": {"value": k_theta, "bound": b2, "margin": k_theta - b2},
               "q": {"value": c.q_lower, "bound": v.v1, "margin": m3},
               "eta_c2": {"value": eta_c2, "bound": b4, "margin": eta_c2 - b4}}
    feasible = all(m["margin"] > 0 for m in margins.values())
    out.update(zeta_1=zeta1, zeta_2=zeta2, margins=margins, feasible=feasible, status=status,
               solver_found_start=len(start) == 2)
    iota_c = eta_c2 * cb - v.v1 - zeta1 * v.v2 - (zeta2 * v.v7 * W + eta_a1) / 2 - v.v3 * Z
    iota_a = eta_a1 / 2 + eta_a2 - v.v7 * W * (2 * zeta2 + 1) / (2 * zeta2)
    iota_x = c.q_lower - v.v1
    iota_theta = k_theta * y - v.v2 / zeta1 - v.v3 * Z
    out["iota_terms"] = {"iota_x": iota_x, "iota_c": iota_c, "iota_a": iota_a, "iota_theta": iota_theta}
    if feasible and iota_c > 0 and iota_a > 0 and iota_theta > 0:
        iota = v.v5 ** 2 / (2 * iota_c) + v.v6 ** 2 / (2 * iota_a) + v.v4
        # V_L's derivative also has -x~'k_x x~ from eq:V0dot2, so kappa takes lambda_min(k_x) too
        kappa = min(iota_x, iota_c / 2, iota_a / 2, iota_theta, k_x_min)
        out["iota"], out["kappa"] = iota, kappa
        out["radius"] = float(np.sqrt(iota / kappa))
        out["radius_note"] = "sqrt(iota/kappa): outside this radius dV_L/dt < 0 (eq:VLdot); not the ultimate bound"
        if class_k_ratio is not None:
            out["class_k_ratio"] = class_k_ratio
            out["ultimate_bound"] = float(class_k_ratio * out["radius"])
            out["ultimate_bound_note"] = ("the ultimate bound on ||Z||: sqrt(iota/kappa) times sqrt(v_bar/v_lower), the "
                                          "ratio of the class-K bounds of V_L (eq:VLBound), quadratic on chi")
    return out


@functools.cache
def _margin_program() -> tuple:
    """The convex program of :func:`gain_conditions` with its data as cvxpy parameters:
    maximize ``r`` subject to ``a1 - b1 s >= r``, ``a2 - b2 / zeta_1 >= r`` and ``a4 - b4 / s
    - c4 zeta_1 >= r`` (the relative margins of `eq:conditions1`, ``s = 1/(2 zeta_2)``;
    ``b``, ``c`` nonnegative). Parametrized (DPP), cvxpy reduces it to the solver's form
    once per process and each run only fills in its numbers (solved with
    ``warm_start=False``, so that the answer does not depend on the runs before it).
    Returns ``(problem, parameters by name, zeta_1, s)``."""
    import cvxpy as cp
    z1, s, r = cp.Variable(pos=True), cp.Variable(pos=True), cp.Variable()
    p = {k: cp.Parameter(nonneg=k[0] in "bc") for k in ("a1", "b1", "a2", "b2", "a4", "b4", "c4")}
    cons = [p["a1"] - p["b1"] * s >= r, p["a2"] - p["b2"] * cp.inv_pos(z1) >= r,
            p["a4"] - p["b4"] * cp.inv_pos(s) - p["c4"] * z1 >= r, z1 <= 1e8, s <= 1e8, z1 >= 1e-8, s >= 1e-8]
    return cp.Problem(cp.Maximize(r), cons), p, z1, s


def _bounds(z1, z2, c: Constants, v: Varthetas, eta_a1):
    """The right-hand sides of the three zeta-dependent conditions of `eq:conditions1`,
    the bounds on (eta_a2, k_theta, eta_c2), at zeta_1 = ``z1``, zeta_2 = ``z2`` (vectorized)."""
    W, Z, y, cb = c.W_bar, c.Z_bar, c.y_lower, c.c_lower
    return (-eta_a1 / 2 + v.v7 * W * (2 * z2 + 1) / (2 * z2),
            (v.v2 + z1 * v.v3 * Z) / (y * z1),
            (z2 * v.v7 * W + eta_a1 + 2 * (v.v1 + z1 * v.v2 + v.v3 * Z)) / (2 * cb))


def _relative_margin(z1, z2, c: Constants, v: Varthetas, eta_a1, eta_a2, eta_c2, k_theta):
    """The smallest relative margin of the three zeta-dependent conditions (vectorized)."""
    b1, b2, b4 = _bounds(z1, z2, c, v, eta_a1)
    return np.minimum(np.minimum((eta_a2 - b1) / max(eta_a2, 1e-12), (k_theta - b2) / k_theta),
                      (eta_c2 - b4) / eta_c2)


def _polish(z1: float, z2: float, c, v, *gains) -> tuple[float, float]:
    """Refine the solver's zeta_1, zeta_2 on shrinking local log grids, keeping the best
    smallest relative margin: the margins are steep in zeta_1 (``vartheta_2 / zeta_1``),
    and an interior-point solution can be a percent off, enough to flip a thin verdict."""
    best = (float(_relative_margin(z1, z2, c, v, *gains)), z1, z2)
    for width in (1.0, 0.1, 0.01, 0.001):
        d = 10 ** np.linspace(-width, width, 41)
        Z1, Z2 = np.meshgrid(best[1] * d, best[2] * d, indexing="ij")
        M = _relative_margin(Z1, Z2, c, v, *gains)
        k = np.unravel_index(int(np.nanargmax(M)), M.shape)
        if M[k] > best[0]:
            best = (float(M[k]), float(Z1[k]), float(Z2[k]))
    return best[1], best[2]


def synthesize(c: Constants, v_at, eta_a1: float, eta_a2: float, margin: float = 1.1) -> dict:
    """Smallest gains (eta_c2, eta_a2, k_theta, q) that satisfy `eq:conditions1` for the
    run's constants, each ``margin`` times its bound (the constants move when the gains do).

    ``v_at(eta_c2)`` gives the varthetas; vartheta_2 and vartheta_7 are affine in eta_c2
    (the others do not depend on it), so for fixed zeta_1, zeta_2 the eta_c2 condition
    solves in closed form: ``eta_c2 (2c - zeta_2 b_7 W - 2 zeta_1 b_2) > zeta_2 a_7 W +
    eta_a1 + 2 (vartheta_1 + vartheta_3 Z)``. The free constants are chosen on a log grid
    to minimize the geometric mean of (eta_c2, eta_a2, k_theta). A condition whose bound is
    not positive holds for every positive gain; that gain keeps its value ``eta_a2``.
    The conditions are sufficient and conservative; they may demand gains no run can use,
    which :func:`self_consistent_equilibrium` and the re-run show.
    """
    W, Z, y, cb = c.W_bar, c.Z_bar, c.y_lower, c.c_lower
    if not (y > 0 and cb > 0):
        return {"feasible": False, "reason": "a rank condition is not positive on the run"}
    v0, v1_ = v_at(0.0), v_at(1.0)
    a7, b7 = v0.v7, v1_.v7 - v0.v7
    b2 = v1_.v2 - v0.v2
    best = None
    grid = np.logspace(-10, 3, 66)
    for z1 in grid:
        for z2 in grid:
            den = 2 * cb - z2 * b7 * W - 2 * z1 * b2
            if den <= 0:
                continue
            eta_c2 = margin * (z2 * a7 * W + eta_a1 + 2 * (v0.v1 + v0.v3 * Z)) / den
            v7 = a7 + b7 * eta_c2
            bound_a2 = -eta_a1 / 2 + v7 * W * (2 * z2 + 1) / (2 * z2)
            a2 = margin * bound_a2 if bound_a2 > 0 else eta_a2
            k_theta = margin * (b2 * eta_c2 + z1 * v0.v3 * Z) / (y * z1)
            score = np.log(eta_c2) + np.log(max(a2, 1e-300)) + np.log(k_theta)
            if best is None or score < best[0]:
                best = (score, dict(eta_c2=eta_c2, eta_a2=a2, k_theta=k_theta, zeta_1=float(z1), zeta_2=float(z2),
                                    eta_a2_bound=bound_a2))
    if best is None:
        return {"feasible": False, "reason": "for every zeta_1, zeta_2 on the grid the eta_c2 condition cannot "
                                             "hold: its right-hand side grows faster with eta_c2 than eta_c2 (c is too small)"}
    return {"feasible": True, **best[1], "q_min": margin * v0.v1 if v0.v1 > 0 else 0.0, "margin": margin}


def largest_actor_fraction(c: Constants, v_at) -> dict:
    """An upper bound on the actor fraction ``alpha = eta_a1 / (eta_a1 + eta_a2)`` that
    gains satisfying `eq:conditions1` can have, for every eta_a1 > 0 and zeta_1 > 0.

    With ``vartheta_7 = a_7 + b_7 eta_c2``, ``vartheta_2 = b_2 eta_c2`` and ``k = b_7 W``,
    the eta_c2 condition gives ``eta_c2 > eta_a1 / (2c - zeta_2 k - 2 zeta_1 b_2) >=
    eta_a1 / (2c - zeta_2 k)`` (every dropped term is positive), so the eta_a2 condition
    needs ``eta_a2 > eta_a1 (X(zeta_2) - 1/2)`` with ``X = k (1 + 1/(2 zeta_2)) / (2c -
    zeta_2 k)``. Hence ``alpha < 1 / (1/2 + min X)`` when ``min X > 1/2`` (else 1), the
    minimum over ``0 < zeta_2 < 2c/k`` taken on a dense log grid.

    It says what the conditions cost: the leakage ratio ``eta_a2 / eta_a1`` they force is at
    least ``1/alpha - 1``, and :func:`self_consistent_equilibrium` says what the laws then
    settle to in the linearization (stable for every ``alpha`` in (0, 2), but with a slowest
    mode and weights that scale with ``alpha``).
    """
    k = (v_at(1.0).v7 - v_at(0.0).v7) * c.W_bar
    cb = c.c_lower
    if k <= 0:
        return {"alpha": 1.0, "X_min": 0.0, "zeta_2": None}
    z2 = np.logspace(-12, np.log10(2 * cb / k), 200001)[:-1]
    X = k * (1 + 1 / (2 * z2)) / (2 * cb - z2 * k)
    i = int(np.argmin(X))
    alpha = 1.0 if X[i] <= 0.5 else float(1 / (0.5 + X[i]))
    return {"alpha": alpha, "X_min": float(X[i]), "zeta_2": float(z2[i]), "ratio_c_to_b7W": float(cb / k)}


def self_consistent_equilibrium(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, alpha: float) -> dict:
    """Where the paper's laws settle in the linearization when the leakage holds the actor
    at ``Wa = alpha Wc``: the critic then converges to the value of the policy it evaluates,
    ``u = -alpha R^-1 B' P x``, so ``P`` solves ``A_cl' P + P A_cl + Q + alpha^2 P B R^-1 B' P
    = 0`` with ``A_cl = A - alpha B R^-1 B' P``, which is the ARE with ``R / (2 alpha -
    alpha^2)``. By Lyapunov's theorem on that identity, ``A_cl`` is Hurwitz for every
    ``alpha`` in (0, 2) when the ARE has its stabilizing solution (the ``G_sigma`` terms of
    `eq:actorupdate` are left out). The ARE is solved by SciPy's ``solve_continuous_are``,
    the routine python-control's ``lqr`` calls without slycot: ``alpha`` changes with every
    run, so this is not a baseline to keep (:func:`cladp_verify.lqr.lqr`)."""
    from scipy.linalg import solve_continuous_are
    if not 0 < alpha < 2:
        return {"alpha": alpha, "stabilizing": None, "note": "alpha outside (0, 2)"}
    # with s = 2 alpha - alpha^2, Pi = s P solves the ARE with (s Q, R): well scaled for small alpha
    s = 2 * alpha - alpha ** 2
    R = np.asarray(R, float)
    Pi = solve_continuous_are(np.asarray(A, float), np.asarray(B, float), s * np.asarray(Q, float), R)
    P = Pi / s
    A_cl = A - B @ np.linalg.solve(R, B.T @ Pi) / (2 - alpha)
    resid = A_cl.T @ Pi + Pi @ A_cl + s * Q + alpha ** 2 / s * Pi @ B @ np.linalg.solve(R, B.T) @ Pi
    eig = np.linalg.eigvals(A_cl)
    slowest = float(np.max(eig.real))
    return {"alpha": alpha, "stabilizing": bool(slowest < 0), "slowest_eigenvalue": slowest,
            "time_constant": (1 / -slowest) if slowest < 0 else None, "P_norm": float(np.linalg.norm(P, 2)),
            "identity_residual": float(np.linalg.norm(resid) / max(float(np.linalg.norm(Pi) * np.linalg.norm(A)), 1e-300)),
            "note": "the self-consistent equilibrium of the linearization (G_sigma terms left out)"}


def analytic_value(scn: Scenario):
    """The scenario's analytic ``V*`` (``reference.value``) as a SymPy expression."""
    from .expressions import parse
    value = scn.config.reference.value
    assert value is not None                # the schema requires it for source = "analytic"
    return parse(value, {**scn.symbols, **scn.definitions}, str(scn.path), "reference.value")


def quadratic_form(scn: Scenario, ref: Reference):
    """``P`` (exact rationals, ``fractions.Fraction``) with ``V*(x) = x'Px`` when the
    reference's value function is a quadratic form (an analytic ``reference.value``, or the
    weights on a basis of quadratic monomials, every float its exact rational), else None."""
    from fractions import Fraction

    import sympy as sp

    from .arithmetic import exact, rational
    syms = list(scn.model.symbols)
    if ref.source == "analytic":
        V = exact(analytic_value(scn))
    else:
        V = sum((rational(w) * b for w, b in zip(ref.critic_weights, exact(scn.model.basis))), sp.Integer(0))
    try:
        poly = sp.Poly(sp.expand(V), *syms)
    except sp.PolynomialError:
        return None
    if poly.is_zero or any(sum(m) != 2 for m in poly.monoms()) or not all(c.is_Rational for c in poly.coeffs()):
        return None
    n = len(syms)
    P = [[Fraction(0)] * n for _ in range(n)]
    for m, coef in zip(poly.monoms(), poly.coeffs()):
        i, j = [k for k, e in enumerate(m) for _ in range(e)]
        q = Fraction(int(coef.p), int(coef.q))
        if i == j:
            P[i][i] += q
        else:
            P[i][j] += q / 2
            P[j][i] += q / 2
    return P


def eigenvalue_bracket(P) -> tuple[float, float] | None:
    """Proven ``[lo, hi]`` with ``lo <= lambda_min(P)`` and ``lambda_max(P) <= hi`` for a
    symmetric matrix of exact rationals: floating-point eigenvalues moved outward until
    ``P - lo I`` and ``hi I - P`` are positive definite by exact LDL' pivots."""
    from fractions import Fraction

    from .arithmetic import positive_definite_exactly
    n = len(P)
    lam = np.linalg.eigvalsh(np.array([[float(v) for v in row] for row in P]))
    scale = max(abs(float(lam[0])), abs(float(lam[-1])), 1e-300)

    def shifted(t: Fraction, sign: int):
        return [[sign * (P[i][j] - (t if i == j else 0)) for j in range(n)] for i in range(n)]
    for pad in (1e-12, 1e-9, 1e-6):
        lo, hi = Fraction(float(lam[0]) - pad * scale), Fraction(float(lam[-1]) + pad * scale)
        if positive_definite_exactly(shifted(lo, 1)) and positive_definite_exactly(shifted(hi, -1)):
            return float(lo), float(hi)
    return None


def class_k_ratio(scn: Scenario, c: Constants, ref: Reference, X: np.ndarray) -> tuple[float, dict]:
    """``sqrt(v_bar / v_lower)`` for quadratic class-K bounds ``v ||Z||^2`` of `eq:VL`,
    ``V_L = V* + 1/2 Wc~' Gamma^-1 Wc~ + 1/2 ||Wa~||^2 + V_0``: ``V*`` between ``a ||x||^2``
    and ``b ||x||^2`` (proven by :func:`eigenvalue_bracket` when ``V*`` is a quadratic form,
    on all of R^n; else over the samples of chi, an estimate), ``Gamma`` between
    ``Gamma_lower`` (computed from the run) and ``Gamma_bar`` (`eq:Gammabound`), ``V_0`` of
    `eq:V0` with ``Gamma_theta``."""
    P = quadratic_form(scn, ref)
    bracket = eigenvalue_bracket(P) if P is not None else None
    if bracket is not None:
        v_lo, v_hi = bracket
        kind, how = COMPUTED, ("V*/||x||^2 between the eigenvalues of the quadratic form V* = x'Px (proven: exact LDL' "
                               "pivots); Gamma's bounds from eq:Gammabound and the run's Gamma_lower (computed)")
    else:
        V, _ = reference_mod.value(scn, ref, X)
        nx2 = np.sum(X * X, axis=1)
        keep = nx2 > 1e-12
        ratio_v = V[keep] / nx2[keep]
        v_lo, v_hi = float(ratio_v.min()), float(ratio_v.max())
        kind, how = ESTIMATED, "V*/||x||^2 over the samples of chi; Gamma's bounds from eq:Gammabound and the run"
    lam_t = np.linalg.eigvalsh(scn.gains.Gamma_theta)
    lower = [v_lo, 1 / (2 * scn.gains.Gamma_bar), 0.5, 1 / (2 * lam_t[-1])]
    upper = [v_hi, 1 / (2 * c.Gamma_lower), 0.5, 1 / (2 * lam_t[0])]
    a, b = min(lower), max(upper)
    return (float(np.sqrt(b / a)) if a > 0 else float("inf"),
            {"v_lower": a, "v_bar": b, "V_star_over_x2": [lower[0], upper[0]], "kind": kind, "how": how})


# which constants each vartheta is made of: a vartheta is as good as the worst of them
VARTHETA_USES = {"v1": ("L_f", "eps_prime", "Gamma_lower"), "v2": ("W_bar", "Gamma_lower"),
                 "v3": ("L_Y", "W_bar", "sup_dsigma", "Gamma_lower"), "v4": ("samples",),
                 "v5": ("samples", "eps_prime", "L_f", "Gamma_lower"), "v6": ("samples", "W_bar", "sup_G_sigma"),
                 "v7": ("sup_G_sigma", "Gamma_lower")}
CONDITIONS_USE = ("q_lower", "y_lower", "c_lower", "Z_bar", "W_bar")
# vartheta_4 .. vartheta_6 when eps_terms_proven: from proven suprema, no sampled term
PROVEN_EPS_USES = {"v4": ("sup_G", "eps_prime"),
                   "v5": ("sup_G", "eps_prime", "W_bar", "sup_dsigma", "L_f", "Gamma_lower"),
                   "v6": ("W_bar", "sup_G_sigma", "sup_G", "eps_prime", "sup_dsigma")}


def vartheta_uses(c: Constants) -> dict[str, tuple]:
    """Which constants each vartheta is made of, for these constants (:data:`VARTHETA_USES`,
    with :data:`PROVEN_EPS_USES` when :func:`eps_terms_proven`)."""
    return {**VARTHETA_USES, **(PROVEN_EPS_USES if eps_terms_proven(c) else {})}


def verdict(gc: dict, c: Constants) -> dict:
    """What the verdict of `eq:conditions1` is worth: ``proven`` only when every constant
    it uses is proven (or exact); otherwise it names the computed and estimated ones."""
    kinds = {k: v.kind for k, v in c.kinds.items()}
    kinds["samples"] = ESTIMATED
    uses_now = vartheta_uses(c)
    used = set(CONDITIONS_USE) | {u for uses in uses_now.values() for u in uses}
    estimated = sorted(k for k in used if kinds.get(k) == ESTIMATED and k != "samples")
    computed = sorted(k for k in used if kinds.get(k) == COMPUTED)
    sampled_varthetas = sorted(k for k, uses in uses_now.items() if "samples" in uses)
    if gc["feasible"]:
        words = ("satisfied, with estimated constants: an estimate, not a proof" if estimated or sampled_varthetas
                 else "satisfied, with proven bounds on chi and the run's computed constants")
    else:
        words = "not satisfied (the conditions are sufficient, not necessary: this does not say the controller fails)"
    return {"verdict": words, "kind": ESTIMATED if (estimated or sampled_varthetas) else COMPUTED,
            "estimated": estimated + [f"vartheta_{k[1:]} (sampled terms)" for k in sampled_varthetas],
            "computed": computed, "proven": sorted(k for k in used if kinds.get(k) == PROVEN)}
