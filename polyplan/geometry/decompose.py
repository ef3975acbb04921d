"""Partition the free space into strictly convex, conforming cells (FORMULATION 1 and 2).

``auto``: constrained Delaunay triangulation (GEOS, through shapely) followed by
Hertel-Mehlhorn merging: a diagonal is removed when the merged cell stays *strictly*
convex at both of its end points. ``triangles``: the triangulation alone. ``cells``: the
user's own cells, validated. In every case the cells around the goal are then split so
that the goal is a strictly convex vertex of each of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from itertools import chain, repeat
from math import hypot
from typing import NamedTuple

import numpy as np
import shapely
from shapely.geometry import Polygon

from ..errors import GeometryError
from ..tolerances import AREA_TOL
from .polygon import (
    Environment,
    diameter,
    fmt_num,
    fmt_point,
    free_space_polygon,
    halfspaces,
    ring_neighbours,
    signed_area,
    signed_areas,
    snap_across,
)

METHODS = ("auto", "triangles", "cells")


class Adjacency(NamedTuple):
    """Cells ``i < j`` share face ``face_i`` of ``i``, which is face ``face_j`` of ``j``."""

    i: int
    j: int
    face_i: int
    face_j: int


@dataclass(frozen=True)
class Anchor:
    """Vertex ``vertex`` lies at ``(1 - t) p_a + t p_b`` on the edge ``a -> b`` of the
    decomposition it was made from."""

    vertex: int
    a: int
    b: int
    t: float


@dataclass(frozen=True)
class Decomposition:
    """Cells as CCW lists of indices into ``vertices``; face ``f`` of a cell is the edge from
    its ``f``-th to its ``(f+1)``-th vertex."""

    vertices: np.ndarray  # (V, 2)
    cells: tuple[tuple[int, ...], ...]
    method: str
    goal_vertex: int | None = None  # index into vertices, for a stabilization objective
    #: vertices made on an edge by a split (``geometry/split.py``): ``(vertex, a, b, t)``,
    #: the vertex is ``(1 - t) p_a + t p_b``; deformations carry it along that edge
    anchors: tuple[Anchor, ...] = ()
    wall_points: int = 0  # the first anchors: points the sliver repair added on walls
    #: the goal of a goal region (FORMULATION 4e): a point inside the region, the last
    #: cell made by :func:`~polyplan.geometry.goal_region.carve_goal_region` (then
    #: ``goal_vertex`` is None), and the region's radius
    goal_point: tuple[float, float] | None = None
    goal_radius: float | None = None

    def __repr__(self) -> str:
        goal = ("" if self.goal_point is None and self.goal_vertex is None else
                f", goal vertex {self.goal_vertex}" if self.goal_point is None else
                f", goal region of radius {self.goal_radius:.4g} (cell {self.goal_cell})")
        return (f"Decomposition({len(self.cells)} cells, {len(self.vertices)} vertices, "
                f"method {self.method}{goal})")

    @property
    def goal(self) -> np.ndarray | None:
        """The stabilization goal: the goal vertex, or the goal region's point."""
        if self.goal_point is not None:
            return np.asarray(self.goal_point, dtype=float)
        return None if self.goal_vertex is None else self.vertices[self.goal_vertex]

    @cached_property
    def goal_cell(self) -> int | None:
        """The goal region's cell: the one with the goal point in its interior."""
        if self.goal_point is None:
            return None
        g = np.asarray(self.goal_point, dtype=float)
        best, where = -np.inf, None
        for c in range(len(self.cells)):
            A, b = self.halfspaces(c)
            slack = float(np.min(b - A @ g))
            if slack > best:
                best, where = slack, c
        return where

    @cached_property
    def adjacency(self) -> tuple[Adjacency, ...]:
        return adjacency(self.cells)

    def cell_vertices(self, c: int) -> np.ndarray:
        return self.vertices[list(self.cells[c])]

    def halfspaces(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        return halfspaces(self.cell_vertices(c))

    @cached_property
    def areas(self) -> np.ndarray:
        """:func:`signed_area` of every cell (:func:`signed_areas`: the cells with as many
        vertices at once, the same floats)."""
        out = np.empty(len(self.cells))
        for pos, ids in _by_size(self.cells).values():
            out[pos] = signed_areas(self.vertices[ids])
        return out

    @cached_property
    def centroids(self) -> np.ndarray:
        """The area centroid of every cell, all cells with as many vertices at once (the
        sums run over each cell's vertices in order, as they would cell by cell: a test
        compares them with :func:`cell_centroid`)."""
        out = np.empty((len(self.cells), 2))
        for pos, ids in _by_size(self.cells).values():
            p = self.vertices[ids]  # (G, n, 2)
            # about a vertex: far from the origin the shoelace products cancel (a 10-unit
            # square at 1e9 had its centroid 7e7 away, or a division by zero)
            o = p[:, :1]
            q = np.roll(p, -1, axis=1) - o
            p = p - o
            w = p[..., 0] * q[..., 1] - q[..., 0] * p[..., 1]
            out[pos] = o[:, 0] + ((p + q) * w[..., None]).sum(axis=1) / (3.0 * w.sum(axis=1))[:, None]
        return out

    def face_midpoint(self, c: int, f: int) -> np.ndarray:
        cell = self.cells[c]
        return 0.5 * (self.vertices[cell[f]] + self.vertices[cell[(f + 1) % len(cell)]])


def adjacency(cells) -> tuple[Adjacency, ...]:
    owner = {}
    for ci, c in enumerate(cells):
        for f in range(len(c)):
            owner[(c[f], c[(f + 1) % len(c)])] = (ci, f)
    out = []
    for (u, v), (ci, fi) in owner.items():
        other = owner.get((v, u))
        if other is not None and ci < other[0]:
            out.append(Adjacency(ci, other[0], fi, other[1]))
    return tuple(sorted(out))


def cell_centroid(p: np.ndarray) -> np.ndarray:
    """The area centroid of one polygon ``(n, 2)`` (what :attr:`Decomposition.centroids`
    computes for all cells at once)."""
    q = np.roll(p, -1, axis=0)
    o = p[0]
    p, q = p - o, q - o
    w = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    return o + ((p + q) * w[:, None]).sum(axis=0) / (3.0 * w.sum())


# ----------------------------------------------------------------------- triangulation


def _vertex_table(env: Environment) -> tuple[np.ndarray, dict[tuple[float, float], int]]:
    """The rings' distinct points in ring order (a touch point once, where it first comes)
    and their ids by ``(x, y)``."""
    pts = np.concatenate([env.boundary, *(h.vertices for h in env.holes)]).tolist()
    keys = dict.fromkeys(map(tuple, pts))  # first occurrences, in order
    index = {k: i for i, k in enumerate(keys)}
    return np.array(list(keys), dtype=float).reshape(-1, 2), index


#: The canonical grid of the triangulation: 2^-30 of the map's extent (about 1e-9 of it,
#: the map's own tolerance for "the same point", GEOM_TOL), coarse enough that a map moved
#: 1e5 times its size from the origin (its coordinates then carry a round-off of some 1e-11
#: of its size) lands on the same grid points but for a coordinate within that round-off of
#: a grid line's midpoint. Two vertices on one grid point: the map's own coordinates.
CANONICAL_BITS = 30


def canonical_points(P: np.ndarray, lo: np.ndarray, extent: float) -> np.ndarray:
    """``P`` moved to the map's box ``[lo, lo + extent]`` as ``[0, 1]`` and rounded to the
    canonical grid: the same floats (but for a point within round-off of a grid line's
    midpoint) for the same map in any units and at any position."""
    grid = float(2 ** CANONICAL_BITS)
    return np.round((np.asarray(P, dtype=float) - lo) / extent * grid) / grid


def _canonical(vertices: np.ndarray, rings: list[np.ndarray]):
    """The vertex table and the free-space polygon in canonical coordinates, or
    ``(None, None)`` when the canonical polygon is not the same polygon (two vertices on one
    grid point, or an invalid ring: then the map's own coordinates are used)."""
    lo = vertices.min(axis=0)
    extent = float(np.max(np.ptp(vertices, axis=0)))
    if not (np.isfinite(extent) and extent > 0):
        return None, None
    table = canonical_points(vertices, lo, extent)
    keys = table[:, 0] + 1j * table[:, 1]
    if len(np.unique(keys)) != len(keys):
        return None, None
    sizes = np.cumsum([len(r) for r in rings])[:-1]
    can = np.split(canonical_points(np.concatenate(rings), lo, extent), sizes)  # all at once
    polygon = free_space_polygon(can[0], can[1:])
    if not polygon.is_valid:
        return None, None
    return table, polygon


def triangulate(env: Environment, steiner: dict | None = None
                ) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """Constrained Delaunay triangulation of the free space, as CCW vertex-id triples.

    ``steiner`` maps a ring edge ``(a, b)`` (ids of the vertex table, in ring order) to the
    points to insert on it, ordered from ``a``; they get ids after the ring vertices, in
    the order of the dict."""
    vertices, index = _vertex_table(env)
    rings = [ring for ring, _ in _ring_ids(env, index)]
    if steiner:
        extra = [p for pts in steiner.values() for p in pts]
        vertices = np.vstack([vertices, np.asarray(extra, dtype=float)])
        rings = []
        for ring, ids in _ring_ids(env, index):
            n = len(ring)
            edges = [(ids[k], ids[(k + 1) % n]) for k in range(n)]
            if not any(e in steiner for e in edges):
                rings.append(ring)
                continue
            out = []
            for k in range(n):
                out.append(ring[k])
                out.extend(steiner.get(edges[k], ()))
            rings.append(np.asarray(out))
    # The triangulation is computed on canonical coordinates (canonical_points): which
    # diagonal a Delaunay triangulation takes among cocircular points is decided by the
    # coordinates' round-off, which differs with the map's units and position; on the
    # canonical grid it is the same decision in every unit system.
    table, polygon = _canonical(vertices, rings)
    if polygon is None:
        table = vertices
        polygon = env.polygon if not steiner else free_space_polygon(rings[0], rings[1:])
    tris = shapely.constrained_delaunay_triangles(polygon)
    coords = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3]
    # GEOS returns the input coordinates exactly: look them up in the sorted vertex table.
    keys = table[:, 0] + 1j * table[:, 1]
    order = np.argsort(keys)
    flat = (coords[..., 0] + 1j * coords[..., 1]).ravel()
    pos = np.clip(np.searchsorted(keys[order], flat), 0, len(keys) - 1)
    ids = order[pos]
    if not np.array_equal(keys[ids], flat):  # GEOS never adds points; if it did, a bug here
        raise RuntimeError("the triangulation introduced a vertex that is not in the map")
    ids = ids.reshape(-1, 3)
    a, b, c = vertices[ids[:, 0]], vertices[ids[:, 1]], vertices[ids[:, 2]]
    ccw = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) > 0
    ids[~ccw] = ids[~ccw][:, [0, 2, 1]]
    return vertices, [tuple(t) for t in ids.tolist()]


