"""The bulk (vectorized, batched) geometry gives exactly what the simple one-at-a-time
code gives (``reference_geometry.py``): the same cells in the same order, the same
Steiner points, the same floats. A speed-up that changed any of them would change a
map's ``cells.json`` or ``plan.json``."""

import sys
from pathlib import Path

import numpy as np
import pytest
import reference_geometry as ref
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import environment_and_goal, environments

from polyplan.geometry import build_environment
from polyplan.geometry import decompose as decompose_fn
from polyplan.geometry.decompose import (
    Decomposition,
    _edge_lists,
    _reflex_corners,
    merge_convex,
    reflex_vertices,
    sliver_steiner_points,
    split_at_goal,
    triangulate,
)
from polyplan.planning import adjacency_graph

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from synthesize import pillar_hall  # noqa: E402 - the benchmarks' halls


def reference_decompose(env, goal, min_angle):
    """decompose(env, 'auto', goal, min_angle=...) from the simple functions."""
    vertices, cells = triangulate(env)
    cells = ref.merge_convex(vertices, cells, env.tol)
    steiner = ref.sliver_steiner_points(env, vertices, cells, min_angle) if min_angle else {}
    if steiner:
        vertices, cells = triangulate(env, steiner)
        cells = ref.merge_convex(vertices, cells, env.tol)
    return ref.split_at_goal(vertices, cells, goal, env.tol)


def _same_plan_graph(dec):
    a, b = adjacency_graph(dec), ref.adjacency_graph(dec)
    assert list(a.nodes) == list(b.nodes)
    assert list(a.edges(data=True)) == list(b.edges(data=True))  # order, weights, faces
    for u in a:  # the neighbour order the shortest paths' ties follow
        assert list(a.adj[u]) == list(b.adj[u])


def _check_bulk(env, goal, min_angle=5.0):
    vertices, tris = triangulate(env)
    cells = merge_convex(vertices, tris, env.tol)
    assert cells == ref.merge_convex(vertices, tris, env.tol)
    for angle in (min_angle, 20.0):
        assert sliver_steiner_points(env, vertices, cells, angle) == \
            ref.sliver_steiner_points(env, vertices, cells, angle)
    owner = {}
    for ci, c in enumerate(tris):
        for k in range(3):
            owner[(c[k], c[(k + 1) % 3])] = ci
    tails, heads, _ = _edge_lists(tris)
    for tol in (env.tol, 0.0, 1e-3 * env.scale):
        assert _reflex_corners(vertices, np.array(tails), np.array(heads), tol) == \
            ref.reflex_corners([tuple(p) for p in vertices.tolist()], owner, tol)
    v, c, g = split_at_goal(vertices, cells, goal, env.tol)
    rv, rc, rg = ref.split_at_goal(vertices, cells, goal, env.tol)
    assert (c, g) == (rc, rg) and np.array_equal(v, rv)
    dec = decompose_fn(env, "auto", goal=goal, min_angle=min_angle)
    rv, rc, rg = reference_decompose(env, goal, min_angle)
    assert dec.cells == tuple(tuple(x) for x in rc) and dec.goal_vertex == rg
    assert np.array_equal(dec.vertices, rv)
    assert np.array_equal(dec.areas, ref.areas(dec))
    assert np.array_equal(dec.centroids, ref.centroids(dec))
    _same_plan_graph(dec)
    assert reflex_vertices(env) == ref.reflex_vertices(env)


@settings(max_examples=60, deadline=None)
@given(environments(max_holes=4), st.floats(0, 1))
def test_bulk_geometry_equals_the_simple_code_on_random_maps(data, s):
    env, goal = environment_and_goal(data, s)
    _check_bulk(env, goal)


@pytest.mark.parametrize("k, seed, jitter", [(6, 0, 2.0), (9, 3, 3.2), (12, 7, 2.0)])
def test_bulk_geometry_equals_the_simple_code_on_pillar_halls(k, seed, jitter):
    # the benchmark maps: hundreds of cells, slivers between near pillars (Steiner points)
    env, goal = pillar_hall(k, seed, jitter)
    _check_bulk(env, goal)


@pytest.mark.parametrize("goal", [(0.0, 0.0), (35.0, 0.0), (20.0, 20.0), (35.0, 35.0)])
def test_split_at_the_goal_on_a_vertex_an_edge_and_inside(goal):
    env, _ = pillar_hall(3, 1)
    vertices, tris = triangulate(env)
    for cells in (tris, merge_convex(vertices, tris, env.tol)):
        v, c, g = split_at_goal(vertices, cells, goal, env.tol)
        rv, rc, rg = ref.split_at_goal(vertices, cells, goal, env.tol)
        assert (c, g) == (rc, rg) and np.array_equal(v, rv)


@settings(max_examples=40, deadline=None)
@given(st.integers(3, 200), st.integers(1, 30), st.sampled_from([0.0, 1e3, -3e6, 1e9]),
       st.sampled_from([1e-3, 1.0, 1e4]), st.integers(0, 2**32 - 1))
def test_areas_and_centroids_of_many_cells_equal_cell_by_cell(n, count, shift, size, seed):
    # random (not even convex) polygons: the products and their sums, in bulk, are the
    # same floats as cell by cell
    rng = np.random.default_rng(seed)
    vertices = rng.normal(size=(n * count, 2)) * size + shift
    cells = tuple(tuple(range(i * n, (i + 1) * n)) for i in range(count))
    cells += ((0, 1, 2),)  # and a group of another size
    dec = Decomposition(vertices, cells, "cells")
    assert np.array_equal(dec.areas, ref.areas(dec))
    assert np.array_equal(dec.centroids, ref.centroids(dec))


