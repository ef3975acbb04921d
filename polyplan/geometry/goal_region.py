"""The goal region (FORMULATION 4e): a strictly convex cell ``G`` with the goal in its
interior, carved out of a decomposition.

* **The shape.** ``G`` is the regular polygon with :data:`SIDES` sides inscribed in the
  circle of radius ``r`` about the goal ``g`` (a vertex at angle 0): strictly convex, with
  ``g`` interior and an inradius of ``r cos(pi / SIDES)``.
* **The radius.** ``goal_radius: auto`` is :data:`AUTO_FRACTION` of the goal's clearance (its
  distance to the nearest wall). A radius given by the map must be below
  :data:`MAX_FRACTION` of the clearance, so that ``G`` lies in the free space with room to
  the walls; otherwise the error names the clearance.
* **The neighbours.** The cells that come within :data:`REACH` ``r`` of ``G`` are taken out,
  and the region they covered, minus ``G``, is triangulated again (constrained Delaunay, on
  the decomposition's canonical grid) and merged into strictly convex cells (Hertel-Mehlhorn,
  ``decompose.merge_convex``), but for the triangle on each of ``G``'s faces, which stays
  whole: its exit is that face (a cell reaching far from a short exit has little room). No
  point is added: that region's outer boundary keeps every vertex it had, so the cells
  outside it, which share those faces, stay conforming; ``G``'s faces are faces of the new
  cells, whole. Every other cell is unchanged.

The new cells take the place of the first cell taken out, ``G`` is the last cell, and the
vertices no cell uses any more (a point inside the re-triangulated region) are dropped.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import Polygon

from ..errors import GeometryError
from .polygon import fmt_num, fmt_point

#: the region's number of sides (inradius ``r cos(pi / 8)``, 0.92 r)
SIDES = 8
#: ``goal_radius: auto`` is this fraction of the goal's clearance to the walls
AUTO_FRACTION = 0.5
#: a map's ``goal_radius`` is below this fraction of the clearance
MAX_FRACTION = 0.9
#: cells within this many radii of the region are decomposed again around it (so that the
#: region's corners are at least that far from every face that stays)
REACH = 0.25


def region_radius(radius: float | str, clearance: float, g: np.ndarray, tol: float,
                  where: str = "objective.goal_radius", cap: float | None = None) -> float:
    """The radius of the region: ``auto``'s (at most ``cap``: what the gains can drive, half
    of ``decomposition.max_cell_diameter``), or the map's checked against the clearance and
    ``cap``."""
    if not clearance > tol:
        raise GeometryError(
            f"the goal {fmt_point(g)} is on a wall: a goal region needs free space all around "
            "the goal (move the goal into the free space, or use 'design: paper')",
            where="objective.goal")
    if radius == "auto":
        return AUTO_FRACTION * clearance if cap is None else min(AUTO_FRACTION * clearance, cap)
    r = float(radius)
    if cap is not None and r > cap:
        raise GeometryError(f"{fmt_num(r)} is wider than decomposition.max_cell_diameter allows "
                            f"(the region is 2 x goal_radius across and never cut); use at most "
                            f"{fmt_num(cap)}", where=where)
    if not r < MAX_FRACTION * clearance:
        raise GeometryError(
            f"{fmt_num(r)} does not fit: the goal {fmt_point(g)} is {fmt_num(clearance)} from "
            f"the nearest wall; use at most {fmt_num(MAX_FRACTION * clearance)}, or 'auto' "
            f"({fmt_num(AUTO_FRACTION * clearance)})", where=where)
    return r


def region_ring(g: np.ndarray, r: float) -> np.ndarray:
    """The region's vertices, counter-clockwise."""
    t = 2.0 * math.pi * np.arange(SIDES) / SIDES
    return np.asarray(g, dtype=float) + r * np.column_stack([np.cos(t), np.sin(t)])


def _boundary_rings(cells) -> list[list[int]]:
    """The boundary of the union of ``cells`` (CCW vertex-id lists): its directed edges are
    the cells' edges whose reverse is no cell's edge, chained."""
    edges = {}
    for cell in cells:
        for k in range(len(cell)):
            edges[(cell[k], cell[(k + 1) % len(cell)])] = True
    nxt = {}
    for u, v in edges:
        if (v, u) not in edges:
            if u in nxt:  # two boundary edges leave one vertex: the union touches itself
                raise GeometryError("the cells around the goal touch at a single point; "
                                    "give objective.goal_radius a smaller value",
                                    where="objective.goal_radius")
            nxt[u] = v
    rings, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        ring, u = [], start
        while u not in seen:
            seen.add(u)
            ring.append(u)
            u = nxt[u]
        rings.append(ring)
    return rings


