"""What the verification engine found, as typed records, and one description of them.

:class:`Verification` is the ``verification`` part of ``results.json``; each of its parts
is a record below with the same keys as the JSON (``docs/results-format.md`` lists them).
Deeper detail that nothing reads back field by field (the LMI's ``P``, a bound's boxes, the
self-consistent equilibrium) stays a plain dict.

:func:`describe` turns a :class:`Verification` into sections of :class:`Row` (label, value,
kind, limit, note); the terminal (``cladp-verify verify``) and the HTML report both render
these rows, so both say the same thing in the same words. A row's ``kind`` is how strong
its value is, in the engine's words: ``proven`` (an interval bound), ``certified`` (a
certificate checked numerically), ``computed`` (exact for the run, at its recorded
instants) or ``estimated`` (from samples).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .records import optional

# ---- the records ---------------------------------------------------------------------


@dataclass
class RankSummary:
    """A rank condition over time (`eq:RankCond`, `eq:PEFreeCond`)."""

    infimum_after_warmup: float | None = None
    warmup: float = 0.0
    first_positive_time: float | None = None
    final: float | None = None
    positive_throughout_after_warmup: bool = False


@dataclass
class RankConditions:
    history: RankSummary = field(default_factory=RankSummary)
    extrapolation: RankSummary = field(default_factory=RankSummary)
    kind: str = ""


@dataclass
class ChiSummary:
    """The compact set chi (a ball or a box) and whether it holds what the theorem needs."""

    kind: str = "ball"
    radius: float | None = optional()
    source: str | None = optional()
    lower: list[float] | None = optional()
    upper: list[float] | None = optional()
    samples: int = 0
    contains_trajectory: bool = False
    contains_points: bool = False
    contains_Z_bar_ball: bool = False
    large_enough: bool = False
    verdict: str | None = optional()


@dataclass
class ConstantKind:
    """How one constant was obtained: ``kind`` is proven, computed or estimated."""

    kind: str
    how: str
    sampled: float | None = optional()
    bound: dict | None = optional()


@dataclass
class Constants:
    """The constants of the analysis (names as in the paper), with how each was obtained."""

    L_f: float
    L_Y: float
    sup_dsigma: float
    sup_G_sigma: float
    eps_bar: float
    eps_prime: float
    W_bar: float
    Gamma_lower: float
    nu: float
    y_lower: float
    c_lower: float
    q_lower: float
    Z_bar: float
    samples: int
    notes: list[str]
    sup_G: float = float("nan")        # sup ||g R^-1 g'|| on chi (older results files have none)
    kinds: dict[str, ConstantKind] = field(default_factory=dict)   # name -> how it was obtained
    run_infima: dict[str, float] = field(default_factory=dict)      # c, y, Gamma_lower over the whole run


CONSTANT_NAMES = ("L_f", "L_Y", "sup_dsigma", "sup_G_sigma", "sup_G", "eps_bar", "eps_prime", "W_bar", "Gamma_lower", "nu",
                  "y_lower", "c_lower", "q_lower", "Z_bar")


@dataclass
class Varthetas:
    """vartheta_1 ... vartheta_7 of the stability analysis; ``kinds`` says what each is made of."""

    v1: float
    v2: float
    v3: float
    v4: float
    v5: float
    v6: float
    v7: float
    kinds: dict[str, str] = field(default_factory=dict)


@dataclass
class Margin:
    """One condition of `eq:conditions1`: ``value`` must exceed ``bound``."""

    value: float
    bound: float
    margin: float


@dataclass
class ClassK:
    """The quadratic class-K bounds of `eq:VLBound` on chi."""

    v_lower: float
    v_bar: float
    V_star_over_x2: list[float]
    kind: str
    how: str


@dataclass
class ConditionsVerdict:
    """What the verdict of `eq:conditions1` is worth, and which constants it rests on."""

    verdict: str
    kind: str
    estimated: list[str] = field(default_factory=list)
    computed: list[str] = field(default_factory=list)
    proven: list[str] = field(default_factory=list)


@dataclass
class GainConditions:
    """The sufficient gain conditions `eq:conditions1`, the free constants zeta_1 and
    zeta_2, and (when they hold) the radius of `eq:VLdot` and the ultimate bound."""

    zeta_1: float | None = None
    zeta_2: float | None = None
    feasible: bool = False
    margins: dict[str, Margin] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    status: str | None = optional()
    solver_found_start: bool | None = optional()
    iota_terms: dict[str, float] | None = optional()
    iota: float | None = optional()
    kappa: float | None = optional()
    radius: float | None = optional()
    radius_note: str | None = optional()
    class_k_ratio: float | None = optional()
    ultimate_bound: float | None = optional()
    ultimate_bound_note: str | None = optional()
    class_k: ClassK | None = optional()
    verdict: ConditionsVerdict | None = optional()


@dataclass
class ObservedZ:
    """``||Z(t)||`` over the run: at the start, its largest, its largest over the last 10 %."""

    initial: float
    max: float
    tail_max: float


@dataclass
class LMICertificate:
    """The largest decay rate ``alpha`` an LMI certifies for a linear closed loop."""

    alpha: float | None = None
    certified: bool = False
    P: list | None = optional()
    eigenvalue_bound: float | None = None


@dataclass
class DecayProof:
    """The learned policy's decay rate proven on the exact linearization of the scenario's
    model with the true parameters (``alpha``, ``A``, ``P``, ``how``), or why not (``note``)."""

    alpha: float | None = optional()
    A: list | None = optional()
    P: list | None = optional()
    how: str | None = optional()
    note: str | None = optional()


@dataclass
class DecayRate:
    """The local certificate: decay rates of the learned policy and of LQR on the
    linearization at the origin; only ``note`` when there is no linearization."""

    linearization: str | None = None
    A: list | None = optional()
    B: list | None = optional()
    K_reference: list | None = optional()
    K_learned: list | None = optional()
    learned: LMICertificate | None = optional()
    lqr: LMICertificate | None = optional()
    ratio_to_lqr: float | None = None
    kind: str | None = optional()
    note: str | None = optional()
    proof: DecayProof | None = optional()


@dataclass
class Attainability:
    """What `eq:conditions1` cost: the largest actor fraction any gains meeting them allow."""

    alpha_upper_bound: float
    ratio_c_to_b7W: float | None
    eta_a2_over_eta_a1_at_least: float
    kind: str
    note: str
    equilibrium_at_bound: dict | None = optional()
    P_star_norm: float | None = optional()
    verdict: str | None = optional()


@dataclass
class RegionCertificate:
    """The region of attraction proven by interval branch and bound (or why not)."""

    certified: bool = False
    level: float = 0.0
    kind: str = "not certified"       # "certified" when the branch and bound closed
    r_min: float | None = optional()
    boxes: int | None = optional()
    x0_inside: bool | None = optional()
    dynamics: str | None = optional()
    how: str | None = optional()
    note: str | None = optional()
    time_limit: float | None = optional()


@dataclass
class RegionOfAttraction:
    """The sampled region-of-attraction estimate ``{V_hat <= level}`` and its certificate."""

    level: float
    radius: float
    x0_inside: bool
    V_hat_x0: float
    samples: int
    violations: int
    dynamics: str
    kind: str
    how: str
    certificate: RegionCertificate | None = None


@dataclass
class Optimality:
    """Policy and value errors against the reference over the samples of chi."""

    sup_policy_error: float
    sup_policy_error_relative: float
    sup_value_error: float
    sup_value_error_relative: float
    realised_cost: float
    reference_value_x0: float
    V_hat_x0: float
    reference: str
    note: str
    kind: str


@dataclass
class Verification:
    """What the verification engine found (:mod:`cladp_verify.verify`); ``skipped`` says
    why nothing was checked (then every part is None)."""

    samples_note: str = ""
    skipped: str | None = None
    rank_conditions: RankConditions | None = None
    chi: ChiSummary | None = None
    constants: Constants | None = None
    varthetas: Varthetas | None = None
    gain_conditions: GainConditions | None = None
    observed_Z: ObservedZ | None = None
    decay_rate: DecayRate | None = None
    attainability: Attainability | None = None
    region_of_attraction: RegionOfAttraction | None = None
    optimality: Optimality | None = None
    # the region-of-attraction certificate for a separate checker (certificate_format):
    # written by Results.save as verification/region_of_attraction.json, not in results.json
    certificate_file: dict | None = field(default=None, metadata={"json": False})


# ---- one description, for the terminal and the HTML report ---------------------------


@dataclass
class Row:
    """One line of the description: what (``label``), its ``value``, how strong it is
    (``kind``, the engine's own words), what it must satisfy (``limit``) and a ``note``;
    ``ok`` is set where the row is a check (True: it holds)."""

    label: str
    value: str = ""
    kind: str = ""
    limit: str = ""
    note: str = ""
    ok: bool | None = None


@dataclass
class Section:
    """A group of rows: ``id`` names its table in the HTML report."""

    id: str
    title: str
    rows: list[Row] = field(default_factory=list)
    note: str = ""


def num(v) -> str:
    """A number as both renderings print it: 4 significant digits, ``n/a`` for None."""
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, (int, float)):
        return f"{v:.4g}"
    if isinstance(v, list) and all(isinstance(x, (int, float)) for x in v):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return str(v)


def describe(v: Verification | None) -> list[Section]:
    """The verification as sections of rows; empty when it was not run or was skipped."""
    if v is None or v.skipped or v.rank_conditions is None:
        return []
    parts = (_chi(v.chi), _rank(v.rank_conditions), _conditions(v.gain_conditions, v.observed_Z, v.attainability),
             _constants(v.constants, v.varthetas), _certificates(v.decay_rate, v.region_of_attraction, v.optimality))
    return [s for s in parts if s is not None]


def _chi(chi: ChiSummary | None) -> Section | None:
    if chi is None:
        return None
    shape = chi.kind + (f" of radius {num(chi.radius)}" if chi.radius else "")
    return Section("verification-chi", "the compact set chi", [
        Row("chi", shape, note=f"{chi.samples} samples" + (f"; {chi.source}" if chi.source else "")),
        Row("what the theorem needs of chi", chi.verdict or "chi holds the trajectory, the extrapolation points and "
            "the ball of radius Z_bar", ok=chi.large_enough)])


def _rank(rc: RankConditions) -> Section:
    rows = []
    for r, label in ((rc.history, "lambda_min(sum_j Yj'Yj) (eq:RankCond)"),
                     (rc.extrapolation, "lambda_min(sum_i w_i w_i'/rho_i)/N (eq:PEFreeCond)")):
        rows.append(Row(label, num(r.infimum_after_warmup), rc.kind, "> 0",
                        f"infimum after {num(r.warmup)} s; first positive at t = {num(r.first_positive_time)} s; "
                        f"final {num(r.final)}", ok=r.positive_throughout_after_warmup))
    return Section("verification-rank", "rank conditions", rows)


def _conditions(gc: GainConditions | None, Z: ObservedZ | None, att: Attainability | None) -> Section | None:
    if gc is None:
        return None
    rows = [Row(name, num(m.value), limit=f"> {num(m.bound)}", note=f"margin {num(m.margin)}", ok=m.margin > 0)
            for name, m in gc.margins.items()]
    verdict = gc.verdict
    note = (f"estimated: {', '.join(verdict.estimated)}; computed: {', '.join(verdict.computed)}; proven: "
            f"{', '.join(verdict.proven) or 'none'}" if verdict and verdict.estimated else "")
    if gc.zeta_1:
        note += ("; " if note else "") + f"zeta_1 = {num(gc.zeta_1)}, zeta_2 = {num(gc.zeta_2)}"
    rows.append(Row("verdict", verdict.verdict if verdict else ("feasible" if gc.feasible else "not satisfied"),
                    verdict.kind if verdict else "", note=note, ok=gc.feasible))
    if gc.radius is not None:
        rows.append(Row("dV_L/dt < 0 outside ||Z|| = sqrt(iota/kappa)", num(gc.radius),
                        note=f"iota = {num(gc.iota)}, kappa = {num(gc.kappa)}"))
        ratio_kind = gc.class_k.kind if gc.class_k is not None else "estimated"
        bound_kind = "estimated" if "estimated" in (ratio_kind, verdict.kind if verdict else "estimated") else "computed"
        rows.append(Row("ultimate bound on ||Z||", num(gc.ultimate_bound), bound_kind,
                        note=f"class-K ratio {num(gc.class_k_ratio)}, {ratio_kind}"
                             + (f" ({gc.class_k.how})" if gc.class_k is not None else "")))
    if Z is not None:
        rows.append(Row("observed ||Z||", num(Z.max), note=f"start {num(Z.initial)}, max {num(Z.max)}, last 10 % max "
                        f"{num(Z.tail_max)}"))
    rows += [Row("note", n) for n in gc.notes]
    if att is not None and att.alpha_upper_bound is not None:
        rows.append(Row("attainability", f"alpha < {num(att.alpha_upper_bound)}", att.kind,
                        note="gains that meet these conditions leave the actor at most this fraction of the critic "
                             "(the leakage eta_a1/(eta_a1 + eta_a2), bounded over every eta_a1 and zeta_1)"
                             + (f"; {att.verdict}" if att.verdict else "")))
    return Section("verification-conditions", "gain conditions (eq:conditions1)", rows,
                   "The conditions are sufficient and conservative.")


def _constants(c: Constants | None, th: Varthetas | None) -> Section | None:
    if c is None:
        return None
    rows = []
    for name in CONSTANT_NAMES:
        k = c.kinds.get(name)
        sampled = f"sampled {num(k.sampled)}; " if k is not None and k.sampled is not None else ""
        rows.append(Row(name, num(getattr(c, name)), k.kind if k else "", note=sampled + (k.how if k else "")))
    if th is not None:
        rows += [Row(f"vartheta_{i}", num(getattr(th, f"v{i}")), th.kinds.get(f"v{i}", "")) for i in range(1, 8)]
    runs = c.run_infima
    if runs:
        rows.append(Row("over the whole run (the theorem from t = 0)",
                        f"c = {num(runs.get('c_lower'))}, y = {num(runs.get('y_lower'))}, "
                        f"Gamma_lower = {num(runs.get('Gamma_lower'))}",
                        note="the conditions apply the theorem from t = warmup on, with the state at that time"))
    rows += [Row("note", n) for n in c.notes]
    return Section("verification-constants", "constants", rows)


def _certificates(d: DecayRate | None, roa: RegionOfAttraction | None, o: Optimality | None) -> Section:
    rows = []
    if d is not None and d.learned is not None and d.lqr is not None:
        rows.append(Row("decay rate, learned policy (LMI, checked by eigenvalues)", num(d.learned.alpha), d.kind or "",
                        note=f"the LMI solve {'found' if d.learned.certified else 'found no'} P; eigenvalue "
                        f"check {num(d.learned.eigenvalue_bound)}"))
        rows.append(Row("decay rate, LQR", num(d.lqr.alpha), d.kind or "", note=f"ratio {num(d.ratio_to_lqr)}"))
        if d.proof is not None:
            rows.append(Row("decay rate, learned policy, on the model's exact linearization",
                            num(d.proof.alpha) if d.proof.alpha is not None else "not proven",
                            "proven" if d.proof.alpha is not None else "", note=d.proof.how or d.proof.note or ""))
    elif d is not None:
        rows.append(Row("decay rate", d.note or "n/a"))
    if roa is not None:
        inside = "inside" if roa.x0_inside else "OUTSIDE"
        rows.append(Row(f"region of attraction, estimated from samples ({roa.dynamics})", f"V_hat <= {num(roa.level)}",
                        roa.kind, note=f"radius {num(roa.radius)}; x(0) {inside} (V_hat(x0) = {num(roa.V_hat_x0)})",
                        ok=roa.x0_inside))
        cert = roa.certificate
        if cert is not None:
            value = ("not certified" if not cert.certified else f"V_hat <= {num(cert.level)}, but the origin"
                     if not cert.r_min else f"V_hat <= {num(cert.level)} minus the ball ||x|| < {num(cert.r_min)}")
            note = (f"x(0) {'inside' if cert.x0_inside else 'OUTSIDE'}; {cert.how}" + (f"; {cert.note}" if cert.note
                                                                                      else "")
                    if cert.certified else cert.note or "the branch and bound did not close")
            rows.append(Row(f"region of attraction, certified ({cert.dynamics or ''})", value, cert.kind, note=note,
                            ok=bool(cert.x0_inside) if cert.certified else None))
    if o is not None:
        rows += [Row("sup |u_hat - u*| over chi", num(o.sup_policy_error), o.kind,
                     note=f"{num(o.sup_policy_error_relative)} relative"),
                 Row("sup |V_hat - V*| over chi", num(o.sup_value_error), o.kind,
                     note=f"{num(o.sup_value_error_relative)} relative"),
                 Row("realised cost J(x0) over the run vs V*(x0)",
                     f"{num(o.realised_cost)} vs {num(o.reference_value_x0)}", note=o.note)]
    return Section("verification-certificates", "certificates", rows)
