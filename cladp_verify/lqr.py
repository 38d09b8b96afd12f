"""LQR ground truth: the ARE solution of the plant's linearization, mapped onto the basis.

For a linear plant and a quadratic basis the ideal critic weights are ``P`` of the
algebraic Riccati equation ``A'P + PA - P B R^-1 B' P + Q = 0`` expressed in the basis:
``W`` with ``sigma(x)' W = x' P x``, found by least squares over sample points; a residual
above :data:`EXACT` means the basis cannot represent the quadratic form.
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import numpy as np

EXACT = 1e-9


@dataclass(frozen=True)
class LQR:
    K: np.ndarray
    P: np.ndarray
    poles: np.ndarray


def lqr(A, B, Q, R) -> LQR:
    """``K, P, poles`` from :func:`control.lqr` (``u = -K x``), solved once per machine for
    the same ``A, B, Q, R``: kept in the toolkit's cache (``lqr/``) under a hash of the four
    matrices' exact doubles and of python-control's, SciPy's and NumPy's versions, and read
    back, bit for bit, while the entry's own SHA-256 checks (:func:`_cached`). A scenario's
    baseline matrices do not change between its runs, and importing python-control (with
    the matplotlib it imports) costs about 0.7 s of every command that verifies (issue 28)."""
    arrays = [np.ascontiguousarray(np.asarray(M, float)) for M in (A, B, Q, R)]
    return _cached(arrays, lambda: _solve(*arrays))


def _solve(A, B, Q, R) -> LQR:
    import control
    K, S, E = control.lqr(A, B, Q, R)
    return LQR(np.asarray(K), np.asarray(S), np.asarray(E))


@functools.cache
def _versions() -> bytes:
    from importlib.metadata import version
    return "\0".join(version(d) for d in ("control", "scipy", "numpy")).encode()


def _key(arrays: list[np.ndarray]) -> str:
    import hashlib
    h = hashlib.sha256(_versions())
    for M in arrays:
        h.update(repr(M.shape).encode())
        h.update(M.tobytes())
    return h.hexdigest()


_MEMO: dict[str, LQR] = {}
MAX_ENTRIES = 4096     # baselines kept on disk (and in a process): a sweep over plant errors makes one per run


def _cached(arrays: list[np.ndarray], solve) -> LQR:
    """``solve()``, memoized in the process and kept in the cache folder as JSON (doubles
    round-trip exactly through their shortest repr), first line its text's SHA-256; at most
    :data:`MAX_ENTRIES` of them each (beyond, a baseline is solved every time); a cache that
    cannot be read or written is only slower."""
    from .files import cache_root
    key = _key(arrays)
    if key in _MEMO:
        return _MEMO[key]
    path = cache_root() / "lqr" / f"{key[:32]}.json"
    out = _read(path)
    if out is None:
        out = solve()
        _write(path, out)
    if len(_MEMO) < MAX_ENTRIES:
        _MEMO[key] = out
    return out


def _read(path) -> LQR | None:
    """The baseline kept at ``path``, or None when there is none or its digest does not check."""
    import hashlib
    import json
    try:
        check, _, text = path.read_text("utf-8").partition("\n")
        if check != hashlib.sha256(text.encode()).hexdigest():
            return None
        d = json.loads(text)
        poles = np.asarray(d["poles_re"]) + 1j * np.asarray(d["poles_im"]) if d["complex"] else \
            np.asarray(d["poles_re"])
        return LQR(np.asarray(d["K"]), np.asarray(d["P"]), poles)
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        return None


def _write(path, out: LQR) -> None:
    """Keep ``out`` at ``path`` (atomically), unless the folder holds :data:`MAX_ENTRIES` already."""
    import hashlib
    import json

    from .errors import InputError
    from .files import atomic_path
    try:
        if sum(1 for _ in os.scandir(path.parent)) >= MAX_ENTRIES:
            return
    except OSError:
        pass
    text = json.dumps({"K": out.K.tolist(), "P": out.P.tolist(), "poles_re": np.real(out.poles).tolist(),
                       "poles_im": np.imag(out.poles).tolist(), "complex": bool(np.iscomplexobj(out.poles))})
    try:
        with atomic_path(path) as tmp:
            tmp.write_text(f"{hashlib.sha256(text.encode()).hexdigest()}\n{text}", "utf-8")
    except (OSError, InputError):
        pass


RELATIVE_RESIDUAL = 1e-6     # an ARE solution whose residual is above this, relative to its terms, is refused


def unstabilizable_modes(A, B, tol: float = 1e-9) -> list[complex]:
    """The eigenvalues ``lam`` of ``A`` with ``Re lam >= 0`` that ``B`` cannot move: the
    Popov-Belevitch-Hautus test, ``rank [A - lam I, B] < n`` (singular values below
    ``tol`` times the largest)."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    n = A.shape[0]
    out = []
    for lam in np.linalg.eigvals(A):
        if lam.real < -tol:
            continue
        s = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
        if s[-1] <= tol * max(float(s[0]), 1.0):
            out.append(complex(lam))
    return out


