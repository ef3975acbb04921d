"""Planning: following exits reaches the goal (stabilize) or enters the cycle and repeats
it (patrol); the cycle winds around the named hole in the requested direction."""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from strategies import environments

from polyplan.errors import GeometryError, PlanError
from polyplan.geometry import RingInput, build_environment, decompose, triangulate
from polyplan.planning import (
    adjacency_graph,
    cycle_polyline,
    follow,
    make_plan,
    plan_patrol_around,
    plan_patrol_waypoints,
    plan_stabilize,
    winding_number,
)


def _faces_consistent(dec, plan):
    """Each exit face is the face shared with next_cell."""
    shared = {}
    for a in dec.adjacency:
        shared[(a.i, a.j)] = a.face_i
        shared[(a.j, a.i)] = a.face_j
    for p in plan.cells:
        if p.mode == "exit":
            assert shared[(p.cell, p.next_cell)] == p.exit_face


def _env(data):
    try:
        return build_environment(*data)
    except GeometryError as err:
        assume("separate pieces" not in str(err))
        raise


@given(environments(max_holes=3), st.floats(0, 1))
def test_stabilize_every_cell_reaches_a_goal_cell(data, s):
    env = _env(data)
    verts, tris = triangulate(env)
    tri = verts[list(tris[int(s * (len(tris) - 1))])]
    goal = tri.mean(axis=0)
    dec = decompose(env, "auto", goal=goal)
    plan = plan_stabilize(dec)
    _faces_consistent(dec, plan)
    goal_cells = {c for c, cell in enumerate(dec.cells) if dec.goal_vertex in cell}
    assert {p.cell for p in plan.cells if p.mode == "goal"} == goal_cells
    for p in plan.cells:
        if p.mode == "goal":
            assert dec.cells[p.cell][p.goal_vertex] == dec.goal_vertex
            assert p.exit_face is None and p.next_cell is None
    for c in range(len(dec.cells)):
        path = follow(plan, c)
        assert path[-1] in goal_cells, f"cell {c} never reaches the goal: {path}"
        assert len(set(path)) == len(path)  # no loop on the way
        costs = [plan.cells[k].cost for k in path]
        assert all(a > b for a, b in zip(costs, costs[1:], strict=False))


def _patrol_checks(dec, env, plan, hole, direction):
    g = adjacency_graph(dec)
    cyc = list(plan.cycle)
    assert len(cyc) >= 3 and len(set(cyc)) == len(cyc)
    for k, c in enumerate(cyc):
        assert plan.cells[c].next_cell == cyc[(k + 1) % len(cyc)]
    _faces_consistent(dec, plan)
    # winding about a point of the hole, by summing angles (independent of the ray trick)
    from shapely.geometry import Polygon

    rp = Polygon(env.hole(hole).vertices).representative_point()
    w = winding_number(cycle_polyline(dec, g, cyc), np.array([rp.x, rp.y]))
    assert w == (1 if direction == "ccw" else -1)
    # from every cell: reach the cycle, then go round it forever
    on = set(cyc)
    for c in range(len(dec.cells)):
        path = follow(plan, c, steps=len(dec.cells) + 2 * len(cyc))
        first = next(i for i, k in enumerate(path) if k in on)
        assert first <= len(dec.cells)
        tail = path[first:]
        start = cyc.index(tail[0])
        assert tail == [cyc[(start + i) % len(cyc)] for i in range(len(tail))]


@given(environments(max_holes=3, touching=False), st.sampled_from(["ccw", "cw"]))
def test_patrol_around_each_hole_in_both_directions(data, direction):
    assume(len(data[1]) >= 1)
    env = _env(data)
    dec = decompose(env, "auto")
    for h in env.holes:
        plan = plan_patrol_around(dec, env, h.name, direction)
        _patrol_checks(dec, env, plan, h.name, direction)


def _ring_env():
    outer = np.array([(0, 0), (30, 0), (30, 30), (0, 30)], dtype=float)
    hole = np.array([(10, 10), (20, 10), (20, 20), (10, 20)], dtype=float)
    return build_environment(RingInput("b", outer), [RingInput("h", hole, "pillar")])


@pytest.mark.parametrize("direction", ["ccw", "cw"])
def test_patrol_square_ring(direction):
    env = _ring_env()
    dec = decompose(env, "auto")
    plan = plan_patrol_around(dec, env, "pillar", direction)
    _patrol_checks(dec, env, plan, "pillar", direction)
    assert all(p.mode == "exit" for p in plan.cells)


def test_patrol_impossible_when_the_hole_touches_the_boundary_twice():
    # the hole touches the outer boundary at (10, 0): no chain of cells can pass between
    # them, so nothing goes around the hole
    outer = np.array([(0, 0), (30, 0), (30, 30), (0, 30)], dtype=float)
    hole = np.array([(10, 0), (20, 10), (10, 20), (5, 10)], dtype=float)  # touches (10, 0)
    env = build_environment(RingInput("b", outer), [RingInput("h", hole, "wedge")])
    dec = decompose(env, "auto")
    with pytest.raises(PlanError, match="no simple cycle of cells winds around hole 'wedge'"):
        plan_patrol_around(dec, env, "wedge", "ccw")


def test_patrol_waypoints_visits_cells_in_order():
    env = _ring_env()
    dec = decompose(env, "triangles")
    wps = [(5, 5), (25, 5), (25, 25), (5, 25)]
    plan = plan_patrol_waypoints(dec, wps, env.tol)
    from polyplan.planning import locate_cell

    cells = [locate_cell(dec, w, env.tol) for w in wps]
    cyc = list(plan.cycle)
    pos = [cyc.index(c) for c in cells]
    k = pos.index(min(pos))
    assert pos[k:] + pos[:k] == sorted(pos)  # cyclic order preserved
    g = adjacency_graph(dec)
    w = winding_number(cycle_polyline(dec, g, cyc), np.array([15.0, 15.0]))
    assert w == 1  # these waypoints go counter-clockwise
    plan_rev = plan_patrol_waypoints(dec, wps[::-1], env.tol)
    assert winding_number(cycle_polyline(dec, g, list(plan_rev.cycle)), np.array([15.0, 15.0])) == -1


def test_patrol_waypoints_in_one_cell_is_an_error():
    env = _ring_env()
    dec = decompose(env, "auto")
    with pytest.raises(PlanError, match="at least two different cells"):
        plan_patrol_waypoints(dec, [(1, 1), (1.5, 1.5)], env.tol)


def test_make_plan_dispatch():
    env = _ring_env()

    class Obj:
        kind = "patrol"
        around = "pillar"
        waypoints = None
        patrol_direction = "cw"

    plan = make_plan(decompose(env, "auto"), env, Obj())
    assert plan.direction == "cw" and plan.around == "pillar"
