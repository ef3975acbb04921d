"""Hypothesis strategies: random polygons with random holes, including holes that touch
each other or the outer ring at a point, and rings with collinear runs and duplicates."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st
from shapely.geometry import Polygon

from polyplan.geometry import RingInput


def _star(center, radius, n, angles, radii):
    order = np.sort(np.asarray(angles))
    return np.array([[center[0] + radius * r * math.cos(a), center[1] + radius * r * math.sin(a)]
                     for a, r in zip(order, radii, strict=True)])


@st.composite
def star_ring(draw, center, radius, min_n=3, max_n=10):
    n = draw(st.integers(min_n, max_n))
    # one angle per sector of 2 pi / n, jittered: sorted, distinct, and every gap below pi,
    # so the star polygon is simple and contains its centre
    jitter = draw(st.lists(st.floats(0, 0.45), min_size=n, max_size=n))
    angles = [(k + j) * 2 * math.pi / n for k, j in enumerate(jitter)]
    radii = draw(st.lists(st.floats(0.45, 1.0), min_size=n, max_size=n))
    return _star(center, radius, n, angles, radii)


@st.composite
def with_noise(draw, ring):
    """Insert collinear points on some edges and repeat some vertices."""
    out = []
    for k in range(len(ring)):
        a, b = ring[k], ring[(k + 1) % len(ring)]
        out.append(a)
        if draw(st.integers(0, 3)) == 0:
            out.append(a.copy())  # duplicate
        m = draw(st.integers(0, 3))
        for j in range(1, m + 1):  # collinear run
            out.append(a + (b - a) * j / (m + 1))
    if draw(st.booleans()):
        out.append(ring[0].copy())  # explicitly closed ring
    return np.array(out)


def _inward_triangle(apex, direction, size):
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    nrm = np.array([-d[1], d[0]])
    base = apex + d * size
    return np.array([apex, base + nrm * size * 0.5, base - nrm * size * 0.5])


@st.composite
def environments(draw, max_holes=4, touching=True):
    """(boundary RingInput, [hole RingInput]) with a valid free space (up to touch points)."""
    cx, cy = draw(st.floats(-50, 50)), draw(st.floats(-50, 50))
    scale = draw(st.sampled_from([1.0, 10.0, 1000.0]))
    outer = draw(star_ring((cx, cy), 10.0 * scale, 3, 12))
    outer_poly = Polygon(outer)
    holes: list[np.ndarray] = []
    polys: list[Polygon] = []

    def accept(ring, touch_ok):
        p = Polygon(ring)
        if not p.is_valid or p.area <= 1e-6 * outer_poly.area:
            return False
        if p.difference(outer_poly).area > 1e-9 * outer_poly.area:
            return False
        margin = 0.0 if touch_ok else 0.02 * scale
        if not touch_ok and p.exterior.distance(outer_poly.exterior) < margin:
            return False
        for q in polys:
            if p.intersection(q).area > 1e-12 * outer_poly.area:
                return False
            inter = p.boundary.intersection(q.boundary)
            if not touch_ok and p.distance(q) < margin:
                return False
            if inter.length > 0:
                return False
        return True

    for _ in range(draw(st.integers(0, max_holes))):
        kind = draw(st.sampled_from(["free", "free", "edge", "vertex", "hole"]
                                    if touching else ["free"]))
        size = draw(st.floats(0.05, 0.25)) * 10.0 * scale
        if kind == "free":
            c = (cx + draw(st.floats(-6, 6)) * scale, cy + draw(st.floats(-6, 6)) * scale)
            ring = draw(star_ring(c, size, 3, 6))
            touch_ok = False
        else:
            if kind == "hole" and holes:
                h = holes[draw(st.integers(0, len(holes) - 1))]
                k = draw(st.integers(0, len(h) - 1))
                apex = h[k].copy()
                direction = apex - h.mean(axis=0)
            else:
                k = draw(st.integers(0, len(outer) - 1))
                a, b = outer[k], outer[(k + 1) % len(outer)]
                t = 0.0 if kind == "vertex" else draw(st.floats(0.2, 0.8))
                apex = a + t * (b - a)
                direction = np.array([cx, cy]) - apex
            ring = _inward_triangle(apex, direction, size)
            touch_ok = True
        if accept(ring, touch_ok):
            holes.append(ring)
            polys.append(Polygon(ring))
    b = RingInput("environment.boundary", draw(with_noise(outer)))
    hs = [RingInput(f"environment.holes[{i}] (h{i})", draw(with_noise(h)), f"h{i}")
          for i, h in enumerate(holes)]
    return b, hs


def environment_and_goal(data, goal_s: float):
    """The environment of an ``environments()`` example (examples cut into pieces by
    touching holes are discarded) and a goal at the centroid of one of its triangles."""
    from hypothesis import assume

    from polyplan.errors import GeometryError
    from polyplan.geometry import build_environment, triangulate

    try:
        env = build_environment(*data)
    except GeometryError as err:
        assume("separate pieces" not in str(err))
        raise
    verts, tris = triangulate(env)
    return env, verts[list(tris[int(goal_s * (len(tris) - 1))])].mean(axis=0)
