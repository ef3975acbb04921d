"""Split cells of a decomposition along straight cuts, keeping the partition strictly convex
and conforming (FORMULATION 1).

A cut is a line ``w . x = c`` through one cell. Where it crosses a face away from the
face's end points it creates a vertex there; the cells on the other side of that face
(the neighbours) then carry a vertex in the middle of a face, a 180-degree angle, which
FORMULATION 1 forbids. They are repaired by a *fan chord*: from the new vertex to the
opposite vertex of the neighbour that gives the widest smallest angle. The repair never
creates a vertex of its own, so it stops at the neighbours.

Every new vertex lies on an edge of the input decomposition; :class:`Anchor` records which
and where, so that deformations that move walls or holes carry the vertex along the edge
(``geometry/deform.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from math import hypot, pi

import numpy as np

from ..tolerances import SNAP_FRACTION
from .decompose import Anchor, Decomposition, _turn
from .polygon import diameter, interior_angles, signed_area


@dataclass(frozen=True)
class Cut:
    """The line ``normal . x = offset`` through cell ``cell`` (of the input decomposition)."""

    cell: int
    normal: tuple[float, float]
    offset: float


@dataclass(frozen=True)
class SplitResult:
    decomposition: Decomposition
    parents: tuple[int, ...]  # new cell -> the input cell it is part of
    cut_cells: frozenset[int]  # input cells split by a cut of their own
    repaired_cells: frozenset[int]  # input neighbours split to stay conforming
    anchors: tuple[Anchor, ...]  # the new vertices


class _Builder:
    """The growing vertex table and, for every edge of the input, the new vertices on it."""

    def __init__(self, dec: Decomposition, tol: float):
        self.V = [tuple(map(float, p)) for p in dec.vertices]
        self.tol = tol
        # undirected vertex pair of a face -> the input edge (a, b), a < b, it lies on
        self.edge_of: dict[tuple[int, int], tuple[int, int]] = {}
        self.t: dict[tuple[tuple[int, int], int], float] = {}  # (input edge, vertex) -> t
        for cell in dec.cells:
            for k in range(len(cell)):
                u, v = cell[k], cell[(k + 1) % len(cell)]
                key = (min(u, v), max(u, v))
                self.edge_of[key] = key
                self.t[(key, key[0])], self.t[(key, key[1])] = 0.0, 1.0
        self.points: dict[tuple[int, int], list[tuple[float, int]]] = {}  # input edge -> (t, v)
        self.anchors: list[Anchor] = []

    def point_on(self, u: int, v: int, lam: float) -> int:
        """A new vertex at ``(1 - lam) p_u + lam p_v`` on the face ``u -> v``."""
        edge = self.edge_of[(min(u, v), max(u, v))]
        tu, tv = self.t[(edge, u)], self.t[(edge, v)]
        t = tu + lam * (tv - tu)
        pa, pb = np.array(self.V[edge[0]]), np.array(self.V[edge[1]])
        # a vertex already made on this face nearby (the neighbour's cut, say) is reused
        length = hypot(*(pb - pa))
        lo, hi = min(tu, tv), max(tu, tv)
        near = max(2 * self.tol, SNAP_FRACTION * (hi - lo) * length)
        for t_old, p_old in self.points.get(edge, ()):
            if lo < t_old < hi and abs(t_old - t) * length <= near:
                self.edge_of[(min(u, p_old), max(u, p_old))] = edge
                self.edge_of[(min(p_old, v), max(p_old, v))] = edge
                return p_old
        vid = len(self.V)
        self.V.append(tuple(map(float, (1.0 - t) * pa + t * pb)))
        self.points.setdefault(edge, []).append((t, vid))
        self.anchors.append(Anchor(vid, edge[0], edge[1], float(t)))
        self.t[(edge, vid)] = t
        self.edge_of[(min(u, vid), max(u, vid))] = edge
        self.edge_of[(min(vid, v), max(vid, v))] = edge
        return vid

    def chord(self, u: int, v: int) -> None:
        """A cut's chord is an edge later cuts may cross (their points anchor on it)."""
        key = (min(u, v), max(u, v))
        if key not in self.edge_of:
            self.edge_of[key] = key
            self.t[(key, key[0])], self.t[(key, key[1])] = 0.0, 1.0

    def inside(self, u: int, v: int) -> list[int]:
        """The new vertices strictly inside the face ``u -> v``, in order from ``u``."""
        edge = self.edge_of.get((min(u, v), max(u, v)))
        if edge is None or edge not in self.points:
            return []
        tu, tv = self.t[(edge, u)], self.t[(edge, v)]
        lo, hi = min(tu, tv), max(tu, tv)
        pts = sorted((t, p) for t, p in self.points[edge] if lo < t < hi)
        return [p for _, p in (pts if tu < tv else pts[::-1])]

    def xy(self, ring) -> np.ndarray:
        return np.array([self.V[i] for i in ring])


