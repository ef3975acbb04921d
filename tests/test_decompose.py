"""Decomposition: random polygons with holes give a strictly convex, conforming partition
of exactly the free space; the goal becomes a strictly convex vertex of its cells."""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from partition_checks import assert_valid_partition
from shapely.geometry import Polygon
from strategies import environments

from polyplan.errors import GeometryError
from polyplan.geometry import RingInput, build_environment, decompose
from polyplan.geometry.decompose import cell_count_lower_bound, split_at_goal, triangulate


def _env(data):
    b, holes = data
    try:
        return build_environment(b, holes)
    except GeometryError as err:
        # touching holes may, by chance, close a chain that cuts the free space in two;
        # that is correctly rejected, and the only rejection this generator can cause
        assume("separate pieces" not in str(err))
        raise


@given(environments())
def test_auto_partition_is_strictly_convex_conforming_and_exact(data):
    env = _env(data)
    dec = decompose(env, "auto")
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)
    # merging never does worse than the triangulation and never beats the lower bound
    _, tris = triangulate(env)
    assert cell_count_lower_bound(env) <= len(dec.cells) <= len(tris)


@given(environments(max_holes=3))
def test_triangles_method_is_a_valid_partition(data):
    env = _env(data)
    dec = decompose(env, "triangles")
    assert all(len(c) == 3 for c in dec.cells)
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)


@given(environments(max_holes=3), st.floats(0, 1), st.floats(0, 1))
def test_goal_anywhere_becomes_a_strictly_convex_vertex(data, s, t):
    env = _env(data)
    # a random point of the free space: pick a triangle and barycentric coordinates
    verts, tris = triangulate(env)
    tri = verts[list(tris[int(s * (len(tris) - 1))])]
    u, v = (t, 1 - t) if s < 0.5 else (t / 2, t / 2)
    goal = tri[0] + u * (tri[1] - tri[0]) + v * (tri[2] - tri[0])
    dec = decompose(env, "auto", goal=goal)
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)
    g = dec.goal_vertex
    assert np.allclose(dec.vertices[g], goal, atol=env.tol)
    around = [c for c in dec.cells if g in c]
    assert around, "the goal is a vertex of no cell"
    # every cell that contains the goal has it as a vertex (strict convexity is checked above)
    for cell in dec.cells:
        p = dec.vertices[list(cell)]
        d = np.roll(p, -1, axis=0) - p
        inside = np.all(d[:, 0] * (goal[1] - p[:, 1]) - d[:, 1] * (goal[0] - p[:, 0])
                        >= -env.tol * np.hypot(d[:, 0], d[:, 1]))
        assert not inside or g in cell


SQUARE2 = [(0, 0), (20, 0), (20, 10), (0, 10)]


def _square_env(holes=()):
    return build_environment(RingInput("b", np.array(SQUARE2, dtype=float)),
                             [RingInput(f"h{i}", np.array(h, dtype=float), f"h{i}")
                              for i, h in enumerate(holes)])


def _cells_at(dec, g):
    return [c for c in dec.cells if dec.goal_vertex in c]


@pytest.mark.parametrize("goal, kind", [
    ((5.0, 5.0), "inside a cell"),
    ((20.0, 5.0), "on a boundary edge"),
    ((20.0, 10.0), "on a vertex"),
])
def test_goal_split_cases(goal, kind):
    env = _square_env()
    dec = decompose(env, "auto", goal=goal)
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)
    assert tuple(dec.vertices[dec.goal_vertex]) == goal
    n_around = len(_cells_at(dec, goal))
    if kind == "on a vertex":
        assert len(dec.vertices) == 4 and n_around == 1
    elif kind == "on a boundary edge":
        assert n_around >= 2  # the straight angle at the goal must be split
    else:
        assert n_around >= 3  # a full turn needs at least three convex corners


def test_goal_on_an_edge_shared_by_two_cells_splits_both():
    # two triangles sharing the diagonal (0,0)-(10,10); goal on its midpoint
    verts = np.array([(0, 0), (10, 0), (10, 10), (0, 10)], dtype=float)
    cells = [(0, 1, 2), (0, 2, 3)]
    v2, c2, g = split_at_goal(verts, cells, (5.0, 5.0), 1e-9, merge=False)
    assert g == 4 and len(c2) == 4 and all(g in c for c in c2)
    assert_valid_partition(Polygon(verts), v2, c2, 1e-9)
    # every pair of neighbouring fan triangles meets at a straight angle at the goal, so
    # merging back must refuse all of them
    v3, c3, _ = split_at_goal(verts, cells, (5.0, 5.0), 1e-9, merge=True)
    assert sorted(c3) == sorted(c2)


def test_goal_split_merges_fan_triangles_back_when_convex():
    # a regular hexagon with the goal at its centre: six 60-degree fan triangles merge
    # pairwise into three cells with 120-degree corners at the goal
    ang = np.arange(6) * np.pi / 3
    verts = np.column_stack([np.cos(ang), np.sin(ang)])
    v, c, g = split_at_goal(verts, [tuple(range(6))], (0.0, 0.0), 1e-9, merge=True)
    assert len(c) == 3 and all(g in cell and len(cell) == 4 for cell in c)
    assert_valid_partition(Polygon(verts), v, c, 1e-9)


def test_hole_touching_the_boundary_at_an_edge_point_is_noded():
    # the triangle's apex lies (up to rounding) inside the bottom edge of the boundary
    env = _square_env([[(5.0, 1e-13), (6.0, 2.0), (4.0, 2.0)]])
    assert any(np.allclose(p, (5.0, 1e-13)) for p in env.boundary)
    dec = decompose(env, "auto")
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)


