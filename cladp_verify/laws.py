"""The controller laws: every value of ``controller.algorithm`` is one :class:`Law` here.

A law declares what it is and what it needs, not how it runs: its update equations (the
paper's labels), its NumPy implementation as a ``"module:Class"`` string (a
:class:`~cladp_verify.controller.Controller` subclass, imported only when a run builds it,
by :mod:`cladp_verify.controllers`), the compiled kernel it runs in (or None: NumPy only),
the gains it takes besides :class:`~cladp_verify.controller.Gains`, and what the scenario
must provide. The schema reads its choices from here, the controller factory builds from
here, and the verification and ``tune`` ask :attr:`Law.conditions`; this module imports
nothing of a run, so that a scenario can be validated without one.

A package registers its own law with an entry point of the group ``cladp_verify.laws``
whose name is the law's name and whose object is a :class:`Law`, for instance in its
``pyproject.toml``::

    [project.entry-points."cladp_verify.laws"]
    cl-unweighted = "mypkg.laws:LAW"

The variants ``controller.laws`` and ``controller.actor`` of the concurrent-learning laws
are :data:`VARIANTS`: each says which flag of the kernel's ``cv_ctx`` it sets.
"""
from __future__ import annotations

import difflib
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from .errors import InputError

GROUP = "cladp_verify.laws"
KEY = "controller.algorithm"

#: What a law may need from the scenario (:attr:`Law.needs`), with the words of the refusal.
NEEDS = {"probing": "a probing signal (a [probing] table)",
         "exact-derivatives": 'the FMU\'s derivatives (controller.derivatives = "exact")',
         "model-exchange": 'a Model Exchange plant (plant.kind = "ME")'}


@dataclass(frozen=True)
class Law:
    """One controller law, the value ``name`` of ``controller.algorithm``.

    ``controller`` is the NumPy implementation, ``"module:Class"`` of a ``Controller``
    subclass built as ``Class(model, Q, R, gains, points, history, laws, actor, probe=...,
    learning=..., **options, **{gain: value for each of gains})``. ``kernel`` names the
    compiled kernel that computes exactly this law (``"cl"``: ``templates/kernel.c`` with
    the flags of :data:`VARIANTS`, built-in laws only), None when it runs in NumPy only (a
    run that asks for the kernel then says so in its warnings). ``gains`` are keys of ``[gains]`` passed to the constructor
    by name; ``needs`` keys of :data:`NEEDS`; ``variants`` the keys of :data:`VARIANTS`
    (``laws``, ``actor``) the law reads. ``conditions``: the sufficient conditions
    `eq:conditions1` of the verification and ``tune`` are derived for it. ``frozen``: it
    runs as a frozen policy (``controller.learning = false``).
    """

    name: str
    summary: str
    equations: tuple[str, ...]
    controller: str
    kernel: str | None = None
    gains: tuple[str, ...] = ()
    options: Mapping[str, Any] = field(default_factory=dict)
    needs: tuple[str, ...] = ()
    variants: tuple[str, ...] = ()
    conditions: bool = False
    frozen: bool = False
    origin: str = "cladp_verify"


@dataclass(frozen=True)
class Variant:
    """One value of ``controller.laws`` or ``controller.actor``: its equations and the
    value ``flag`` it gives the kernel's ``cv_ctx`` field (:data:`KERNEL_FLAGS`).
    ``centred``: the history stack pairs the Savitzky-Golay derivative with the state and
    input at the window's centre, as the published code's identifier does (its SysID block),
    instead of filtering the input as the loop held it (:func:`cladp_verify.identifier.window`)."""

    name: str
    summary: str
    equations: tuple[str, ...]
    flag: int
    centred: bool = False


BUILTIN: dict[str, Law] = {law.name: law for law in (
    Law("cl", "the paper's concurrent-learning actor-critic: the critic learns from the Bellman errors at the "
        "trajectory and at the extrapolation points",
        ("eq:observer", "eq:ThetaUpdate", "eq:delta3", "eq:deltai1", "eq:criticupdate", "eq:actorupdate", "eq:Vu"),
        "cladp_verify.controller:Controller", kernel="cl", variants=("laws", "actor"), conditions=True, frozen=True),
    Law("pe-actor-critic", "the persistence-of-excitation baseline of Vamvoudakis and Lewis (2010) with its "
        "published actor law: the critic learns from the trajectory only (it needs the probing signal to excite it)",
        ("eq:observer", "eq:ThetaUpdate", "Vamvoudakis-Lewis critic and actor laws"),
        "cladp_verify.baseline:PEActorCritic", gains=("f1", "f2"), options={"published": True}, variants=("laws",)),
    Law("pe-actor-critic-simplified", "that baseline with the simplified tuning term F2 (W2 - W1)",
        ("eq:observer", "eq:ThetaUpdate", "Vamvoudakis-Lewis critic law, simplified actor law"),
        "cladp_verify.baseline:PEActorCritic", gains=("f1", "f2"), options={"published": False}, variants=("laws",)),
)}

