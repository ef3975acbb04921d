"""Vertices of an H-polytope ``{s : G s <= h}``, for the certificates (FORMULATION 5b).

The certificate of a second-order cell with a certified set ``E`` evaluates its rows at the
vertices of ``E`` (4-D). This is the certificate's own enumeration; it shares no code with
synthesis:

1. rows are scaled to unit normals and exact duplicates dropped;
2. a Chebyshev-centre LP (SciPy HiGHS) finds the deepest interior point: no point means an
   empty set, a radius at round-off level a set without interior (both are answered, not
   raised: a certificate reports them as failures);
3. boundedness: ``{d : G d <= 0} = {0}`` iff ``G`` has full column rank and some ``y > 0``
   has ``G^T y = 0`` (Stiemke's alternative), one more LP;
4. the vertices are Qhull's halfspace intersection from that interior point, checked to lie
   in the set; if Qhull fails or returns a point outside the set, every choice of ``n`` rows
   is solved instead (:func:`combinatorial_vertices`, exact but combinatorial in the number
   of rows).

Near-degenerate sets (two rows almost parallel and almost coincident) have vertices almost
on top of each other; an enumeration may merge them. What a certificate needs is that the
convex hull of the points is the set up to round-off (every affine row's maximum over the
set is its maximum over the points): that is what the tests check against a brute force.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from math import comb

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import HalfspaceIntersection, QhullError

from .tolerances import ENTRY_INTERIOR_TOL, VERTEX_TOL

#: Above this many ``n``-row choices the combinatorial fallback refuses (memory and time).
MAX_COMBINATIONS = 2_000_000


@dataclass(frozen=True)
class Vertices:
    """The outcome of an enumeration. ``status``: ``ok``, ``empty`` (no point satisfies the
    rows), ``flat`` (no interior: the Chebyshev radius is at round-off level), ``unbounded``
    or ``failed`` (neither Qhull nor the fallback could enumerate)."""

    status: str
    points: np.ndarray  # (k, n); empty unless status == "ok"
    centre: np.ndarray | None  # the Chebyshev centre (when the set is not empty)
    radius: float  # the Chebyshev radius (-inf when empty)
    scale: float  # 1 + the largest |h_r| of the unit rows: what the tolerances multiply
    method: str = ""  # "qhull" | "combinatorial"

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def unit_rows(G, h) -> tuple[np.ndarray, np.ndarray]:
    """Rows scaled to unit ``|G_r|``, zero rows checked (``0 <= h_r``: dropped if true, an
    infeasible row ``0 . s <= -1`` kept otherwise), exact duplicates dropped."""
    G = np.asarray(G, dtype=float)
    h = np.asarray(h, dtype=float)
    norm = np.linalg.norm(G, axis=1)
    zero = norm <= 1e-300
    if np.any(zero & (h < 0)):
        n = G.shape[1]
        return np.zeros((1, n)), np.array([-1.0])
    G, h, norm = G[~zero], h[~zero], norm[~zero]
    Gn, hn = G / norm[:, None], h / norm
    _, keep = np.unique(np.hstack([Gn, hn[:, None]]), axis=0, return_index=True)
    keep = np.sort(keep)
    return Gn[keep], hn[keep]


def chebyshev_centre(Gn, hn, cap: float) -> tuple[np.ndarray | None, float]:
    """The centre and radius of the largest ball (radius at most ``cap``) in
    ``{Gn s <= hn}`` with unit rows; ``(None, -inf)`` when the set is empty."""
    m, n = Gn.shape
    c = np.zeros(n + 1)
    c[-1] = -1.0
    A = np.hstack([Gn, np.ones((m, 1))])
    lp = linprog(c, A_ub=A, b_ub=hn, bounds=[(None, None)] * n + [(None, cap)],
                 method="highs")
    if lp.status == 2 or (lp.status == 0 and lp.x[-1] < 0):
        return None, float("-inf")
    if lp.status != 0:
        raise RuntimeError(f"Chebyshev-centre LP failed ({lp.message})")
    return lp.x[:n], float(lp.x[-1])


def is_bounded(Gn) -> bool:
    """``{d : Gn d <= 0} = {0}``: full column rank and ``Gn^T y = 0`` for some ``y >= 1``
    (Stiemke: otherwise some ``d`` has ``Gn d <= 0``, ``Gn d != 0``)."""
    m, n = Gn.shape
    if m <= n or np.linalg.matrix_rank(Gn) < n:
        return False
    lp = linprog(np.ones(m), A_eq=Gn.T, b_eq=np.zeros(n), bounds=[(1.0, None)] * m,
                 method="highs")
    return lp.status == 0


def _inside(Gn, hn, P, tol) -> bool:
    """Every point satisfies every row within ``tol``."""
    return bool(len(P) == 0 or float(np.max(P @ Gn.T - hn)) <= tol)


def _dedupe(P, tol) -> np.ndarray:
    """Points closer than ``tol`` (inf-norm) to an earlier one dropped."""
    keep = []
    for p in P:
        if not any(np.max(np.abs(p - q)) <= tol for q in keep):
            keep.append(p)
    return np.array(keep).reshape(-1, P.shape[1])


def combinatorial_vertices(Gn, hn, tol) -> np.ndarray:
    """Every vertex as the solution of ``n`` independent rows that satisfies all rows
    (within ``tol``), duplicates merged: exact, but ``C(m, n)`` solves."""
    m, n = Gn.shape
    if comb(m, n) > MAX_COMBINATIONS:
        raise ValueError(f"{m} rows in dimension {n}: too many row choices to enumerate")
    found = []
    idx_iter = combinations(range(m), n)
    while True:
        idx = np.array([c for _, c in zip(range(100_000), idx_iter, strict=False)], dtype=int)
        if len(idx) == 0:
            break
        M = Gn[idx]  # (k, n, n)
        # well-posed choices only: the smallest singular value of unit rows
        sv = np.linalg.svd(M, compute_uv=False)[:, -1]
        ok = sv > 1e-10
        if np.any(ok):
            X = np.linalg.solve(M[ok], hn[idx[ok]][..., None])[..., 0]
            feas = np.max(X @ Gn.T - hn, axis=1) <= tol
            found.append(X[feas])
    P = np.vstack(found) if found else np.zeros((0, n))
    return _dedupe(P, tol)


def vertices(G, h) -> Vertices:
    """The vertices of ``{s : G s <= h}`` (see the module docstring)."""
    Gn, hn = unit_rows(G, h)
    n = Gn.shape[1]
    scale = 1.0 + float(np.max(np.abs(hn))) if len(hn) else 1.0
    empty = np.zeros((0, n))
    centre, radius = chebyshev_centre(Gn, hn, cap=1e6 * scale)
    if centre is None:
        return Vertices("empty", empty, None, radius, scale)
    if radius <= ENTRY_INTERIOR_TOL * scale:
        return Vertices("flat", empty, centre, radius, scale)
    if not is_bounded(Gn):
        return Vertices("unbounded", empty, centre, radius, scale)
    tol = VERTEX_TOL * scale
    try:
        P = HalfspaceIntersection(np.hstack([Gn, -hn[:, None]]), centre).intersections
    except QhullError:
        P = None
    if P is not None and len(P) > n and np.all(np.isfinite(P)) and _inside(Gn, hn, P, tol):
        return Vertices("ok", _dedupe(P, tol), centre, radius, scale, "qhull")
    try:
        P = combinatorial_vertices(Gn, hn, tol)
    except ValueError:
        return Vertices("failed", empty, centre, radius, scale)
    return Vertices("ok" if len(P) > n else "failed", P, centre, radius, scale, "combinatorial")
