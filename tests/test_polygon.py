"""Environment cleaning and the H-representation of a cell (FORMULATION 1)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from strategies import star_ring

from polyplan.errors import GeometryError
from polyplan.geometry import RingInput, build_environment, halfspaces
from polyplan.geometry.polygon import signed_area


def test_cleaning_drops_duplicates_closing_point_and_collinear_runs_and_orients():
    # clockwise input, repeated vertex, explicit closing point, collinear run on two edges
    ring = np.array([(0, 0), (0, 5), (0, 10), (10, 10), (10, 10), (10, 0), (5, 0), (0, 0)],
                    dtype=float)
    hole = np.array([(2, 2), (4, 2), (6, 2), (6, 4), (2, 4)], dtype=float)  # CCW
    env = build_environment(RingInput("b", ring), [RingInput("h", hole, "box")])
    assert len(env.boundary) == 4 and signed_area(env.boundary) > 0
    assert len(env.holes[0].vertices) == 4 and signed_area(env.holes[0].vertices) < 0
    assert env.area == pytest.approx(100 - 8)


def test_spike_is_an_error_not_silently_removed():
    ring = np.array([(0, 0), (10, 0), (10, 10), (5, 10), (5, 15), (5, 10), (0, 10)], dtype=float)
    with pytest.raises(GeometryError, match="intersects itself"):
        build_environment(RingInput("environment.boundary", ring), [])


def test_touch_point_on_an_edge_is_kept_even_if_collinear():
    ring = np.array([(0, 0), (10, 0), (10, 10), (0, 10)], dtype=float)
    hole = np.array([(5, 0), (6, 2), (4, 2)], dtype=float)
    env = build_environment(RingInput("b", ring), [RingInput("h", hole, "t")])
    assert any(np.array_equal(p, (5, 0)) for p in env.boundary)


@given(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(0.01, 1e3), st.data())
def test_halfspaces_outward_unit_normals(cx, cy, r, data):
    ring = data.draw(star_ring((cx, cy), r, 3, 9))
    hull = np.array(__import__("shapely").geometry.MultiPoint(ring).convex_hull.exterior.coords)[:-1]
    if signed_area(hull) < 0:
        hull = hull[::-1]
    a, b = halfspaces(hull)
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0)
    # every vertex satisfies every row; face i is tight at p_i and p_{i+1}
    slack = b[None, :] - hull @ a.T
    assert slack.min() >= -1e-9 * r
    n = len(hull)
    for i in range(n):
        assert abs(slack[i, i]) <= 1e-9 * max(r, abs(cx), abs(cy))
        assert abs(slack[(i + 1) % n, i]) <= 1e-9 * max(r, abs(cx), abs(cy))
    # outward: the centroid is strictly inside
    c = hull.mean(axis=0)
    assert np.all(b - a @ c > 0)


@given(st.lists(st.tuples(st.integers(0, 40), st.integers(0, 40)), min_size=2, max_size=60),
       st.sampled_from([0.5, 1.0, 1.5]))
def test_snap_across_joins_exactly_the_points_within_tol(raw, tol):
    # snap_across against brute force: two points end up identical iff a chain of pairs at
    # most tol apart joins them, and each group takes its first point's coordinates
    from polyplan.geometry.polygon import snap_across

    pts = np.array(raw, dtype=float) * 0.5
    rings = [pts[: len(pts) // 2], pts[len(pts) // 2:]]
    out = np.concatenate(snap_across(rings, tol))
    n = len(pts)
    d = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    group = list(range(n))
    for i in range(n):  # brute-force components: the smallest index of each
        for j in range(n):
            if d[i, j] <= tol:
                gi, gj = group[i], group[j]
                if gi != gj:
                    lo, hi = min(gi, gj), max(gi, gj)
                    group = [lo if g == hi else g for g in group]
    assert np.array_equal(out, pts[group])


@given(st.sampled_from([0.0, 1e6, 1e9]), st.floats(0.5, 50))
def test_signed_area_far_from_the_origin(shift, side):
    # a square of any side, anywhere: its area and orientation (found by review: at 1e9 a
    # 10-unit square had area 0 about the origin)
    sq = np.array([[0, 0], [side, 0], [side, side], [0, side]], dtype=float) + shift
    area = (sq[1, 0] - sq[0, 0]) * (sq[2, 1] - sq[1, 1])  # of the rounded square, exact
    assert signed_area(sq) == pytest.approx(area, rel=1e-12)
    assert signed_area(sq[::-1]) == pytest.approx(-area, rel=1e-12)
