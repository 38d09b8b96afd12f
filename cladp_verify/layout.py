"""The memory layouts Python and the compiled kernel share, written once.

Three tables: :data:`CONTROLLER_STATE`, the packed controller vector ``z`` (what
:class:`~cladp_verify.controller.ControllerState` packs); :data:`RECORDER_ROW`, one row of
:class:`~cladp_verify.simulation.Recorder` (what ``cv_rates`` writes on a recording step);
and :data:`KERNEL_CONTEXT`, the kernel's context struct ``cv_ctx``. From them come the
Python side (the slices of :class:`~cladp_verify.controller.Layout`, the recorder's views,
the ctypes :class:`~cladp_verify.kernel.Context`) and the C side (:func:`c_header`: the
``CV_Z_*`` and ``CV_ROW_*`` offsets and sizes, the history stack's counters
:class:`Counter`, the status codes and the ``cv_ctx`` typedef,
written above ``templates/kernel.c`` by :func:`cladp_verify.kernel.terms_source`).
:func:`c_layout_check` is a C function that reports the compiled offsets, so that loading
a kernel verifies both sides agree.

:data:`PLANT_CALLS` (``cv_plant``) hands the FMU's own functions and buffers of a
Co-Simulation step to ``templates/master.c``.

A field's shape names the model's sizes: ``n`` states, ``p`` parameters, ``m`` inputs,
``L`` basis functions.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from math import prod

import numpy as np


@dataclass(frozen=True)
class Field:
    """One named block: its shape in the model's sizes (``()`` a scalar) and what it is."""

    name: str
    shape: tuple[str, ...]
    doc: str


