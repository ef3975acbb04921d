"""The simple, one-at-a-time forms of the geometry that polyplan computes in bulk.

Each function here is the code polyplan ran before the bulk version replaced it, kept as
it was (loops over cells, edges, points): the tests in ``test_bulk_geometry.py`` check that
the bulk versions give exactly these results (the same cells in the same order, the same
floats), so that a speed-up cannot change a map's artifacts.
"""

from __future__ import annotations

import math
from math import hypot

import networkx as nx
import numpy as np
import shapely
from shapely.geometry import LineString

from polyplan.errors import GeometryError
from polyplan.geometry.decompose import (
    _ring_edges,
    _vertex_table,
    min_angles,
)
from polyplan.geometry.polygon import fmt_point, halfspaces, signed_area


def turn(pu, pv, pw) -> float:
    dx, dy = pw[0] - pu[0], pw[1] - pu[1]
    length = hypot(dx, dy)
    if length == 0.0:
        return 0.0
    return -(dx * (pv[1] - pu[1]) - dy * (pv[0] - pu[0])) / length


def reflex_corners(pts, owner, tol) -> set[int]:
    nxt = {}
    for (u, v) in owner:
        if (v, u) not in owner:
            nxt.setdefault(u, []).append(v)
    prv = {}
    for u, vs in nxt.items():
        for v in vs:
            prv.setdefault(v, []).append(u)
    out = set()
    for v, ws in nxt.items():
        for u in prv.get(v, ()):
            for w in ws:
                if turn(pts[u], pts[v], pts[w]) < -tol:
                    out.add(v)
    return out


def merge_convex(vertices, cells, tol, candidates=None) -> list[tuple[int, ...]]:
    pts = [(float(x), float(y)) for x, y in vertices]
    cells = [list(c) for c in cells]
    alive = [True] * len(cells)
    owner: dict[tuple[int, int], int] = {}
    for ci, c in enumerate(cells):
        for k in range(len(c)):
            owner[(c[k], c[(k + 1) % len(c)])] = ci
    diagonals = [(u, v) for (u, v) in owner if u < v and (v, u) in owner
                 and (candidates is None or (u, v) in candidates)]
    reflex = reflex_corners(pts, owner, tol)
    # lengths equal within the tolerance are a tie (issue 22: their round-off depends on
    # the map's units), kept in the order of the edge table
    diagonals.sort(key=lambda e: ((e[0] in reflex) + (e[1] in reflex),
                                  -math.floor(hypot(pts[e[0]][0] - pts[e[1]][0],
                                                    pts[e[0]][1] - pts[e[1]][1])
                                              / max(tol, 1e-300))))
    for u, v in diagonals:
        a, b = owner.get((u, v)), owner.get((v, u))
        if a is None or b is None or a == b:
            continue
        ca, cb = cells[a], cells[b]
        ia, ib = ca.index(v), cb.index(u)
        ra = ca[ia:] + ca[:ia]
        rb = cb[ib:] + cb[:ib]
        if (turn(pts[ra[-2]], pts[u], pts[rb[1]]) > tol
                and turn(pts[rb[-2]], pts[v], pts[ra[1]]) > tol):
            cells[a] = ra + rb[1:-1]
            alive[b] = False
            del owner[(u, v)], owner[(v, u)]
            for k in range(len(rb) - 1):
                owner[(rb[k], rb[k + 1])] = a
    return [tuple(c) for c, keep in zip(cells, alive, strict=True) if keep]


def sliver_steiner_points(env, vertices, cells, min_angle, snap=0.1) -> dict:
    ring_ids = len(_vertex_table(env)[0])
    bad = np.nonzero(min_angles(vertices, cells) < min_angle)[0]
    reach: dict[int, float] = {}
    for c in bad:
        P = vertices[list(cells[c])]
        for v in cells[c]:
            if v < ring_ids:
                far = float(np.hypot(*(P - vertices[v]).T).max())
                reach[v] = max(reach.get(v, 0.0), far)
    wanted = sorted(reach)
    if not wanted:
        return {}
    edges = _ring_edges(env)
    E = np.array(edges)
    A, B = vertices[E[:, 0]], vertices[E[:, 1]]
    tree = shapely.STRtree(shapely.linestrings(np.stack([A, B], axis=1)))
    free = env.polygon
    shapely.prepare(free)
    tol = env.tol
    found: dict = {}
    for w in wanted:
        pw = vertices[w]
        cand = tree.query(shapely.points(pw), predicate="dwithin", distance=reach[w])
        cand = cand[(E[cand, 0] != w) & (E[cand, 1] != w)]
        if not len(cand):
            continue
        d = B[cand] - A[cand]
        L2 = np.einsum("ij,ij->i", d, d)
        cand, d, L2 = cand[L2 > 0], d[L2 > 0], L2[L2 > 0]
        t = np.einsum("ij,ij->i", pw - A[cand], d) / L2
        P = A[cand] + t[:, None] * d
        dist = np.hypot(*(pw - P).T)
        ok = ((snap < t) & (t < 1 - snap) & (dist > 10 * tol)
              & (np.minimum(t, 1 - t) * np.sqrt(L2) > dist))
        best = None
        for i in np.flatnonzero(ok):
            if best is None or dist[i] < best[0] - tol:
                best = (float(dist[i]), int(cand[i]), float(t[i]), P[i])
        if best is None:
            continue
        dist, e, t, p = best
        if not free.covers(LineString([pw, p])):
            continue
        found.setdefault(edges[e], []).append((t, (float(p[0]), float(p[1]))))
    out = {}
    for edge, pts in found.items():
        pts.sort()
        keep, last = [], -1.0
        L = float(np.hypot(*(vertices[edge[1]] - vertices[edge[0]])))
        for t, p in pts:
            if (t - last) * L > 1e3 * tol:
                keep.append(p)
                last = t
        out[edge] = keep
    return out


