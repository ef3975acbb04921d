"""Goal regions (FORMULATION 4e): the carving of the region, its LP and radius, its
certificate, and independent witnesses (bisection on the design LP's feasibility, the
perturbed law evaluated directly, the closed-form trajectory under constant errors)."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from partition_checks import assert_valid_partition
from strategies import environment_and_goal, environments
from synth_helpers import CACHE, W1, bisect_radius

from polyplan.cellspec import cell_spec
from polyplan.certify import certify_first_order
from polyplan.errors import GeometryError
from polyplan.geometry import build_environment
from polyplan.geometry.decompose import decompose
from polyplan.geometry.goal_region import AUTO_FRACTION, SIDES, region_ring
from polyplan.geometry.polygon import RingInput
from polyplan.geometry.robot import clearance
from polyplan.planning import plan_stabilize
from polyplan.synthesis import BoxSet, first_order
from polyplan.synthesis.margins import rho_max
from polyplan.synthesis.robust import dual_program

BOX = BoxSet.box(1.0)
ROOM = np.array([(0, 0), (10, 0), (10, 10), (0, 10)], dtype=float)


def _room(ring=ROOM, holes=()):
    return build_environment(RingInput("environment.boundary", np.asarray(ring, dtype=float)),
                             [RingInput(f"environment.holes[{i}]", np.asarray(h, dtype=float),
                                        f"h{i}") for i, h in enumerate(holes)])


def _region_cell(r=2.5, g=(5.0, 5.0)):
    V = region_ring(np.asarray(g, dtype=float), r)
    return cell_spec(0, V, "goal", None, None, None, goal_point=np.asarray(g, dtype=float))


def _problem(cell, rho=0.0, delta=0.0, K_V=0.02, error_form="norm", box=BOX):
    off = cell.vertices.mean(axis=0)
    return first_order(cell.translated(off), off, [1.0], [K_V], box, W1, rho, delta,
                       error_form=error_form)


def _feasible(cell, rho, delta=0.0):
    p = _problem(cell, rho, delta, error_form="factors")
    return CACHE.solve("highs", dual_program(p.sets, p.lb, p.ub, p.cost)).ok


# ------------------------------------------------------------------------ carving


@given(environments(max_holes=2), st.floats(0.0, 1.0))
@settings(max_examples=40, deadline=None)
def test_the_region_is_a_strictly_convex_cell_around_the_goal_in_a_valid_partition(data, s):
    env, goal = environment_and_goal(data, s)
    assume(clearance(env.polygon, np.asarray([goal])) > 1e-3 * env.scale)
    try:
        dec = decompose(env, "auto", goal, goal_radius="auto")
    except GeometryError as err:  # a region that does not fit says so, in one line
        assert "goal" in str(err) and "\n" not in str(err)
        return
    assert dec.goal_vertex is None and dec.goal_cell == len(dec.cells) - 1
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)
    G = dec.cell_vertices(dec.goal_cell)
    assert len(G) == SIDES
    A, b = dec.halfspaces(dec.goal_cell)
    r = AUTO_FRACTION * clearance(env.polygon, np.asarray([goal]))
    assert dec.goal_radius == pytest.approx(r)
    # the goal is interior with the regular polygon's inradius, the region in the free space
    assert np.min(b - A @ goal) == pytest.approx(r * math.cos(math.pi / SIDES), rel=1e-9)
    # every face of the region is a whole face of exactly one other cell, which exits into it
    plan = plan_stabilize(dec)
    faces = {(G[i].tobytes(), G[(i + 1) % SIDES].tobytes()) for i in range(SIDES)}
    owners = []
    for p in plan.cells:
        if p.cell == dec.goal_cell:
            assert p.mode == "goal" and p.goal_vertex is None
            continue
        V = dec.cell_vertices(p.cell)
        for f in range(len(V)):
            if (V[(f + 1) % len(V)].tobytes(), V[f].tobytes()) in faces:
                owners.append(p.cell)
                assert p.next_cell == dec.goal_cell and p.exit_face == f
    assert len(owners) == SIDES


def test_a_radius_that_does_not_fit_names_the_clearance():
    env = _room()
    with pytest.raises(GeometryError) as err:
        decompose(env, "auto", (5.0, 1.0), goal_radius=2.0)
    msg = str(err.value)
    assert "is 1 from the nearest wall" in msg and "use at most 0.9" in msg
    assert err.value.where == "objective.goal_radius"
    with pytest.raises(GeometryError, match="on a wall"):
        decompose(env, "auto", (5.0, 0.0), goal_radius="auto")


def test_the_region_carves_the_same_cells_in_other_units():
    """Lengths times 1e-3 and moved 1e4 sizes: the same cells (the triangulation runs on
    the canonical grid) and the radius scaled."""
    hole = [(3, 3), (4, 3), (4, 6), (3, 6)]
    a = decompose(_room(holes=[hole]), "auto", (6.0, 5.0), goal_radius="auto")
    s, o = 1e-3, np.array([1e4, -2e4]) * 1e-2
    b = decompose(_room(ROOM * s + o, [np.asarray(hole) * s + o]), "auto",
                  tuple(np.array([6.0, 5.0]) * s + o), goal_radius="auto")
    assert a.cells == b.cells
    assert b.goal_radius == pytest.approx(a.goal_radius * s, rel=1e-9)
    assert np.allclose((b.vertices - o) / s, a.vertices, rtol=0, atol=1e-7)


# --------------------------------------------------------------- LP and radius (4e)


def test_closed_form_radius_of_a_regular_region():
    """A regular octagon of radius r about the goal, landmarks its vertices: the law is
    ``k = sigma lambda`` with weights ``lambda >= 0`` of the goal (so ``||k||_1 = 1^T k`` and
    the equilibrium moves by at most rho per unit error), and the barrier of face i at a
    vertex on it reads ``-sigma h_i(g) + ||a_i||_1 rho sigma <= 0``: rho* = min_i h_i(g) /
    ||a_i||_1 = r cos(pi/8) / (cos(pi/8) + sin(pi/8)) = r / sqrt(2)."""
    for r in (2.5, 1e-4, 3e5):  # (the input bound in proportion: the same problem)
        cell = _region_cell(r, (5.0 * r, -3.0 * r))
        got = rho_max(_problem(cell, box=BoxSet.box(0.4 * r)), 0.0, CACHE)
        assert got == pytest.approx(r / math.sqrt(2.0), rel=1e-7)


@given(st.floats(0.3, 1.0), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.integers(0, 2))
@settings(max_examples=20, deadline=None)
def test_rho_max_of_a_region_agrees_with_bisection_on_lp_feasibility(r, gx, gy, drop):
    """Any convex region (an octagon with corners cut off) and any goal inside it: rho* by
    Charnes-Cooper on the vertex form against bisection on the dualized design LP with the
    errors as box factors."""
    V = region_ring(np.zeros(2), 1.0)
    V = np.delete(V, list(range(0, 2 * drop, 2)), axis=0) * [1.0, r]
    g = np.array([gx, gy * r])
    A = np.array([[V[(i + 1) % len(V)][1] - V[i][1], V[i][0] - V[(i + 1) % len(V)][0]]
                  for i in range(len(V))])
    assume(np.all((A * (V - g)).sum(axis=1) > 0.05 * r))  # the goal well inside
    cell = cell_spec(0, V, "goal", None, None, None, goal_point=g)
    got = rho_max(_problem(cell), 0.0, CACHE)
    assume(got > 1e-6)
    assert got == pytest.approx(bisect_radius(lambda rho: _feasible(cell, rho), 2 * got), rel=1e-6)


def _designed(cell, fraction=0.5):
    """The region's design at ``fraction`` of rho* (as the margin design does): its gains."""
    from polyplan.synthesis.solve import solve_cell

    rs = rho_max(_problem(cell), 0.0, CACHE)
    res = solve_cell(_problem(cell, fraction * rs), CACHE)
    assert res.status == "optimal"
    return res.block("k"), rs