def _cut_ring(b: _Builder, ring: list[int], w: np.ndarray, c: float
              ) -> tuple[list[int], list[int]] | None:
    """Cut the convex CCW ``ring`` by ``w . x = c`` into two rings; ``None`` when the line
    misses it, runs along a face, or a piece would be degenerate."""
    P = b.xy(ring)
    s = P @ w - c
    n = len(ring)
    scale = float(np.ptp(P, axis=0).max())
    eps = 1e-9 * max(scale, 1e-300)
    if s.max() <= eps or s.min() >= -eps:
        return None
    ends: list[tuple[int, float | None]] = []  # (edge or vertex position, lam or None)
    for k in range(n):
        k1 = (k + 1) % n
        if abs(s[k]) <= eps:
            ends.append((k, None))  # through vertex k
        elif abs(s[k1]) > eps and (s[k] > 0) != (s[k1] > 0):
            lam = float(s[k] / (s[k] - s[k1]))
            length = hypot(*(P[k1] - P[k]))
            if lam <= SNAP_FRACTION or lam * length <= 2 * b.tol:
                ends.append((k, None))
            elif lam >= 1 - SNAP_FRACTION or (1 - lam) * length <= 2 * b.tol:
                ends.append((k1, None))
            else:
                ends.append((k, lam))
    uniq = sorted(set(ends), key=lambda e: (e[0], e[1] is not None))
    if len(uniq) != 2:
        return None
    # the ring with the new points as placeholders -1, -2
    aug: list[int] = []
    coords: dict[int, np.ndarray] = {}
    where = {}
    for k in range(n):
        aug.append(ring[k])
        for j, (pos, lam) in enumerate(uniq):
            if lam is not None and pos == k:
                ph = -(j + 1)
                coords[ph] = (1 - lam) * P[k] + lam * P[(k + 1) % n]
                aug.append(ph)
    for j, (pos, lam) in enumerate(uniq):
        where[j] = aug.index(-(j + 1)) if lam is not None else aug.index(ring[pos])
    i1, i2 = sorted(where.values())
    m = len(aug)
    if (i2 - i1) % m in (0, 1, m - 1):
        return None  # the line runs along a face (or touches a corner only)
    piece_a, piece_b = aug[i1:i2 + 1], aug[i2:] + aug[:i1 + 1]

    def xy(r):
        return np.array([coords[i] if i < 0 else b.V[i] for i in r])

    for piece in (piece_a, piece_b):
        if signed_area(xy(piece)) <= 1e-9 * max(scale, 1e-300) ** 2:
            return None
    ids = {}
    for j, (pos, lam) in enumerate(uniq):
        if lam is not None:
            ids[-(j + 1)] = b.point_on(ring[pos], ring[(pos + 1) % n], lam)
    piece_a = [ids.get(i, i) for i in piece_a]
    piece_b = [ids.get(i, i) for i in piece_b]
    b.chord(piece_a[0], piece_a[-1])
    return piece_a, piece_b