def split_at_goal(vertices, cells, goal, tol, merge=True, where="objective.goal"):
    g = np.asarray(goal, dtype=float)
    dist = np.hypot(*(vertices - g).T)
    nearest = int(np.argmin(dist))
    if dist[nearest] <= tol:
        return vertices, [tuple(c) for c in cells], nearest
    gid = len(vertices)
    out, fan_edges, touched = [], set(), False
    for c in cells:
        a, b = halfspaces(vertices[list(c)])
        slack = b - a @ g
        if slack.min() < -tol:
            out.append(tuple(c))
            continue
        touched = True
        on = [f for f in range(len(c)) if slack[f] <= tol]
        if len(on) > 1:
            near = min(c, key=lambda v: float(np.hypot(*(vertices[v] - g))))
            return vertices, [tuple(cc) for cc in cells], int(near)
        ring = list(c)
        if on:
            e = on[0]
            ring = ring[: e + 1] + [gid] + ring[e + 1:]
            k = ring.index(gid)
            ring = ring[k + 1:] + ring[:k]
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


def areas(dec) -> np.ndarray:
    return np.array([signed_area(dec.cell_vertices(c)) for c in range(len(dec.cells))])


def centroids(dec) -> np.ndarray:
    out = np.empty((len(dec.cells), 2))
    for c in range(len(dec.cells)):
        p = dec.cell_vertices(c)
        q = np.roll(p, -1, axis=0)
        o = p[0]
        p, q = p - o, q - o
        w = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
        out[c] = o + ((p + q) * w[:, None]).sum(axis=0) / (3.0 * w.sum())
    return out


def adjacency_graph(dec) -> nx.Graph:
    g = nx.Graph()
    g.add_nodes_from(range(len(dec.cells)))
    cen = dec.centroids
    for a in dec.adjacency:
        m = dec.face_midpoint(a.i, a.face_i)
        w = float(np.hypot(*(cen[a.i] - m)) + np.hypot(*(cen[a.j] - m)))
        g.add_edge(a.i, a.j, weight=w, face={a.i: a.face_i, a.j: a.face_j})
    return g


def node_rings(rings: list[np.ndarray], tol: float) -> list[np.ndarray]:
    """Insert into each ring the vertices of *other* rings that lie inside one of its edges,
    so that rings which touch at a point share that point as a vertex."""
    segs, owner = [], []
    for r_id, r in enumerate(rings):
        nxt = np.roll(r, -1, axis=0)
        for e in range(len(r)):
            segs.append((r[e], nxt[e]))
            owner.append((r_id, e))
    if not segs:
        return rings
    seg_arr = np.array(segs)
    lines = shapely.linestrings(seg_arr)
    tree = shapely.STRtree(lines)
    all_pts = [(r_id, p) for r_id, r in enumerate(rings) for p in r]
    pts = shapely.points(np.array([p for _, p in all_pts]))
    p_idx, s_idx = tree.query(pts, predicate="dwithin", distance=tol)
    inserts: dict[tuple[int, int], list[np.ndarray]] = {}
    for pi, si in zip(p_idx, s_idx, strict=True):
        r_id, p = all_pts[pi]
        sr, se = owner[si]
        if sr == r_id:
            continue
        a, b = seg_arr[si]
        if np.hypot(*(p - a)) <= tol or np.hypot(*(p - b)) <= tol:
            continue
        inserts.setdefault((sr, se), []).append(p)
    if not inserts:
        return rings
    out = []
    for r_id, r in enumerate(rings):
        new = []
        for e in range(len(r)):
            new.append(r[e])
            extra = inserts.get((r_id, e))
            if extra:
                a = r[e]
                d = r[(e + 1) % len(r)] - a
                extra = sorted({tuple(p) for p in extra}, key=lambda p: np.dot(np.subtract(p, a), d))
                new.extend(np.array(extra))
        out.append(np.array(new))
    return out


def signed_area_of(ring) -> float:
    return signed_area(ring)


def reflex_vertices(env) -> int:
    count = 0
    for ring in [env.boundary, *(h.vertices for h in env.holes)]:
        n = len(ring)
        for k in range(n):
            if turn(ring[k - 1], ring[k], ring[(k + 1) % n]) < -env.tol:
                count += 1
    return count