def _hdot_plus(cell, k, errors, x, c_h=1.0):
    """``hdot_i + c_h h_i`` of every face at ``x`` under constant landmark errors, from the
    perturbed law itself ``u = sum_j k_j (y_j + delta_j - x)`` (no formula of the LP)."""
    u = sum(kj * (y + d - x) for kj, y, d in zip(k, cell.landmarks, errors, strict=True))
    return np.array([-(a @ u) + c_h * (b - a @ x) for a, b in zip(cell.A, cell.b, strict=True)])


def test_worst_errors_just_past_rho_star_push_the_state_out_of_the_region():
    cell = _region_cell()
    k, rs = _designed(cell, 0.999)
    # the worst error for face i at its vertices: every landmark moved by rho along
    # sign(k_j) sign(a_i) (componentwise)
    for i, a in enumerate(cell.A):
        x = cell.vertices[i]  # a vertex of face i: h_i = 0
        for scale, broken in ((1.001, True), (0.999, False)):
            d = [scale * rs * np.sign(kj) * np.sign(a) for kj in k]
            val = _hdot_plus(cell, k, d, x)[i]
            assert (val < 0) == broken, (i, scale, val)


def test_a_thousand_random_errors_at_the_design_radius_keep_the_certificate():
    """Constant errors drawn in the design box: the barrier condition holds at every vertex
    (it is affine in x), and the equilibrium of the perturbed law is inside the certified
    ball, which lies in the region; the closed-form trajectory from every vertex stays in
    the region and ends in the ball."""
    cell = _region_cell()
    k, rs = _designed(cell)
    rho = 0.5 * rs
    cert = certify_first_order(cell, k, [1.0], [0.02], BOX.A, BOX.b, rho=rho)
    assert cert.certified, cert.failures
    sigma = k.sum()
    ball = (np.abs(k).sum() * rho) / sigma
    rng = np.random.default_rng(0)
    A, b = cell.A, cell.b
    for _ in range(1000):
        d = rng.uniform(-rho, rho, (len(k), 2))
        for x in cell.vertices:
            assert np.all(_hdot_plus(cell, k, d, x) >= -1e-12)
        eq = (cell.landmarks + d).T @ k / sigma
        assert np.max(np.abs(eq - cell.goal_point)) <= ball * (1 + 1e-12)
        for x0 in cell.vertices:
            for t in (0.0, 1.0, 10.0, 100.0, 1e4):
                x = eq + (x0 - eq) * np.exp(-sigma * t)  # xdot = sigma (eq - x)
                assert np.all(b - A @ x >= -1e-12)
    # the ball in the region: a box of that radius about the goal
    assert np.all(b - A @ cell.goal_point - np.abs(A).sum(axis=1) * ball > 0)