def _collinear(b: _Builder, ring: list[int]) -> list[int]:
    """Positions of the ring's vertices that are not strictly convex."""
    P = b.xy(ring)
    n = len(ring)
    return [k for k in range(n) if _turn(P[k - 1], P[k], P[(k + 1) % n]) <= b.tol]


def _repair(b: _Builder, ring: list[int]) -> list[list[int]]:
    """Split a convex ring with 180-degree vertices by fan chords until every piece is
    strictly convex."""
    flat = _collinear(b, ring)
    if not flat:
        return [ring]
    n = len(ring)
    k = flat[0]
    P = b.xy(ring)
    d = P[(k + 1) % n] - P[k - 1]
    along = np.abs(d[0] * (P[:, 1] - P[k, 1]) - d[1] * (P[:, 0] - P[k, 0])) / hypot(*d)
    best = None
    for j in range(n):
        if along[j] <= b.tol:  # on the line of k's face (k's neighbours, flat runs)
            continue
        lo, hi = sorted((k, j))
        a, c = ring[lo:hi + 1], ring[hi:] + ring[:lo + 1]
        worst = pi
        for piece in (a, c):
            Q = b.xy(piece)
            # the angles at the chord's two ends are what the choice changes
            ang = interior_angles(Q)
            worst = min(worst, ang[0], ang[-1])
        if best is None or worst > best[0] + 1e-12:
            best = (worst, a, c)
    if best is None:  # every other vertex is flat as well: cannot happen for a real polygon
        raise RuntimeError(f"a cell to repair has no vertex to fan to: {P.tolist()} flat {flat}")
    return _repair(b, best[1]) + _repair(b, best[2])


def split(dec: Decomposition, cuts: list[Cut], tol: float) -> SplitResult:
    """Apply ``cuts`` (several may name one cell, in any directions) and repair the
    neighbours. Deterministic: cells keep their order, each replaced by its pieces."""
    b = _Builder(dec, tol)
    by_cell: dict[int, list[Cut]] = {}
    for cut in cuts:
        by_cell.setdefault(cut.cell, []).append(cut)
    pieces: list[list[list[int]]] = []
    cut_cells = set()
    for c, cell in enumerate(dec.cells):
        current = [list(cell)]
        for cut in by_cell.get(c, []):
            w = np.asarray(cut.normal, dtype=float)
            nxt = []
            for ring in current:
                res = _cut_ring(b, ring, w, cut.offset)
                if res is None:
                    nxt.append(ring)
                else:
                    nxt.extend(res)
                    cut_cells.add(c)
            current = nxt
        pieces.append(current)
    # insert every new vertex into the faces of the cells that lie along its input edge
    out: list[list[int]] = []
    parents: list[int] = []
    repaired = set()
    for c, group in enumerate(pieces):
        for ring in group:
            full = []
            for k in range(len(ring)):
                full.append(ring[k])
                full.extend(b.inside(ring[k], ring[(k + 1) % len(ring)]))
            fixed = _repair(b, full)
            if len(fixed) > 1 and c not in cut_cells:
                repaired.add(c)
            out.extend(fixed)
            parents.extend([c] * len(fixed))
    V = np.array(b.V, dtype=float)
    new = Decomposition(vertices=V, cells=tuple(tuple(int(i) for i in r) for r in out),
                        method=dec.method, goal_vertex=dec.goal_vertex,
                        anchors=dec.anchors + tuple(b.anchors), wall_points=dec.wall_points,
                        goal_point=dec.goal_point, goal_radius=dec.goal_radius)
    return SplitResult(new, tuple(parents), frozenset(cut_cells), frozenset(repaired),
                       tuple(b.anchors))


def halving_cut(cell: int, vertices: np.ndarray) -> Cut:
    """The cut that halves a cell across its longest diagonal (perpendicular to it, through
    its middle)."""
    d, a, b = diameter(vertices)
    w = (b - a) / d
    return Cut(cell, (float(w[0]), float(w[1])), float(w @ (0.5 * (a + b))))