VARIANTS: dict[str, dict[str, Variant]] = {
    "laws": {v.name: v for v in (
        Variant("paper", "the paper's identifier and gain laws", ("eq:ThetaUpdate", "eq:criticupdate"), 1),
        Variant("published-code", "the published code's variants (theta's sum divided by M, the Gamma law "
                "normalized by rho^2, the Savitzky-Golay derivative paired with the state and input at the window's "
                "centre)", ("eq:ThetaUpdate", "eq:criticupdate"), 0, centred=True))},
    "actor": {v.name: v for v in (
        Variant("full", "eq:actorupdate", ("eq:actorupdate",), 1),
        Variant("reduced", "the reduced Wa_dot = eta_a1 (Wc - Wa) of the published robot code", (), 0))}}

#: The ``cv_ctx`` field of ``templates/kernel.c`` each variant key sets.
KERNEL_FLAGS = {"laws": "paper", "actor": "full_actor"}


def variant_names(key: str) -> tuple[str, ...]:
    """The values of ``controller.<key>``, for the schema."""
    return tuple(VARIANTS[key])


def kernel_flags(laws: str, actor: str) -> dict[str, int]:
    """The kernel's ``cv_ctx`` flags for the variants ``laws`` and ``actor``."""
    return {KERNEL_FLAGS["laws"]: VARIANTS["laws"][laws].flag, KERNEL_FLAGS["actor"]: VARIANTS["actor"][actor].flag}


_DISCOVERED: dict[tuple[str, ...], dict[str, metadata.EntryPoint]] = {}


def registered() -> dict[str, metadata.EntryPoint]:
    """The entry points of :data:`GROUP` on the current ``sys.path`` (read again when it
    changes), by name; a name that is a built-in law's is not among them."""
    path = tuple(sys.path)
    if path not in _DISCOVERED:
        found: dict[str, metadata.EntryPoint] = {}
        for ep in metadata.entry_points(group=GROUP):
            found.setdefault(ep.name, ep)
        _DISCOVERED[path] = {name: ep for name, ep in found.items() if name not in BUILTIN}
    return _DISCOVERED[path]


def names() -> tuple[str, ...]:
    """Every law a scenario can name: the built-in ones, then the registered ones."""
    return (*BUILTIN, *sorted(registered()))


def get(name: str) -> Law:
    """The law ``name``; a registered one is loaded from its entry point and checked.
    Raises :class:`InputError` (key ``controller.algorithm``) for an unknown name or an
    entry point that does not give a well-formed :class:`Law` of that name."""
    if name in BUILTIN:
        return BUILTIN[name]
    ep = registered().get(name)
    if ep is None:
        near = difflib.get_close_matches(name, names(), n=1)
        raise InputError(f"unknown law {name!r}" + (f" (did you mean {near[0]!r}?)" if near else "") +
                         f"; the laws are {', '.join(map(repr, names()))} (a package adds one with an entry point of "
                         f"the group {GROUP!r})", key=KEY)
    return _checked(ep)


def _checked(ep: metadata.EntryPoint) -> Law:
    where = f"the law {ep.name!r} registered as {ep.value!r}"
    try:
        law = ep.load()
    except Exception as e:  # noqa: BLE001 - any fault of the registering package's module, said in one line
        raise InputError(f"{where} cannot be loaded: {type(e).__name__}: {one_line(e)}", key=KEY) from None
    if not isinstance(law, Law):
        raise InputError(f"{where} is a {type(law).__name__}, not a cladp_verify.laws.Law", key=KEY)
    module, _, attr = law.controller.partition(":")
    problems = ([f"its name is {law.name!r}"] if law.name != ep.name else []) + \
        ([f"its controller {law.controller!r} is not 'module:Class'"] if not (module and attr) else []) + \
        [f"it needs {n!r}, which is none of {', '.join(NEEDS)}" for n in law.needs if n not in NEEDS] + \
        [f"it reads the variant {v!r}, which is none of {', '.join(VARIANTS)}" for v in law.variants if v not in VARIANTS]
    if law.kernel is not None:            # the kernel's C computes the built-in laws, not the package's class
        problems.append(f"it names the compiled kernel {law.kernel!r}, which computes the built-in laws "
                        f"({', '.join(n for n, b in BUILTIN.items() if b.kernel)}), not its class: a registered law "
                        "runs in NumPy (kernel = None)")
    if problems:
        raise InputError(f"{where} is refused: {'; '.join(problems)}", key=KEY)
    return law


def one_line(e: BaseException) -> str:
    """An exception's message on one line (a user's module may raise any text)."""
    return " ".join(str(e).split()) or "(no message)"


def reference_markdown() -> list[str]:
    """The laws' section of the scenario reference (the built-in laws only, so that the page
    does not depend on the packages installed)."""
    out = ["## Controller laws", "",
           f"The values of `controller.algorithm` (`cladp_verify/laws.py`). A package adds a law with an entry point "
           f"of the group `{GROUP}` (see the user guide); its name is then a value of `controller.algorithm` too.", "",
           "| law | equations | compiled kernel | gains | reads | needs | description |",
           "|---|---|---|---|---|---|---|"]
    cell = lambda items: ", ".join(f"`{i}`" for i in items) or "-"
    for law in BUILTIN.values():
        out.append(f"| `{law.name}` | {', '.join(law.equations)} | {law.kernel or 'none (NumPy)'} | "
                   f"{cell(law.gains)} | {cell(f'controller.{v}' for v in law.variants)} | "
                   f"{', '.join(NEEDS[n] for n in law.needs) or '-'} | {law.summary} |")
    return out + [""]
