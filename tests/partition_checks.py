"""Independent checks of a cell partition (no polyplan geometry code is used here)."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Point, Polygon


def shoelace(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def assert_valid_partition(free: Polygon, vertices: np.ndarray, cells, tol: float):
    """Every cell CCW and strictly convex, conforming, areas summing to the free area and the
    union equal to it (relative 1e-9)."""
    vertices = np.asarray(vertices, dtype=float)
    directed = {}
    for ci, cell in enumerate(cells):
        assert len(set(cell)) == len(cell) >= 3, f"cell {ci} repeats a vertex: {cell}"
        p = vertices[list(cell)]
        assert shoelace(p) > 0, f"cell {ci} is not counter-clockwise"
        n = len(p)
        for k in range(n):
            u, v, w = p[k - 1], p[k], p[(k + 1) % n]
            d = w - u
            dist = -(d[0] * (v[1] - u[1]) - d[1] * (v[0] - u[0])) / np.hypot(*d)
            assert dist > tol, f"cell {ci} is not strictly convex at {v} (turn {dist})"
        for k in range(n):
            e = (cell[k], cell[(k + 1) % n])
            assert e not in directed, f"edge {e} is used twice in the same direction"
            directed[e] = ci
    # conforming: an edge is either shared whole with one other cell or on the boundary
    ring_lines = shapely.union_all([free.exterior, *free.interiors])
    for (u, v), ci in directed.items():
        if (v, u) in directed:
            continue
        mid = Point(0.5 * (vertices[u] + vertices[v]))
        assert ring_lines.distance(mid) <= 10 * tol, (
            f"edge {vertices[u]}-{vertices[v]} of cell {ci} is neither shared whole nor on "
            "the boundary: the partition is not conforming")
    # no vertex strictly inside an edge
    used = sorted({i for c in cells for i in c})
    pts = vertices[used]
    for (u, v), ci in directed.items():
        a, b = vertices[u], vertices[v]
        d = b - a
        L = np.hypot(*d)
        t = ((pts - a) @ d) / L**2
        dist = np.abs(d[0] * (pts[:, 1] - a[1]) - d[1] * (pts[:, 0] - a[0])) / L
        inside = (t > 1e-9) & (t < 1 - 1e-9) & (dist <= tol)
        assert not inside.any(), f"vertex {pts[inside][0]} lies inside edge {a}-{b} of cell {ci}"
    # areas and union
    polys = [Polygon(vertices[list(c)]) for c in cells]
    total = sum(shoelace(vertices[list(c)]) for c in cells)
    assert abs(total - free.area) <= 1e-9 * free.area, (total, free.area)
    union = shapely.union_all(polys)
    assert union.symmetric_difference(free).area <= 1e-9 * free.area