@dataclass(frozen=True)
class Table:
    """A flat array of doubles made of named blocks, in order; ``prefix`` names its C
    defines (``CV_<PREFIX>_<FIELD>`` the offset, ``..._SIZE`` the length)."""

    prefix: str
    fields: tuple[Field, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def at(self, **dims: int) -> Placed:
        """The table for the sizes ``dims`` (``n``, ``p``, ``m``, ``L``)."""
        shapes = {f.name: tuple(dims[d] for d in f.shape) for f in self.fields}
        offsets, a = {}, 0
        for name, shape in shapes.items():
            offsets[name] = a
            a += prod(shape)
        return Placed(self, shapes, offsets, a)


@dataclass(frozen=True)
class Placed:
    """A :class:`Table` at given sizes: each block's shape and offset, and the total size."""

    table: Table
    shapes: dict[str, tuple[int, ...]]
    offsets: dict[str, int]
    size: int

    def slice(self, name: str) -> slice:
        a = self.offsets[name]
        return slice(a, a + prod(self.shapes[name]))

    def views(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Each block of ``rows`` (shape ``(k, size)``) as a view ``(k, *shape)``; a scalar
        block as a column ``(k,)``."""
        return {name: rows[:, self.slice(name)].reshape((len(rows),) + shape) if shape else rows[:, self.offsets[name]]
                for name, shape in self.shapes.items()}

    def c_defines(self) -> list[str]:
        p = self.table.prefix
        lines = [f"#define CV_{p}_{name.upper()} {self.offsets[name]}" for name in self.shapes]
        lines += [f"#define CV_{p}_{name.upper()}_SIZE {prod(shape)}" for name, shape in self.shapes.items()]
        return lines + [f"#define CV_{p}_SIZE {self.size}"]


_STATE = (Field("x_hat", ("n",), "observer state (eq:observer)"),
          Field("theta", ("p",), "parameter estimates (eq:ThetaUpdate)"),
          Field("Wc", ("L",), "critic weights (eq:criticupdate)"),
          Field("Wa", ("L",), "actor weights (eq:actorupdate)"),
          Field("Gamma", ("L", "L"), "critic gain (eq:criticupdate)"))

CONTROLLER_STATE = Table("Z", _STATE)

RECORDER_ROW = Table("ROW", (
    Field("t", (), "time"),
    Field("x", ("n",), "measured state"),
    Field("u", ("m",), "applied control"),
    *_STATE[:4],
    Field("bellman_error", (), "Bellman error on the trajectory (eq:delta3)"),
    Field("bellman_error_points_rms", (), "rms of the Bellman errors at the points (eq:deltai1)"),
    Field("history_lambda_min", (), "lambda_min of the history stack (eq:RankCond)"),
    Field("Gamma", ("L", "L"), "critic gain"),
    Field("excitation_matrix", ("L", "L"), "sum_i w_i w_i'/rho_i / N (eq:PEFreeCond)")))


@dataclass(frozen=True)
class Member:
    """One member of the kernel's context struct: its C type (``int64``, ``double``, or a
    pointer: ``const double *``, ``double *``, ``int64 *``) and what it holds."""

    name: str
    ctype: str
    doc: str = ""


def _members(ctype: str, names: str, doc: str = "") -> tuple[Member, ...]:
    return tuple(Member(name, ctype, doc) for name in names.split())


KERNEL_CONTEXT: tuple[Member, ...] = (
    Member("N", "int64", "extrapolation points"),
    Member("M", "int64", "history stack size"),
    Member("W", "int64", "the sampler's window (identifier.Window)"),
    Member("centred", "int64", "1: the sample at the window's centre (the published code's); 0: the filtered window"),
    Member("paper", "int64", "1: the paper's laws; 0: the published code's"),
    Member("full_actor", "int64", "1: eq:actorupdate; 0: the reduced actor"),
    Member("learning", "int64", "0: a frozen policy, every rate zero (controller.learning)"),
    *_members("double", "eta_c1 eta_c2 eta_a1 eta_a2 beta nu Gamma_bar k_theta", "gains"),
    Member("x_limit", "double", "divergence limit of the state"),
    Member("w_limit", "double", "divergence limit of the weights"),
    Member("sample_from", "double", "history.start: cv_sample takes samples from this time on"),
    Member("k_x", "const double *", "n x n"),
    Member("Gamma_theta", "const double *", "p x p"),
    *_members("const double *", "Q R Rinv", "cost"),
    Member("Pc", "const double *", "N x L      sigma'_i f0_i"),
    Member("PA", "const double *", "N x L x p  sigma'_i Y_i"),
    Member("PBg", "const double *", "N x L x m  sigma'_i g_i"),
    Member("PxQx", "const double *", "N          x_i' Q x_i"),
    Member("HY", "double *", "M x n x p  stored Y_j"),
    Member("Hd", "double *", "M x n      stored xdot_j - f0_j - g_j u_j"),
    Member("HYtY", "double *", "M x p x p  Y_j' Y_j"),
    Member("HS", "double *", "p x p      sum_j Y_j' Y_j"),
    Member("Hb", "double *", "p          sum_j Y_j' d_j"),
    Member("Hvec", "double *", "p x p      eigenvectors of S (columns)"),
    Member("Hval", "double *", "p          eigenvalues of S"),
    Member("Hint", "int64 *", "the stack's counters, CV_HINT_<Counter> (count, replacements, version, solved)"),
    Member("Hlam", "double *", "lambda_min(S)"),
    *_members("const double *", "w_x w_b w_now w_prev",
              "W each, oldest -> newest: identifier.Window's c, b, now, prev"),
    Member("T_buf", "double *", "W x NT: the model terms at the window's samples (filtered window)"),
    Member("x_buf", "double *", "W x n"),
    Member("u_buf", "double *", "W x m"),
    Member("sg_count", "int64 *", "samples pushed into the window"),
    Member("imex", "double *", "p x p: (I - dt J)^-1, J = d theta_dot / d theta_hat"),
    Member("imex_version", "int64 *", "the stack version it was computed for (-1: none)"))


def _io(side: str, what: str) -> tuple[Member, ...]:
    return (Member(f"{side}vr", "const unsigned *", f"value references of {what}"),
            Member(f"n{side}vr", "int64", "their number"),
            Member(f"n{side}", "int64", "the values they hold (FMI 3.0: an array counts every element)"),
            Member(side, "double *", f"the buffer of {what}"))


PLANT_CALLS: tuple[Member, ...] = (
    Member("component", "void *", "the FMU instance"),
    Member("fmi3", "int64", "1: FMI 3.0 signatures; 0: FMI 2.0"),
    *_members("void *", "get set do_step", "GetReal / GetFloat64, SetReal / SetFloat64, DoStep"),
    *_io("x", "the measured state"), *_io("u", "the input"),
    Member("status", "int64", "the FMI status of the call that failed"))


class Status(IntEnum):
    """What ``cv_rates``, ``cv_step_cs``, ``cv_advance`` and ``cv_master_cs`` return
    (``CV_<NAME>`` in C)."""

    OK = 0
    DIVERGED = 1                 # the inputs fail the divergence check (the loop diagnoses which)
    NOT_FINITE = 2               # a rate or the control is not finite (the NumPy reference takes over)
    SAMPLE_NOT_FINITE = 3        # the model's terms at the sampled state are not finite
    FMI_GET = -1                 # cv_master_cs: reading the measured state failed (status in cv_plant)
    FMI_SET = -2                 # writing the input failed
    FMI_DO_STEP = -3             # the FMU's communication step failed


class Counter(IntEnum):
    """The history stack's integer counters, the entries of ``cv_ctx``'s ``Hint``
    (``CV_HINT_<NAME>`` in C, ``CV_HINT_SIZE`` of them)."""

    COUNT = 0                    # samples in the stack
    REPLACEMENTS = 1             # samples it replaced
    VERSION = 2                  # bumped whenever the stack changes (the imex matrix's cache key)
    SOLVED = 3                   # candidate eigenvalue problems its offers solved (after pruning)


def _c_type(ctype: str) -> str:
    return ctype.replace("int64", "int64_t")


def c_header(**dims: int) -> str:
    """The C side of the tables at sizes ``dims``: offsets and sizes, status codes, ``cv_ctx``."""
    lines = ["/* generated by cladp_verify.layout: offsets of the controller vector and the recorder's row */"]
    lines += CONTROLLER_STATE.at(**dims).c_defines() + RECORDER_ROW.at(**dims).c_defines()
    lines += [f"#define CV_HINT_{c.name} {int(c)}" for c in Counter] + [f"#define CV_HINT_SIZE {len(Counter)}"]
    lines += ["enum cv_status { " + ", ".join(f"CV_{s.name} = {int(s)}" for s in Status) + " };",
              "/* Everything a run fixes: sizes, gains, cost, the terms at the points, and the history",
              " * stack and sampler buffers (kernel.Context is the same table). */"]
    return "\n".join(lines) + "\n" + _c_struct("cv_ctx", KERNEL_CONTEXT)


def c_plant_calls() -> str:
    """``cv_plant``, the FMU's functions and buffers of a Co-Simulation step (``templates/master.c``)."""
    return _c_struct("cv_plant", PLANT_CALLS)


def _c_struct(name: str, members: tuple[Member, ...]) -> str:
    lines = [f"    {_c_type(f.ctype)}{'' if f.ctype.endswith('*') else ' '}{f.name};{f'  /* {f.doc} */' if f.doc else ''}"
             for f in members]
    return "\n".join(["typedef struct {", *lines, f"}} {name};", ""])


def c_layout_check() -> str:
    """``cv_layout(out)``: ``sizeof(cv_ctx)`` and the offset of every member, then the same
    for ``cv_plant``, as compiled (:func:`layout_of` is the list Python expects)."""
    body, i = [], 0
    for struct, members in (("cv_ctx", KERNEL_CONTEXT), ("cv_plant", PLANT_CALLS)):
        body.append(f"    out[{i}] = (int64_t)sizeof({struct});")
        body += [f"    out[{i + 1 + j}] = (int64_t)offsetof({struct}, {f.name});" for j, f in enumerate(members)]
        i += 1 + len(members)
    return "\n".join(["#include <stddef.h>", "void cv_layout(int64_t *out)", "{", *body, "}", ""])


def layout_of(sizeof, offsetof) -> list[int]:
    """What ``cv_layout`` reports, from ``sizeof(struct name)`` and ``offsetof(struct name,
    member)`` on the Python side."""
    out: list[int] = []
    for struct, members in (("cv_ctx", KERNEL_CONTEXT), ("cv_plant", PLANT_CALLS)):
        out += [sizeof(struct), *(offsetof(struct, f.name) for f in members)]
    return out


def fingerprint() -> str:
    """What a compiled kernel depends on here (for its cache key)."""
    return repr((CONTROLLER_STATE, RECORDER_ROW, KERNEL_CONTEXT, PLANT_CALLS, [(s.name, int(s)) for s in Status],
                 [(c.name, int(c)) for c in Counter]))