def test_holes_touching_each_other_at_a_point():
    env = _square_env([[(4, 4), (6, 4), (5, 5)], [(5, 5), (6, 6), (4, 6)]])
    dec = decompose(env, "auto")
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)
    # the touch point is one vertex, shared by both holes
    assert sum(np.allclose(p, (5, 5)) for p in dec.vertices) == 1


def test_user_cells_validated_and_used():
    env = _square_env()
    cells = [("decomposition.cells[0]", np.array([(0, 0), (10, 0), (10, 10), (0, 10)], float)),
             ("decomposition.cells[1]", np.array([(10, 0), (20, 0), (20, 10), (10, 10)], float))]
    dec = decompose(env, "cells", goal=(15.0, 5.0), user_cells=cells)
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)


@pytest.mark.parametrize("cells, message", [
    ([[(0, 0), (20, 0), (20, 10), (0, 10)], [(5, 5), (6, 5), (6, 6)]], "overlap"),
    ([[(0, 0), (10, 0), (10, 10), (0, 10)]], "uncovered around"),
    ([[(0, 0), (10, 0), (10, 10), (0, 10)], [(10, 0), (20, 0), (20, 10), (15, 12), (10, 10)]],
     "outside the free space"),
    ([[(0, 0), (10, 0), (10, 5), (10, 10), (0, 10)], [(10, 0), (20, 0), (20, 10), (10, 10)]],
     "collinear"),
    ([[(0, 0), (10, 0), (5, 5), (10, 10), (0, 10)], [(10, 0), (20, 0), (20, 10), (10, 10), (5, 5)]],
     "reflex"),
    ([[(0, 0), (10, 0), (10, 10), (0, 10)], [(10, 0), (20, 0), (20, 5)],
      [(10, 0), (20, 5), (20, 10), (10, 10)]], None),
    ([[(0, 0), (10, 0), (10, 10), (0, 10)], [(10, 0), (20, 0), (10, 5)],
      [(10, 5), (20, 0), (20, 10), (10, 10)]], "not conforming"),
])
def test_user_cells_errors(cells, message):
    env = _square_env()
    user = [(f"decomposition.cells[{i}]", np.array(c, dtype=float)) for i, c in enumerate(cells)]
    if message is None:
        dec = decompose(env, "cells", user_cells=user)
        assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)
        return
    with pytest.raises(GeometryError, match=message) as exc:
        decompose(env, "cells", user_cells=user)
    assert str(exc.value).startswith("decomposition.cells")


def test_translation_and_scale_give_the_same_cells():
    base = [(0, 0), (10, 0), (10, 4), (6, 4), (6, 10), (0, 10)]
    decs = []
    for shift, k in [((0, 0), 1.0), ((1e4, -3e3), 1.0), ((0, 0), 1000.0)]:
        ring = np.array(base, dtype=float) * k + shift
        env = build_environment(RingInput("b", ring), [])
        decs.append(decompose(env, "auto", goal=np.array((8.0, 2.0)) * k + shift))
    assert decs[0].cells == decs[1].cells == decs[2].cells


def test_goal_on_a_shared_edge_in_the_full_decomposition():
    ring = np.array([(0, 0), (10, 0), (10, 4), (6, 4), (6, 10), (0, 10)], dtype=float)
    env = build_environment(RingInput("b", ring), [])
    dec = decompose(env, "auto")
    assert len(dec.cells) == 2 and len(dec.adjacency) == 1
    a = dec.adjacency[0]
    goal = dec.face_midpoint(a.i, a.face_i)
    split = decompose(env, "auto", goal=goal)
    assert_valid_partition(env.polygon, split.vertices, split.cells, env.tol)
    around = [c for c in split.cells if split.goal_vertex in c]
    assert len(around) == len(split.cells) >= 4  # both cells were split, each in >= 2


@given(environments(max_holes=3))
def test_cell_angles_and_diameters_at_once_equal_cell_by_cell(data):
    # min_angles / diameters group the cells by vertex count and compute each group at
    # once; cell by cell (polygon.interior_angles, polygon.diameter) gives the same numbers
    from polyplan.geometry.decompose import diameters, min_angles
    from polyplan.geometry.polygon import diameter, interior_angles

    env = _env(data)
    dec = decompose(env, "auto")
    one = [np.degrees(interior_angles(dec.cell_vertices(c)).min()) for c in range(len(dec.cells))]
    assert np.allclose(min_angles(dec.vertices, dec.cells), one, rtol=0, atol=1e-9)
    assert np.allclose(diameters(dec.vertices, dec.cells),
                       [diameter(dec.cell_vertices(c))[0] for c in range(len(dec.cells))],
                       rtol=1e-12, atol=0)


def test_centroid_far_from_the_origin():
    # at 1e9 the shoelace products of a 10-unit square cancel to 0 (a division by zero
    # before): the centroid is then taken about a vertex
    from polyplan.geometry.decompose import Decomposition

    sq = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], dtype=float) + 1e9
    dec = Decomposition(sq, ((0, 1, 2, 3),), "cells", None)
    assert np.allclose(dec.centroids[0], [1e9 + 5, 1e9 + 5], rtol=0, atol=1e-6)


@given(environments(max_holes=2), st.sampled_from([1e3, 1e6, 1e8]))
def test_centroids_move_with_the_map(data, shift):
    # the cells' centroids (synthesis's local origins, the patrol path's way points) of a
    # map moved far from the origin are the moved centroids, to round-off of the coordinates
    from polyplan.geometry.decompose import Decomposition

    env = _env(data)
    dec = decompose(env, "auto")
    moved = Decomposition(dec.vertices + shift, dec.cells, dec.method, dec.goal_vertex)
    size = float(np.ptp(dec.vertices, axis=0).max())
    assert np.allclose(moved.centroids - shift, dec.centroids, rtol=0,
                       atol=1e-12 * (shift + size) * 10)