def test_the_certificate_refuses_a_law_whose_equilibrium_is_not_the_goal_or_too_slow():
    cell = _region_cell()
    k, _ = _designed(cell)
    bad = k.copy()
    bad[0] += 0.2 * k.sum()  # the equilibrium moves towards landmark 0
    cert = certify_first_order(cell, bad, [1.0], [0.02], BOX.A, BOX.b)
    assert any("is not at the goal" in f for f in cert.failures)
    slow = certify_first_order(cell, k, [1.0], [2 * k.sum()], BOX.A, BOX.b)
    assert any(f.startswith("clf") for f in slow.failures)


# ------------------------------------------------------------------------- the map


def test_fig2_has_a_goal_region_with_room_and_every_cell_certified(tmp_path):
    from polyplan.config import load_map
    from polyplan.pipeline import compute

    cfg = load_map("maps/fig2.yaml")
    out = compute(cfg, until="check")
    dec, ctrl, rep = out["decompose"], out["synthesize"], out["check"]
    assert dec.goal_cell is not None and not rep.failed
    for c in ctrl.cells:
        assert c.rho_design > 0, c.spec.id
    g = ctrl.cells[dec.goal_cell]
    assert g.rho_max == pytest.approx(dec.goal_radius / math.sqrt(2.0), rel=1e-6)
    assert g.goal_ball_radius == pytest.approx(g.goal_offset_per_error * g.rho_design)