# -------------------------------------------------------------------- Hertel-Mehlhorn


def _turn(pu, pv, pw) -> float:
    """Signed distance of ``pv`` from the line ``pu -> pw``; > 0 for a left turn."""
    dx, dy = pw[0] - pu[0], pw[1] - pu[1]
    length = hypot(dx, dy)
    if length == 0.0:
        return 0.0
    return -(dx * (pv[1] - pu[1]) - dy * (pv[0] - pu[0])) / length


def _reflex_corners(vertices: np.ndarray, tails: np.ndarray, heads: np.ndarray, tol: float,
                    only: set[int] | None = None) -> set[int]:
    """Vertices whose total angle in the free space exceeds pi (within ``tol``): the
    boundary edges are the directed edges ``tails -> heads`` without a twin, and a vertex is
    reflex when the turn from an incoming to an outgoing boundary edge is below ``-tol``.
    ``only``: test just these vertices (the others are left out of the answer).

    All at once where a vertex has one boundary edge in and one out (nearly all); the turn
    is :func:`_turn`'s arithmetic, but numpy's ``hypot`` may differ from ``math.hypot`` in
    the last bit, so a turn within a relative 1e-12 of ``-tol`` is decided by
    :func:`_turn` itself. Touch points (several boundary chains) are tested pair by pair."""
    n = len(vertices)
    bnd = ~_member(heads * n + tails, tails * n + heads)
    bt, bh = tails[bnd], heads[bnd]  # boundary edges bt -> bh
    n_in, n_out = np.bincount(bh, minlength=n), np.bincount(bt, minlength=n)
    test = (n_in > 0) & (n_out > 0)
    if only is not None:
        mask = np.zeros(n, dtype=bool)
        mask[np.fromiter(only, dtype=np.int64, count=len(only))] = True
        test &= mask
    single = test & (n_in == 1) & (n_out == 1)
    prev, succ = np.full(n, -1), np.full(n, -1)
    prev[bh], succ[bt] = bt, bh  # unique at the single vertices
    V = np.flatnonzero(single)
    pu, pv, pw = vertices[prev[V]], vertices[V], vertices[succ[V]]
    dx, dy = pw[:, 0] - pu[:, 0], pw[:, 1] - pu[:, 1]
    length = np.hypot(dx, dy)
    with np.errstate(divide="ignore", invalid="ignore"):
        turn = np.where(length == 0.0, 0.0,
                        -(dx * (pv[:, 1] - pu[:, 1]) - dy * (pv[:, 0] - pu[:, 0])) / length)
    close = np.abs(turn + tol) <= 1e-12 * (np.abs(turn) + tol)
    out = set(V[(turn < -tol) & ~close].tolist())
    pts = vertices.tolist()
    for v in V[close].tolist():
        if _turn(pts[prev[v]], pts[v], pts[succ[v]]) < -tol:
            out.add(v)
    multi = np.flatnonzero(test & ~single)
    if len(multi):
        ins: dict[int, list[int]] = {}
        outs: dict[int, list[int]] = {}
        for u, v in zip(bt.tolist(), bh.tolist(), strict=True):
            outs.setdefault(u, []).append(v)
            ins.setdefault(v, []).append(u)
        # a touch point has several boundary chains through it; pairing each incoming edge
        # with the outgoing one that turns least to the right is overkill here: any reflex
        # pairing marks the vertex, which only affects the merge order, never correctness
        for v in multi.tolist():
            if any(_turn(pts[u], pts[v], pts[w]) < -tol for u in ins[v] for w in outs[v]):
                out.add(v)
    return out