# ------------------------------------------------------------------- ring cleaning


def _raw_rings(data):
    b, holes = data
    return [np.asarray(r.vertices, dtype=float) for r in [b, *holes]]


@settings(max_examples=80, deadline=None)
@given(environments(max_holes=4))
def test_ring_cleaning_in_bulk_equals_ring_by_ring(data):
    # noisy rings (duplicates, closing points, collinear runs, touch points): every bulk
    # step gives the arrays the ring-by-ring walk gives
    from polyplan.geometry.polygon import (
        _drop_all_collinear,
        _drop_all_duplicates,
        _drop_collinear,
        _drop_duplicates,
        _node_rings,
        map_scale,
        ring_areas,
        snap_across,
    )
    from polyplan.tolerances import geom_tol

    rings = _raw_rings(data)
    tol = geom_tol(map_scale(rings[0]))
    for r in (_drop_all_duplicates(rings, tol), [_drop_duplicates(x, tol) for x in rings]):
        assert all(x.shape[1:] == (2,) for x in r)
    a, b = _drop_all_duplicates(rings, tol), [_drop_duplicates(x, tol) for x in rings]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    rings = _drop_all_duplicates(snap_across(a, tol), tol)
    noded, ref_noded = _node_rings(rings, tol), ref.node_rings(rings, tol)
    assert all(np.array_equal(x, y) for x, y in zip(noded, ref_noded, strict=True))
    count: dict = {}
    for i, ring in enumerate(noded):
        for p in ring:
            count.setdefault(tuple(p), set()).add(i)
    shared = {p for p, ids in count.items() if len(ids) > 1}
    a = _drop_all_collinear(noded, tol)
    b = [_drop_collinear(x, tol, shared) for x in noded]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert ring_areas(a) == [ref.signed_area_of(x) for x in a]


@settings(max_examples=80, deadline=None)
@given(st.lists(st.lists(st.tuples(st.integers(-4, 4), st.integers(-4, 4)), min_size=3,
                         max_size=7), min_size=1, max_size=5),
       st.sampled_from([1e-9, 0.5, 2.0]))
def test_ring_checks_at_once_agree_with_ring_by_ring(raw, tol):
    # small integer rings: self-intersecting, collinear, degenerate, valid; the bulk check
    # passes exactly when every ring passes check by check (which then says why not)
    from polyplan.errors import GeometryError
    from polyplan.geometry.polygon import RingInput, _check_ring, _rings_pass

    rings = [np.array(r, dtype=float) for r in raw]
    ok = True
    for i, ring in enumerate(rings):
        try:
            _check_ring(RingInput(f"r{i}", ring), ring, tol)
        except GeometryError:
            ok = False
    assert _rings_pass(rings, tol) == ok


@settings(max_examples=40, deadline=None)
@given(environments(max_holes=4))
def test_the_free_space_polygon_is_the_one_from_its_rings(data):
    from shapely.geometry import Polygon

    env = build_environment(*data) if _builds(data) else None
    if env is None:
        return
    direct = Polygon(env.boundary, [h.vertices for h in env.holes])
    assert env.polygon.wkb == direct.wkb


def _builds(data) -> bool:
    from polyplan.errors import GeometryError

    try:
        build_environment(*data)
    except GeometryError:
        return False
    return True


def test_merge_of_a_table_with_an_edge_twice_follows_the_dict_order():
    # not a partition (a cell listed twice): the edge table has directed edges twice, and
    # the merge order falls back to the dict's, as the simple code had it
    env, _ = pillar_hall(3, 2)
    vertices, tris = triangulate(env)
    cells = [*tris[:5], tris[2], *tris[5:], tris[7]]
    assert merge_convex(vertices, cells, env.tol) == ref.merge_convex(vertices, cells, env.tol)
    fan = {(min(u, v), max(u, v)) for c in cells[:20] for u, v in zip(c, c[1:] + c[:1], strict=True)}
    assert merge_convex(vertices, cells, env.tol, candidates=fan) == \
        ref.merge_convex(vertices, cells, env.tol, candidates=fan)


@given(st.lists(st.integers(-50, 50), max_size=60), st.lists(st.integers(-50, 50), max_size=60))
def test_member_is_isin(x, table):
    from polyplan.geometry.decompose import _member

    x, table = np.array(x, dtype=np.int64), np.array(table, dtype=np.int64)
    assert np.array_equal(_member(x, table), np.isin(x, table))


def test_the_holes_path_is_the_rings_stacked_one_by_one():
    # plots._rings builds the holes' compound path without a stack per ring: the same
    # vertices and codes, so the same figure bytes
    from matplotlib.path import Path as MPath

    from polyplan.plots import _rings

    env, _ = pillar_hall(4, 5)
    rings = [h.vertices for h in env.holes] + [np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0],
                                                         [0.5, 0.5], [0.2, 0.1]])]
    path = _rings(rings)
    verts = np.concatenate([np.vstack([r, r[:1]]) for r in rings])
    codes = np.concatenate([[MPath.MOVETO] + [MPath.LINETO] * (len(r) - 1) + [MPath.CLOSEPOLY]
                            for r in rings])
    assert np.array_equal(path.vertices, verts) and np.array_equal(path.codes, codes)