def carve_goal_region(vertices: np.ndarray, cells, goal, radius: float | str,
                      clearance: float, tol: float, lo: np.ndarray, extent: float,
                      cap: float | None = None, merge: bool = True):
    """The decomposition ``(vertices, cells)`` with the goal region carved out.

    ``clearance``: the goal's distance to the walls; ``lo``, ``extent``: the canonical grid
    of the map (``decompose.canonical_points``); ``cap``: the largest radius (``auto`` takes
    at most it); ``merge``: the new triangles merged into convex cells (not for ``method:
    triangles``). Returns ``(vertices, cells, r, kept)``: the
    region is the last cell, ``r`` its radius, and ``kept`` the old id of every vertex of
    the new table (the region's ``SIDES`` new vertices, last, have -1)."""
    from .decompose import canonical_points, merge_convex

    g = np.asarray(goal, dtype=float)
    r = region_radius(radius, clearance, g, tol, cap=cap)
    ring = region_ring(g, r)
    G = Polygon(ring)
    near = G.buffer(REACH * r, quad_segs=4)
    polys = [Polygon(vertices[list(c)]) for c in cells]
    taken = [c for c, p in enumerate(polys) if p.intersects(near)]
    rings = _boundary_rings([cells[c] for c in taken])
    areas = [Polygon(vertices[rg]).area if len(rg) >= 3 else 0.0 for rg in rings]
    outer = int(np.argmax(areas))
    holes = [rg for i, rg in enumerate(rings) if i != outer]
    V = np.vstack([vertices, ring])
    gids = list(range(len(vertices), len(V)))
    # triangulate on the canonical grid, as the decomposition does: the same cells in
    # every unit system
    can = canonical_points(V, lo, extent)
    shell = can[rings[outer]]
    interiors = [can[gids]] + [can[h] for h in holes]
    region = Polygon(shell, interiors)
    if not region.is_valid or not Polygon(vertices[rings[outer]]).contains(G):
        raise GeometryError(f"the goal region about {fmt_point(g)} does not fit between the "
                            "cells around it; give objective.goal_radius a smaller value",
                            where="objective.goal_radius")
    tris = shapely.constrained_delaunay_triangles(region)
    coords = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3]
    used = sorted(set(rings[outer]).union(gids, *holes))
    keys = {(float(can[i, 0]), float(can[i, 1])): i for i in used}
    try:
        ids = np.array([[keys[(float(x), float(y))] for x, y in t] for t in coords], dtype=int)
    except KeyError as err:  # GEOS never adds points
        raise RuntimeError("the triangulation around the goal added a vertex") from err
    a, b, c = V[ids[:, 0]], V[ids[:, 1]], V[ids[:, 2]]
    ccw = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) > 0
    ids[~ccw] = ids[~ccw][:, [0, 2, 1]]
    new = [tuple(t) for t in ids.tolist()]
    if merge:  # the triangles on the region's faces stay whole: their exits are the faces
        gset = set(gids)
        on_g = [sum(v in gset for v in t) == 2 for t in new]
        edges = set()
        for t, touching in zip(new, on_g, strict=True):
            if not touching:
                edges.update((min(t[k], t[(k + 1) % 3]), max(t[k], t[(k + 1) % 3]))
                             for k in range(3))
        edges -= {e for t, touching in zip(new, on_g, strict=True) if touching
                  for e in ((min(t[k], t[(k + 1) % 3]), max(t[k], t[(k + 1) % 3]))
                            for k in range(3))}
        new = merge_convex(V, new, tol, candidates=edges)
    out: list[tuple[int, ...]] = []
    for k, cell in enumerate(cells):
        if k == taken[0]:
            out.extend(new)
        elif k not in taken:
            out.append(tuple(cell))
    out.append(tuple(gids))
    _check_strict(V, [*new, out[-1]], tol, g)
    # drop the vertices no cell uses (inside the region triangulated again)
    live = np.zeros(len(V), dtype=bool)
    for cell in out:
        live[list(cell)] = True
    new_id = np.cumsum(live) - 1
    kept = np.r_[np.arange(len(vertices)), np.full(SIDES, -1)][live]
    cells_out = [tuple(int(new_id[v]) for v in cell) for cell in out]
    return V[live], cells_out, r, kept


def _check_strict(vertices: np.ndarray, cells, tol: float, g: np.ndarray) -> None:
    """Every new cell is strictly convex (``merge_convex`` merges only so, and the
    triangles are: a failure here is a degenerate triangle)."""
    from .decompose import _turn

    for cell in cells:
        P = vertices[list(cell)]
        for k in range(len(P)):
            if _turn(P[k - 1], P[k], P[(k + 1) % len(P)]) <= tol:
                raise GeometryError(
                    f"the goal region about {fmt_point(g)} would make a cell with a flat "
                    f"corner at {fmt_point(P[k])}; give objective.goal_radius another value",
                    where="objective.goal_radius")