def _edge_lists(cells) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Tails, heads and cells of every directed edge of every cell, in cell then face
    order (for cells of one size, the triangles, from one array)."""
    sizes = {len(c) for c in cells}
    if len(sizes) == 1 and 0 not in sizes:
        k = sizes.pop()
        ring = np.array(cells, dtype=np.int64).reshape(-1, k)
        tails, heads = ring.ravel(), np.roll(ring, -1, axis=1).ravel()
        return tails, heads, np.repeat(np.arange(len(ring)), k).tolist()
    tails = list(chain.from_iterable(cells))
    heads = list(chain.from_iterable(c[1:] + c[:1] for c in cells))
    ids = list(chain.from_iterable(repeat(ci, len(c)) for ci, c in enumerate(cells)))
    return np.array(tails, dtype=np.int64), np.array(heads, dtype=np.int64), ids


def _member(x: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``np.isin(x, table)`` for integer arrays, by a sorted search (numpy's hashing isin
    took 18 ms on the 70,000 edges of a 6,000-cell map)."""
    if not len(table):
        return np.zeros(len(x), dtype=bool)
    s = np.sort(table)
    i = np.minimum(np.searchsorted(s, x), len(s) - 1)
    return s[i] == x


def _merge_order(V: np.ndarray, T: np.ndarray, H: np.ndarray, owner: dict,
                 candidates: set[tuple[int, int]] | None, tol: float) -> list[tuple[int, int]]:
    """The shared edges ``(u, v)``, ``u < v``, that :func:`merge_convex` may remove, in the
    order it tries them: fewer reflex end points first, then longer first, ties in the
    order of the edge table (a stable sort). ``owner``: the cell of each directed edge,
    keyed ``u * n + v``.

    Found and sorted at once (``T -> H``: the cells' directed edges, in the table's order):
    the lengths are ``math.hypot`` of the same differences, as one by one; a table with a
    directed edge twice (not a partition) is ordered edge by edge as the dict has it."""
    n = len(V)
    if len(owner) == len(T):  # every directed edge once: the dict's order is the table's
        keys = T * n + H
        shared = (T < H) & _member(H * n + T, keys)
        if candidates is not None:
            allowed = np.array([u * n + v for u, v in candidates], dtype=np.int64)
            shared &= _member(keys, allowed)
        du, dv = T[shared], H[shared]
    else:
        pairs = [divmod(k, n) for k in owner]
        pairs = [(u, v) for u, v in pairs if u < v and v * n + u in owner
                 and (candidates is None or (u, v) in candidates)]
        du = np.array([u for u, _ in pairs], dtype=np.int64)
        dv = np.array([v for _, v in pairs], dtype=np.int64)
    ends = None if candidates is None else set(du.tolist()) | set(dv.tolist())
    reflex = _reflex_corners(V, T, H, tol, ends)
    marks = np.zeros(n, dtype=np.int64)
    marks[list(reflex)] = 1
    length = list(map(hypot, (V[du, 0] - V[dv, 0]).tolist(), (V[du, 1] - V[dv, 1]).tolist()))
    # lengths equal within the map's tolerance are a tie (kept in the table's order): their
    # round-off differs with the map's units and position, and must not decide the cells
    key = np.floor(np.array(length, dtype=float) / max(tol, 1e-300))
    order = np.lexsort((-key, marks[du] + marks[dv]))
    return list(zip(du[order].tolist(), dv[order].tolist(), strict=True))