def refusal(A, B, Q, R, solution: LQR | None) -> str | None:
    """Why ``solution`` (None: python-control found none) is not the LQR ground truth of
    ``(A, B, Q, R)``, or None: B cannot stabilize a mode of A (PBH), no solution, P not
    positive semidefinite, a closed loop that is not stable, or an ARE residual above
    :data:`RELATIVE_RESIDUAL` relative to the equation's largest term."""
    modes = unstabilizable_modes(A, B)
    if modes:
        return (f"the linearization is not stabilizable: the input cannot move the mode(s) "
                f"{[complex(round(m.real, 6), round(m.imag, 6)) for m in modes]} of A (PBH test)")
    if solution is None:
        return "the Riccati equation has no stabilizing solution (is the pair (A, Q) detectable?)"
    P = np.asarray(solution.P, float)
    eig = np.linalg.eigvalsh((P + P.T) / 2)
    A, B, Q, R = (np.asarray(a, float) for a in (A, B, Q, R))
    terms = [A.T @ P, P @ B @ np.linalg.solve(R, B.T) @ P, Q]
    scale = max(float(np.linalg.norm(t)) for t in terms)
    rel = are_residual(A, B, Q, R, P) / max(scale, 1e-300)
    poles = np.asarray(solution.poles)
    why = []
    if eig[0] < -1e-9 * max(abs(eig[-1]), 1.0):
        why.append("P is indefinite")
    if not np.all(poles.real < 0):
        why.append("the closed loop A - B K is not stable")
    if not rel <= RELATIVE_RESIDUAL:
        why.append(f"the ARE residual is {rel:.3g} of its largest term (limit {RELATIVE_RESIDUAL:g})")
    if why:
        return (f"{', '.join(why)}: not a ground truth (P's eigenvalues {np.round(eig, 6).tolist()}, "
                f"closed-loop poles {np.round(poles, 6).tolist()})")
    return None


def are_residual(A, B, Q, R, P) -> float:
    """``||A'P + PA - P B R^-1 B' P + Q||_F``."""
    A, B, Q, R, P = (np.asarray(a, float) for a in (A, B, Q, R, P))
    return float(np.linalg.norm(A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T) @ P + Q))


def fit_points(n: int, box: float = 1.0, seed: int = 0, count: int | None = None) -> np.ndarray:
    """Seeded sample points in ``[-box, box]^n`` used to project functions onto the basis."""
    count = count or max(200, 40 * n * n)
    return np.random.default_rng(seed).uniform(-box, box, size=(count, n))


def project(sigma_values: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares weights ``W`` with ``sigma W ~= values``, and the relative residual."""
    W, *_ = np.linalg.lstsq(sigma_values, values, rcond=None)
    resid = float(np.linalg.norm(sigma_values @ W - values) / max(float(np.linalg.norm(values)), 1e-300))
    return W, resid