def merge_convex(vertices: np.ndarray, cells, tol: float,
                 candidates: set[tuple[int, int]] | None = None) -> list[tuple[int, ...]]:
    """Hertel-Mehlhorn: remove shared edges while both cells merge into a strictly convex one.

    Merging only ever widens angles, so an edge that cannot be removed now never can later:
    one pass over the shared edges is enough. The order decides how many cells remain: an
    edge is only ever needed at a reflex corner, and one between two reflex corners can
    resolve both, so edges with fewer reflex end points are removed first (longest first
    among equals). ``candidates`` (undirected ``(min, max)`` pairs) restricts which shared
    edges may be removed.

    The turn tests are :func:`_turn`'s arithmetic written out in the loop (the same
    operations in the same order, so the same floats): this loop runs once per shared edge,
    ~35,000 times on a 6,000-cell map, and a call per test was half of its time.
    """
    V = np.asarray(vertices, dtype=float)
    pts = V.tolist()  # the floats of float(x), no numpy scalars
    cells = [list(c) for c in cells]
    alive = [True] * len(cells)
    T, H, ids = _edge_lists(cells)
    # the cell of each directed edge u -> v, keyed u * n + v (an int hashes faster than a
    # pair, and needs no tuple): in one call, ~70,000 edges on 6,000 cells
    n = len(V)
    owner = dict(zip((T * n + H).tolist(), ids, strict=True))
    diagonals = _merge_order(V, T, H, owner, candidates, tol)
    get = owner.get
    for u, v in diagonals:
        a, b = get(u * n + v), get(v * n + u)
        if a is None or b is None or a == b:
            continue
        ca, cb = cells[a], cells[b]
        ia, ib = ca.index(v), cb.index(u)
        # ca runs ... u v ..., cb runs ... v u ...: the merged cell turns at u from ca's
        # vertex before u to cb's vertex after u, and at v from cb's before v to ca's after v
        if not _turn(pts[ca[ia - 2]], pts[u], pts[cb[(ib + 1) % len(cb)]]) > tol:
            continue
        if not _turn(pts[cb[ib - 2]], pts[v], pts[ca[(ia + 1) % len(ca)]]) > tol:
            continue
        ra = ca[ia:] + ca[:ia]  # v ... u
        rb = cb[ib:] + cb[:ib]  # u ... v
        cells[a] = ra + rb[1:-1]
        alive[b] = False
        del owner[u * n + v], owner[v * n + u]
        for k in range(len(rb) - 1):
            owner[rb[k] * n + rb[k + 1]] = a
    return [tuple(c) for c, keep in zip(cells, alive, strict=True) if keep]


# ---------------------------------------------------------------------- sliver repair


def _by_size(cells) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The cells grouped by vertex count: ``{n: (positions in cells, (G, n) vertex ids)}``."""
    groups: dict[int, list[int]] = {}
    for i, c in enumerate(cells):
        groups.setdefault(len(c), []).append(i)
    return {n: (np.array(idx), np.array([cells[i] for i in idx], dtype=int))
            for n, idx in groups.items()}


def min_angles(vertices: np.ndarray, cells) -> np.ndarray:
    """The smallest interior angle of every cell, in degrees (the interior angles of all
    cells with as many vertices at once)."""
    out = np.empty(len(cells))
    for pos, ids in _by_size(cells).values():
        P = vertices[ids]  # (G, n, 2)
        a = np.roll(P, 1, axis=1) - P
        b = np.roll(P, -1, axis=1) - P
        cos = np.einsum("gij,gij->gi", a, b) / np.maximum(
            np.hypot(a[..., 0], a[..., 1]) * np.hypot(b[..., 0], b[..., 1]), 1e-300)
        out[pos] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)).min(axis=1))
    return out


def diameters(vertices: np.ndarray, cells) -> np.ndarray:
    """The longest distance between two vertices of every cell."""
    out = np.empty(len(cells))
    for pos, ids in _by_size(cells).values():
        P = vertices[ids]  # (G, n, 2)
        d = P[:, :, None, :] - P[:, None, :, :]
        out[pos] = np.hypot(d[..., 0], d[..., 1]).max(axis=(1, 2))
    return out


def _ring_ids(env: Environment, index: dict) -> list[tuple[np.ndarray, list[int]]]:
    """Every ring with the vertex-table ids of its vertices (a touch point, shared by two
    rings, has one id)."""
    return [(ring, [index[p] for p in map(tuple, ring.tolist())])
            for ring in [env.boundary, *(h.vertices for h in env.holes)]]


def _ring_edges(env: Environment) -> list[tuple[int, int]]:
    """The wall edges as pairs of vertex-table ids, in ring order (all rings at once)."""
    pts, _, _, nxt = ring_neighbours([env.boundary, *(h.vertices for h in env.holes)])
    index = _vertex_table(env)[1]
    ids = [index[p] for p in map(tuple, pts.tolist())]
    return list(zip(ids, [ids[k] for k in nxt.tolist()], strict=True))


def sliver_steiner_points(env: Environment, vertices: np.ndarray, cells, min_angle: float,
                          snap: float = 0.1) -> dict[tuple[int, int], list]:
    """Points to add on the walls so that the triangulation stops fanning slivers.

    For every ring vertex ``w`` of a cell with an angle below ``min_angle`` degrees, the
    nearest point ``p`` of the other walls (``w``'s own two edges excluded) is added when it
    lies inside a wall edge (not within ``snap`` of its length from an end), the edge's
    end points are both farther from ``p`` than ``w`` is (else the triangulation already
    has a good partner for ``w``), and the segment ``w p`` runs in the free space. The
    triangulation then joins ``w`` to ``p`` by a short edge across the gap instead of a
    long fan to a far corner."""
    ring_ids = len(_vertex_table(env)[0])
    bad = np.nonzero(min_angles(vertices, cells) < min_angle)[0]
    # ring vertex -> how far its slivers reach: the farthest vertex of a bad cell from it,
    # the bad cells with as many vertices at once (a maximum does not depend on the order)
    far_of = np.zeros(ring_ids)
    seen = np.zeros(ring_ids, dtype=bool)
    for _, ids in _by_size([cells[c] for c in bad]).values():
        P = vertices[ids]  # (G, n, 2)
        d = P[:, None, :, :] - P[:, :, None, :]  # [g, k, j] = P[g, j] - P[g, k]
        far = np.hypot(d[..., 0], d[..., 1]).max(axis=2)  # (G, n): from vertex k
        ring = ids < ring_ids
        np.maximum.at(far_of, ids[ring], far[ring])
        seen[ids[ring]] = True
    wanted = np.flatnonzero(seen).tolist()
    if not wanted:
        return {}
    reach = {w: float(far_of[w]) for w in wanted}
    edges = _ring_edges(env)
    E = np.array(edges)
    A, B = vertices[E[:, 0]], vertices[E[:, 1]]
    tree = shapely.STRtree(shapely.linestrings(np.stack([A, B], axis=1)))
    tol = env.tol
    # For every w at once: the walls nearer than its slivers' far end (the partner the fan
    # gave w). A query of many points returns, point by point, what a query of each
    # point alone returns (shapely runs the same query per point), in the same order.
    W = np.array(wanted)
    at, cand = tree.query(shapely.points(vertices[W]), predicate="dwithin",
                          distance=np.array([reach[w] for w in wanted]))
    keep = (E[cand, 0] != W[at]) & (E[cand, 1] != W[at])
    at, cand = at[keep], cand[keep]
    # the nearest point of each candidate edge's line, all pairs at once (the same
    # arithmetic, pair by pair, as one point at a time; each edge's direction and squared
    # length once, then gathered)
    d_edge = B - A
    L2_edge = np.einsum("ij,ij->i", d_edge, d_edge)
    keep = L2_edge[cand] > 0  # (cleaned rings have no such edge)
    at, cand = at[keep], cand[keep]
    d, L2 = d_edge[cand], L2_edge[cand]
    pw = vertices[W[at]]
    t = np.einsum("ij,ij->i", pw - A[cand], d) / L2
    P = A[cand] + t[:, None] * d
    dist = np.hypot(*(pw - P).T)
    ok = ((snap < t) & (t < 1 - snap) & (dist > 10 * tol)
          & (np.minimum(t, 1 - t) * np.sqrt(L2) > dist))
    best: dict[int, tuple] = {}  # position in wanted -> the nearest (the first of equals)
    for i in np.flatnonzero(ok).tolist():
        k = int(at[i])
        if k not in best or dist[i] < best[k][0] - tol:
            best[k] = (float(dist[i]), int(cand[i]), float(t[i]), P[i])
    if not best:
        return {}
    order = sorted(best)  # in the order of wanted, as one by one
    free = env.polygon
    shapely.prepare(free)
    segs = shapely.linestrings(np.stack([vertices[W[order]], [best[k][3] for k in order]], axis=1))
    found: dict[tuple[int, int], list[tuple[float, tuple[float, float]]]] = {}
    for k, inside in zip(order, shapely.covers(free, segs).tolist(), strict=True):
        if not inside:
            continue
        _, e, t_k, p = best[k]
        found.setdefault(edges[e], []).append((t_k, (float(p[0]), float(p[1]))))
    out = {}
    for edge, pts in found.items():
        pts.sort()
        keep, last = [], -1.0
        L = float(np.hypot(*(vertices[edge[1]] - vertices[edge[0]])))
        for t, p in pts:  # points that (nearly) coincide merge
            if (t - last) * L > 1e3 * tol:
                keep.append(p)
                last = t
        out[edge] = keep
    return out


# ------------------------------------------------------------------------ goal split


def _may_contain(vertices: np.ndarray, cells, g: np.ndarray, tol: float) -> np.ndarray:
    """Per cell: can ``g`` lie within ``tol`` of it, by :func:`halfspaces`' test
    ``b - a @ g >= -tol`` on every face? All cells with as many vertices at once, with a
    margin far above the rounding of either computation: only the cells it keeps are
    tested face by face, exactly as before, so the split does not depend on it (a NaN,
    from a zero-length face, keeps the cell too)."""
    out = np.ones(len(cells), dtype=bool)
    margin = tol + 1e-9 * (1.0 + float(np.abs(vertices).max(initial=0.0)) + float(np.abs(g).max()))
    for pos, ids in _by_size(cells).values():
        P = vertices[ids]  # (G, n, 2)
        d = np.roll(P, -1, axis=1) - P
        rel = g - P
        # outward normal (d_y, -d_x) of each face: b - a.g = -(normal . (g - p)) / |normal|
        slack = -(d[..., 1] * rel[..., 0] - d[..., 0] * rel[..., 1]) / np.hypot(d[..., 0], d[..., 1])
        out[pos] = ~(slack.min(axis=1) < -margin)
    return out


def split_at_goal(vertices: np.ndarray, cells, goal, tol: float, merge: bool = True,
                  where: str = "objective.goal"):
    """Make ``goal`` a strictly convex vertex of every cell containing it (FORMULATION 2).

    Returns ``(vertices, cells, goal_id)``. A goal on an existing vertex needs no split; a
    goal inside a cell or on an edge (shared or boundary) becomes a new vertex and each cell
    containing it is fanned from it. With ``merge``, the fan triangles of each split cell are
    merged back while the goal stays strictly convex.
    """
    g = np.asarray(goal, dtype=float)
    dist = np.hypot(*(vertices - g).T)
    nearest = int(np.argmin(dist))
    if dist[nearest] <= tol:
        return vertices, [tuple(c) for c in cells], nearest
    gid = len(vertices)
    out, fan_edges, touched = [], set(), False
    for c, maybe in zip(cells, _may_contain(vertices, cells, g, tol), strict=True):
        if not maybe:  # the goal is farther than tol outside one of its faces
            out.append(tuple(c))
            continue
        a, b = halfspaces(vertices[list(c)])
        slack = b - a @ g
        if slack.min() < -tol:
            out.append(tuple(c))
            continue
        touched = True
        on = [f for f in range(len(c)) if slack[f] <= tol]
        if len(on) > 1:
            # within tolerance of two face lines: at a sharp corner, the goal cannot be told
            # apart from the corner vertex (no strictly convex split exists), so it is that
            # vertex
            near = min(c, key=lambda v: float(np.hypot(*(vertices[v] - g))))
            return vertices, [tuple(cc) for cc in cells], int(near)
        ring = list(c)
        if on:
            e = on[0]
            ring = ring[: e + 1] + [gid] + ring[e + 1:]
            k = ring.index(gid)
            ring = ring[k + 1:] + ring[:k]  # the other vertices, in order, after the goal
            pairs = zip(ring[:-1], ring[1:], strict=True)
        else:
            pairs = zip(ring, ring[1:] + ring[:1], strict=True)
        for p, q in pairs:
            out.append((gid, p, q))
            fan_edges.add((min(gid, p), max(gid, p)))
    if not touched:
        raise GeometryError(f"point {fmt_point(g)} lies in no cell", where=where)
    vertices = np.vstack([vertices, g])
    if merge:
        out = merge_convex(vertices, out, tol, candidates=fan_edges)
    return vertices, out, gid


# ------------------------------------------------------------------------ user cells


def validate_user_cells(env: Environment, cells: list[tuple[str, np.ndarray]]):
    """Check the user's cells (``method: cells``): strictly convex, inside the free space,
    non-overlapping, covering it exactly and conforming. Returns ``(vertices, cells)``."""
    tol = env.tol
    env_vertices, _ = _vertex_table(env)
    rings = []
    for where, raw in cells:
        ring = np.asarray(raw, dtype=float)
        if len(ring) >= 2 and np.hypot(*(ring[0] - ring[-1])) <= tol:
            ring = ring[:-1]
        if len(ring) < 3:
            raise GeometryError(f"a cell needs at least 3 vertices, got {len(ring)}", where=where)
        if signed_area(ring) < 0:
            ring = ring[::-1]
        rings.append(ring)
    # Snap to the environment's vertices (which come first, so they win) and to each other.
    env_vertices, *rings = snap_across([env_vertices, *rings], tol)
    snapped = np.concatenate([env_vertices, *rings])
    index: dict[tuple[float, float], int] = {}
    for p in snapped:
        index.setdefault((float(p[0]), float(p[1])), len(index))
    vertices = np.array(list(index), dtype=float)
    id_cells = []
    for (where, _), ring in zip(cells, rings, strict=True):
        ids = [index[(float(x), float(y))] for x, y in ring]
        if len(set(ids)) != len(ids):
            raise GeometryError("a cell repeats a vertex", where=where)
        for k in range(len(ring)):
            u, v, w = ring[k - 1], ring[k], ring[(k + 1) % len(ring)]
            t = _turn(u, v, w)
            if t <= tol:
                kind = "collinear with its neighbours" if abs(t) <= tol else "a reflex corner"
                raise GeometryError(
                    f"vertex {fmt_point(v)} is {kind}; cells must be strictly convex "
                    "(every interior angle below 180 degrees)", where=where)
        id_cells.append(tuple(ids))
    free = env.polygon
    polys = [Polygon(r) for r in rings]
    eps = AREA_TOL * free.area
    for (where, _), p in zip(cells, polys, strict=True):
        outside = p.difference(free)
        if outside.area > eps:
            at = outside.representative_point()
            raise GeometryError(
                f"the cell extends outside the free space around {fmt_point((at.x, at.y))} "
                f"(area {fmt_num(outside.area)})", where=where)
    stree = shapely.STRtree(polys)
    left, right = stree.query(polys, predicate="intersects")
    for i, j in sorted({(min(a, b), max(a, b)) for a, b in zip(left, right, strict=True) if a != b}):
        inter = polys[i].intersection(polys[j])
        if inter.area > eps:
            at = inter.representative_point()
            raise GeometryError(
                f"cells {i} and {j} overlap around {fmt_point((at.x, at.y))} "
                f"(area {fmt_num(inter.area)})", where=cells[j][0])
    gap = free.difference(shapely.union_all(polys))
    if gap.area > eps:
        at = gap.representative_point()
        raise GeometryError(
            f"the cells leave part of the free space uncovered around {fmt_point((at.x, at.y))} "
            f"(area {fmt_num(gap.area)})", where="decomposition.cells")
    _check_conforming(vertices, id_cells, tol, [w for w, _ in cells])
    return vertices, id_cells


def _check_conforming(vertices, cells, tol, wheres) -> None:
    """Every vertex lying on a cell's edge must be an end point of that edge."""
    segs, owner = [], []
    for ci, c in enumerate(cells):
        for f in range(len(c)):
            segs.append((vertices[c[f]], vertices[c[(f + 1) % len(c)]]))
            owner.append((ci, f))
    lines = shapely.linestrings(np.array(segs))
    pts = shapely.points(vertices)
    p_idx, s_idx = shapely.STRtree(lines).query(pts, predicate="dwithin", distance=tol)
    for pi, si in zip(p_idx, s_idx, strict=True):
        ci, f = owner[si]
        c = cells[ci]
        if pi in (c[f], c[(f + 1) % len(c)]):
            continue
        a, b = segs[si]
        raise GeometryError(
            f"vertex {fmt_point(vertices[pi])} lies inside edge {fmt_point(a)}-{fmt_point(b)} "
            f"of cell {ci} but is not one of its vertices: the partition is not conforming "
            "(split that edge there)", where=wheres[ci])


# --------------------------------------------------------------------------- driver


def _steiner_anchors(env: Environment, vertices: np.ndarray, steiner: dict) -> tuple:
    out, vid = [], len(_vertex_table(env)[0])
    for (a, b), pts in steiner.items():
        L2 = float(np.sum((vertices[b] - vertices[a]) ** 2))
        for _ in pts:
            t = float((vertices[vid] - vertices[a]) @ (vertices[b] - vertices[a])) / L2
            out.append(Anchor(vid, a, b, t))
            vid += 1
    return tuple(out)


def decompose(env: Environment, method: str = "auto", goal=None,
              user_cells: list[tuple[str, np.ndarray]] | None = None,
              min_angle: float = 0.0, max_cell_diameter: float | None = None,
              goal_radius: float | str | None = None,
              goal_radius_limit: float | None = None) -> Decomposition:
    """The decompose stage (pure): environment -> strictly convex conforming cells.

    ``min_angle`` (degrees, not for user cells): when a cell has a smaller angle, Steiner
    points are added on the walls (:func:`sliver_steiner_points`) and the free space is
    triangulated and merged once more. ``max_cell_diameter``: cells with a longer diagonal
    are halved across it (neighbours fanned to stay conforming) until none is left.
    ``goal_radius`` (``auto`` or a length; None: the goal is a vertex): the cells around the
    goal then give up a goal region (FORMULATION 4e, :mod:`.goal_region`), the last cell."""
    if method not in METHODS:
        raise GeometryError(f"unknown method '{method}' (use one of {', '.join(METHODS)})",
                            where="decomposition.method")
    if method == "cells":
        if not user_cells:
            raise GeometryError("method 'cells' needs a list of cells",
                                where="decomposition.cells")
        vertices, cells = validate_user_cells(env, user_cells)
    anchors: tuple = ()
    if method != "cells":
        vertices, cells = triangulate(env)
        if method == "auto":
            cells = merge_convex(vertices, cells, env.tol)
        if min_angle > 0:
            steiner = sliver_steiner_points(env, vertices, cells, min_angle)
            if steiner:
                vertices, cells = triangulate(env, steiner)
                if method == "auto":
                    cells = merge_convex(vertices, cells, env.tol)
                anchors = _steiner_anchors(env, vertices, steiner)
    goal_id = None
    if goal is not None and goal_radius is None:
        vertices, cells, goal_id = split_at_goal(vertices, cells, goal, env.tol,
                                                 merge=method != "triangles")
    dec = Decomposition(vertices=vertices, cells=tuple(tuple(int(i) for i in c) for c in cells),
                        method=method, goal_vertex=goal_id, anchors=anchors,
                        wall_points=len(anchors))
    if max_cell_diameter is not None:
        dec = limit_diameter(dec, max_cell_diameter, env.tol)
    if goal is not None and goal_radius is not None:
        dec = _with_goal_region(env, dec, goal, goal_radius, goal_radius_limit,
                                max_cell_diameter, merge=method != "triangles")
    return dec


def _with_goal_region(env: Environment, dec: Decomposition, goal, radius, limit: float | None,
                      max_cell_diameter: float | None, merge: bool = True) -> Decomposition:
    """``dec`` (with no goal vertex) with the goal region carved out (:mod:`.goal_region`);
    ``limit``: the largest radius ``auto`` may take; with ``max_cell_diameter`` the region
    is at most that wide and the cells around it are halved again (never across the region's
    faces)."""
    from .goal_region import carve_goal_region
    from .robot import clearance

    table, _ = _vertex_table(env)
    lo = table.min(axis=0)
    extent = float(np.max(np.ptp(table, axis=0)))
    caps = [c for c in (limit, None if max_cell_diameter is None else 0.5 * max_cell_diameter)
            if c is not None]
    vertices, cells, r, kept = carve_goal_region(
        dec.vertices, dec.cells, goal, radius,
        clearance(env.polygon, np.asarray([goal], dtype=float)), env.tol, lo,
        extent, cap=min(caps) if caps else None, merge=merge)
    new_id = {int(old): i for i, old in enumerate(kept) if old >= 0}
    anchors = tuple(Anchor(new_id[a.vertex], new_id[a.a], new_id[a.b], a.t) for a in dec.anchors
                    if a.vertex in new_id and a.a in new_id and a.b in new_id)
    walls = sum(1 for a in dec.anchors[:dec.wall_points] if a.vertex in new_id)
    out = Decomposition(vertices=vertices, cells=tuple(tuple(int(i) for i in c) for c in cells),
                        method=dec.method, goal_vertex=None, anchors=anchors, wall_points=walls,
                        goal_point=(float(goal[0]), float(goal[1])), goal_radius=float(r))
    if max_cell_diameter is not None:
        out = limit_diameter(out, max_cell_diameter, env.tol)
    return out


def _beside_region(dec: Decomposition, c: int, region: int | None, cut):
    """``cut`` of cell ``c``, or, when it would cross a face the cell shares with the goal
    region (and so put a vertex on the region), the cut parallel to that face half-way
    through the cell."""
    from .split import Cut

    if region is None:
        return cut
    G = dec.cells[region]
    cell = dec.cells[c]
    w = np.asarray(cut.normal, dtype=float)
    for k in range(len(cell)):
        u, v = cell[k], cell[(k + 1) % len(cell)]
        if (v, u) not in zip(G, G[1:] + G[:1], strict=True):
            continue
        su, sv = (w @ dec.vertices[u] - cut.offset, w @ dec.vertices[v] - cut.offset)
        if su * sv >= 0:
            continue  # the cut does not cross the shared face
        d = dec.vertices[v] - dec.vertices[u]
        n = np.array([-d[1], d[0]]) / float(np.hypot(*d))  # into the cell (CCW: left)
        depth = float(np.max((dec.cell_vertices(c) - dec.vertices[u]) @ n))
        return Cut(c, (float(n[0]), float(n[1])), float(n @ dec.vertices[u] + 0.5 * depth))
    return cut


#: Halving rounds of :func:`limit_diameter` at most (each halves the longest cells).
MAX_HALVINGS = 40


def limit_diameter(dec: Decomposition, limit: float, tol: float) -> Decomposition:
    """Halve every cell whose longest diagonal exceeds ``limit`` across that diagonal, and
    repeat (``decomposition.max_cell_diameter``)."""
    from .split import halving_cut, split

    for _ in range(MAX_HALVINGS):
        region = dec.goal_cell  # a goal region is never cut, nor given a vertex on a face
        cuts = [_beside_region(dec, c, region, halving_cut(c, dec.cell_vertices(c)))
                for c in range(len(dec.cells))
                if c != region and diameter(dec.cell_vertices(c))[0] > limit]
        if not cuts:
            return dec
        res = split(dec, cuts, tol)
        if not res.cut_cells:
            return dec
        dec = res.decomposition
    return dec


def reflex_vertices(env: Environment) -> int:
    """Number of reflex corners of the free space (each ring is stored with the free space on
    its left, so a right turn is reflex). A touch point counts once per ring through it.

    The turns of all rings at once (:func:`_turn`'s arithmetic with numpy's ``hypot``, which
    may differ from ``math.hypot`` in the last bit: a turn within a relative 1e-12 of
    ``-tol`` is decided by :func:`_turn` itself)."""
    pv, _, prv, nxt = ring_neighbours([env.boundary, *(h.vertices for h in env.holes)])
    pu, pw = pv[prv], pv[nxt]
    dx, dy = pw[:, 0] - pu[:, 0], pw[:, 1] - pu[:, 1]
    length = np.hypot(dx, dy)
    with np.errstate(divide="ignore", invalid="ignore"):
        turn = np.where(length == 0.0, 0.0,
                        -(dx * (pv[:, 1] - pu[:, 1]) - dy * (pv[:, 0] - pu[:, 0])) / length)
    tol = env.tol
    close = np.abs(turn + tol) <= 1e-12 * (np.abs(turn) + tol)
    return int(((turn < -tol) & ~close).sum()) + sum(
        _turn(pu[k], pv[k], pw[k]) < -tol for k in np.flatnonzero(close).tolist())


def cell_count_lower_bound(env: Environment) -> int:
    """Lower bound ``max(1, ceil(r/2) + 1 - h)`` on a convex partition by diagonals."""
    r = reflex_vertices(env)
    return max(1, -(-r // 2) + 1 - len(env.holes))


def quality(env: Environment, dec: Decomposition) -> dict:
    """Cell quality of a decomposition: the smallest angle (degrees) over all cells and the
    median of the cells' smallest angles, the largest aspect ratio ``diameter^2 / area``
    (2 for a square, larger for slivers), the Steiner points on the walls, and the cell
    count against the lower bound of convex partitions by diagonals (Hertel-Mehlhorn
    guarantees at most 4 times the optimum without Steiner points)."""
    mins = min_angles(dec.vertices, dec.cells)
    diam = diameters(dec.vertices, dec.cells)
    aspect = diam * diam / np.maximum(np.asarray(dec.areas, dtype=float), 1e-300)
    r = reflex_vertices(env)
    bound = cell_count_lower_bound(env)
    return {"cells": len(dec.cells), "min_angle_deg": float(mins.min()),
            "median_min_angle_deg": float(np.median(mins)),
            "cells_below_5_deg": int((mins < 5).sum()),
            "max_aspect_ratio": float(max(aspect)), "reflex_vertices": r,
            "cells_per_reflex_vertex": len(dec.cells) / r if r else None,
            "lower_bound": bound, "cells_over_bound": len(dec.cells) / bound,
            "wall_points": dec.wall_points}
