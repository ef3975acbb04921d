"""Refinement and cell quality (issue 11): cuts keep the partition strictly convex and
conforming, the sliver repair removes the fans of long walls, refined designs certify, and
an exact simulation of a refined design never crashes where it is certified."""

from math import cos, sin
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from map_texts import pillar_hall
from partition_checks import assert_valid_partition
from strategies import environment_and_goal, environments

from polyplan.certify import check_controllers
from polyplan.config import load_map, map_from_data
from polyplan.falsify import falsify
from polyplan.geometry.decompose import decompose, min_angles, quality
from polyplan.geometry.split import Cut, split
from polyplan.planning import plan_stabilize
from polyplan.refine import refine
from polyplan.synthesis.design import design

ROOT = Path(__file__).resolve().parents[1]
FIG2 = load_map(ROOT / "maps" / "fig2.yaml")


def _cuts(dec, cuts):
    out = []
    for s, ang, frac in cuts:
        c = int(s * (len(dec.cells) - 1))
        P = dec.cell_vertices(c)
        w = np.array([cos(ang), sin(ang)])
        proj = P @ w
        out.append(Cut(c, (float(w[0]), float(w[1])),
                       float(proj.min() + frac * (proj.max() - proj.min()))))
    return out


@given(environments(max_holes=3, touching=True), st.floats(0, 1),
       st.lists(st.tuples(st.floats(0, 1), st.floats(0, np.pi), st.floats(0.05, 0.95)),
                min_size=1, max_size=8))
@settings(max_examples=60, deadline=None)
def test_cuts_keep_a_strictly_convex_conforming_partition(data, goal_s, cuts):
    env, goal = environment_and_goal(data, goal_s)
    dec = decompose(env, "auto", goal=goal)
    res = split(dec, _cuts(dec, cuts), env.tol)
    new = res.decomposition
    assert_valid_partition(env.polygon, new.vertices, new.cells, env.tol)
    # every new vertex lies on the edge its anchor names, and each piece inside its parent
    for a in res.anchors:
        p = (1 - a.t) * new.vertices[a.a] + a.t * new.vertices[a.b]
        assert np.hypot(*(new.vertices[a.vertex] - p)) <= 1e-9 * env.scale
        assert 0 < a.t < 1
    from shapely.geometry import Polygon
    for c, parent in enumerate(res.parents):  # (halfspaces: GEOS 3.14's overlay can be wrong
        A, b = dec.halfspaces(parent)         # for polygons sharing collinear edges)
        assert (new.cell_vertices(c) @ A.T - b).max() <= 1e-9 * env.scale
    # the goal stays a vertex of every cell that touches it
    g = new.vertices[new.goal_vertex]
    for c, cell in enumerate(new.cells):
        if Polygon(new.cell_vertices(c)).distance(
                __import__("shapely").geometry.Point(g)) <= env.tol:
            assert new.goal_vertex in cell


@given(environments(max_holes=3, touching=True), st.floats(0, 1), st.sampled_from([5.0, 20.0]),
       st.sampled_from(["auto", "triangles"]))
@settings(max_examples=60, deadline=None)
def test_sliver_repair_keeps_a_valid_partition(data, goal_s, min_angle, method):
    """Holes touching each other or a wall included (a touch point is one vertex of two
    rings): the points added on walls lie on them and the result is a valid partition."""
    env, goal = environment_and_goal(data, goal_s)
    dec = decompose(env, method, goal=goal, min_angle=min_angle)
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)
    for a in dec.anchors:
        p = (1 - a.t) * dec.vertices[a.a] + a.t * dec.vertices[a.b]
        assert np.hypot(*(dec.vertices[a.vertex] - p)) <= 1e-9 * env.scale and 0 < a.t < 1
    assert quality(env, dec)["wall_points"] == len(dec.anchors)


def test_sliver_repair_on_touching_holes():
    """Two holes touching at a point of a thin corridor (a sliver next to the touch point):
    this crashed the first sliver repair, which numbered ring vertices ring by ring."""
    from polyplan.geometry import RingInput, build_environment
    env = build_environment(
        RingInput("environment.boundary", np.array([[0, 0], [100, 0], [100, 4], [0, 4.0]])),
        [RingInput("h1", np.array([[20, 1], [30, 1], [25, 2.0]]), "h1"),
         RingInput("h2", np.array([[30, 1], [40, 1.5], [35, 2.5]]), "h2")])
    plain = decompose(env, "auto", (90, 2), min_angle=0)
    assert (min_angles(plain.vertices, plain.cells) < 5).any()
    dec = decompose(env, "auto", (90, 2), min_angle=5)
    assert_valid_partition(env.polygon, dec.vertices, dec.cells, env.tol)
    assert dec.anchors


def _design(cfg):
    dec = decompose(cfg.environment, "auto", cfg.objective.goal,
                    min_angle=cfg.spec.decomposition.min_angle)
    plan = plan_stabilize(dec)
    ctrl = design(cfg.name, dec, plan, cfg.spec)
    return dec, plan, ctrl, check_controllers(ctrl)


def test_pillar_hall_certifies_with_default_gains_and_no_slivers():
    """Issue 11's acceptance map: 15 x 15 pillars of 2 x 2 on a 10-unit grid in a
    152-unit square. Without the sliver repair its walls are fanned from the corners
    into 20 infeasible slivers; with it every cell certifies with K_h [1], K_V [0.02]
    and at most 2 refinement rounds are needed (none is)."""
    cfg = map_from_data(pillar_hall(), Path("pillar-hall.yaml"))
    plain = decompose(cfg.environment, "auto", cfg.objective.goal, min_angle=0)
    assert (min_angles(plain.vertices, plain.cells) < 1).sum() >= 20  # the fanned slivers
    dec, plan, ctrl, rep = _design(cfg)
    assert_valid_partition(cfg.environment.polygon, dec.vertices, dec.cells, cfg.environment.tol)
    q = quality(cfg.environment, dec)
    assert q["min_angle_deg"] > 4 and q["wall_points"] > 0
    ref = refine(cfg.name, cfg.environment, cfg.objective, cfg.spec, dec, plan, ctrl, rep)
    assert ref.certified and ref.rounds <= 2
    assert len(ref.check.certificates) == len(ref.decomposition.cells)


@given(environments(max_holes=2, touching=False), st.floats(0, 1), st.integers(0, 2**16))
@settings(max_examples=12, deadline=None)
def test_refinement_certifies_cells_too_deep_for_the_gains(data, goal_s, seed):
    """Gains chosen so that cells deeper than u_max / (2 K_V) exist: after refinement every
    cell certifies, the cells still tile the free space and stay conforming, and exact
    simulations from random starts never leave the free space."""
    import sys
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from refine import too_deep_spec  # benchmarks/refine.py

    env, goal = environment_and_goal(data, goal_s)
    spec = too_deep_spec(FIG2.spec, env.scale, 8.0)  # an eighth of the map is too deep
    u_max, K_V = spec.dynamics.input_bound, spec.gains.K_V[0]
    dec = decompose(env, "auto", goal=goal, min_angle=5.0)
    plan = plan_stabilize(dec)
    ctrl = design("random", dec, plan, spec)
    rep = check_controllers(ctrl)
    deep = [c for c in ctrl.cells
            if (c.spec.vertices @ c.spec.n + c.spec.v0).max() * K_V > 0.5 * u_max]
    assume(deep)
    from polyplan.config import StabilizeObjective
    ref = refine("random", env, StabilizeObjective(goal=tuple(goal)), spec, dec,
                 plan, ctrl, rep, min_cell_size=1e-3 * env.scale)  # the default 8 rounds
    new = ref.decomposition
    assert_valid_partition(env.polygon, new.vertices, new.cells, env.tol)
    assert ref.certified, ref.unresolved[:3]
    out = falsify(new, ref.plan, ref.controllers, 8, np.random.default_rng(seed), env.scale)
    assert out.guaranteed_crashes == 0 and out.crashes == 0, out.counterexamples[:2]


def test_refine_splits_only_failing_cells_and_reuses_the_rest():
    # fig2 with a K_V the deepest cells cannot meet: the other cells keep their controllers
    cfg = FIG2
    spec = cfg.spec.model_copy(update={"gains": cfg.spec.gains.model_copy(
        update={"K_V": (0.05,)})})
    dec = decompose(cfg.environment, "auto", cfg.objective.goal)
    plan = plan_stabilize(dec)
    ctrl = design("fig2", dec, plan, spec)
    rep = check_controllers(ctrl)
    assume_failing = [c.cell for c in rep.failed]
    assert assume_failing, "fig2 with K_V 0.05 is expected to have failing cells"
    ref = refine("fig2", cfg.environment, cfg.objective, spec, dec, plan, ctrl, rep)
    assert ref.certified and ref.rounds >= 1
    assert ref.reused_cells > 0 and ref.resolved_cells < sum(
        len(ref.decomposition.cells) for _ in range(ref.rounds))
    cut = {s.cell for s in ref.splits if s.kind == "cut" and s.round == 1}
    assert cut == set(assume_failing)
    # a fresh synthesis of the final decomposition gives the same gains; not to the last
    # digit: the cached solvers warm-start from the problem they solved before, so a cell
    # solved after a different history differs by round-off (1e-9 seen)
    fresh = design("fig2", ref.decomposition, ref.plan, spec)
    for a, b in zip(fresh.cells, ref.controllers.cells, strict=True):
        assert np.allclose(a.gains["k"], b.gains["k"], rtol=0, atol=1e-7)
    # and refinement itself is deterministic: the same inputs give the same result
    again = refine("fig2", cfg.environment, cfg.objective, spec, dec, plan, ctrl, rep)
    assert again.decomposition.cells == ref.decomposition.cells
    for a, b in zip(again.controllers.cells, ref.controllers.cells, strict=True):
        assert np.array_equal(a.gains["k"], b.gains["k"])


@pytest.mark.parametrize("path", ["fig2.yaml", "fig7.yaml", "office.yaml"])
def test_the_maps_keep_their_decomposition(path):
    """The sliver repair (5 degrees by default) leaves the shipped maps as they were."""
    cfg = load_map(ROOT / "maps" / path)
    goal = cfg.objective.goal if cfg.objective.kind == "stabilize" else None
    a = decompose(cfg.environment, "auto", goal, min_angle=0)
    b = decompose(cfg.environment, "auto", goal, min_angle=5)
    assert a.cells == b.cells and np.array_equal(a.vertices, b.vertices)


def test_deformations_carry_split_vertices_along_their_walls():
    """A vertex made on a wall by a cut follows the wall when a deformation moves the
    wall's end points (moved hole, moved vertex), so the moved cells stay valid."""
    from polyplan.config import HoleDeformation, MoveDeformation
    from polyplan.geometry.deform import invalid_cells, variants

    cfg = load_map(ROOT / "maps" / "fig7.yaml")
    env = cfg.environment
    dec = decompose(env, "auto")
    # halve every cell across its longest diagonal: points land on the obstacle's edges
    from polyplan.geometry.split import diameter
    cuts = []
    for c in range(len(dec.cells)):
        d, a, b = diameter(dec.cell_vertices(c))
        w = (b - a) / d
        cuts.append(Cut(c, (float(w[0]), float(w[1])), float(w @ (0.5 * (a + b)))))
    new = split(dec, cuts, env.tol).decomposition
    hole_ids = {i for i, p in enumerate(new.vertices[:len(dec.vertices)])
                if any(np.allclose(p, q) for q in env.hole("obstacle").vertices)}
    on_hole = [a for a in new.anchors if a.a in hole_ids and a.b in hole_ids]
    assert on_hole, "the cuts should put vertices on the obstacle's edges"
    for spec in [HoleDeformation(name="big", hole="obstacle", scale=1.2),
                 MoveDeformation(name="mv", move=[{"from": [70, 80], "to": [72, 83]}])]:
        for v in variants(spec, env, new, "deformations[0]"):
            for a in new.anchors:
                p, q, x = v.vertices[a.a], v.vertices[a.b], v.vertices[a.vertex]
                d = q - p
                off = abs(d[0] * (x[1] - p[1]) - d[1] * (x[0] - p[0])) / np.hypot(*d)
                assert off <= 1e-9 * env.scale
            assert invalid_cells(new, v.vertices, env.tol) == {}


def test_a_real_coastline_certifies_after_refinement(tmp_path):
    """Issue 11's acceptance on a real water body: the Ionian and Aegean Seas (GSHHG low
    resolution, 736 vertices, 94 islands, km) with K_V = 0.01 and |u| <= 1: open-sea cells
    deeper than 100 km are infeasible as decomposed; after refinement every cell certifies,
    the cells tile the sea, and exact simulations never crash."""
    import sys
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import realworld

    from polyplan.pipeline import RunContext, compute

    cfg = load_map(realworld.write_map(tmp_path, "l"))
    env = cfg.environment
    assert len(env.holes) >= 90 and env.n_vertices >= 700
    v = compute(cfg, "refine", RunContext())
    rep, ref = v["check"], v["refine"]
    bad = [c for c in v["synthesize"].cells if c.status != "optimal"]
    assert len(bad) >= 10
    assert all(any("CLF" in x["message"] for x in c.violations) for c in bad)
    assert ref.certified and 1 <= ref.rounds <= 8 and rep.failed
    assert len(ref.decomposition.cells) > ref.cells_before
    assert_valid_partition(env.polygon, ref.decomposition.vertices, ref.decomposition.cells,
                           env.tol)
    out = falsify(ref.decomposition, ref.plan, ref.controllers, 10,
                  np.random.default_rng(0), env.scale)
    assert out.crashes == 0 and out.certified == out.cells


def test_failures_no_cut_can_fix_are_not_split():
    """Zero error radii asked for by the map leave every margin exit cell without room:
    refinement does not split them (it would only multiply the cells) and says why."""
    spec = FIG2.spec.model_copy(update={"synthesis": FIG2.spec.synthesis.model_copy(
        update={"landmark_error": 0.0})})
    dec = decompose(FIG2.environment, "auto", FIG2.objective.goal)
    plan = plan_stabilize(dec)
    ctrl = design("fig2", dec, plan, spec)
    rep = check_controllers(ctrl)
    assert rep.failed and all("no room" in c.failures[0] for c in rep.failed)
    ref = refine("fig2", FIG2.environment, FIG2.objective, spec, dec, plan, ctrl, rep)
    assert ref.rounds == 0 and ref.stopped == "not_geometric" and not ref.certified
    assert len(ref.decomposition.cells) == len(dec.cells) and ref.unresolved


@pytest.mark.parametrize("path,limit", [("office.yaml", 15.0), ("fig7.yaml", 20.0)])
def test_max_cell_diameter_bounds_every_cell(path, limit):
    from polyplan.geometry.split import diameter
    cfg = load_map(ROOT / "maps" / path)
    goal = cfg.objective.goal if cfg.objective.kind == "stabilize" else None
    dec = decompose(cfg.environment, "auto", goal, min_angle=5, max_cell_diameter=limit)
    assert_valid_partition(cfg.environment.polygon, dec.vertices, dec.cells,
                           cfg.environment.tol)
    assert max(diameter(dec.cell_vertices(c))[0] for c in range(len(dec.cells))) <= limit
    assert len(dec.cells) > len(decompose(cfg.environment, "auto", goal, min_angle=5).cells)
    if goal is not None:
        assert np.allclose(dec.vertices[dec.goal_vertex], goal)


def test_a_large_triangles_radius_lp_survives_a_strict_highs_failure():
    # hypothesis found it (derandomized runs never drew it): on this 4,500-unit triangle the
    # refinement's cell 4 got HiGHS's "Unknown" on the rho* LP with small_matrix_value 1e-12,
    # a DesignError for the whole map; the radius LPs now try the solver's defaults once
    # more (synthesis/margins.py, Radii)
    import sys
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from refine import too_deep_spec  # benchmarks/refine.py

    from polyplan.config import StabilizeObjective
    from polyplan.geometry import RingInput, build_environment

    env = build_environment(RingInput("environment.boundary", np.array(
        [[4532.25, 16.875], [-2264.624999999999, 3941.052610898238],
         [-2264.625000000002, -3907.3026108982363]])), [])
    goal = np.array([0.9999999999996968, 16.875000000000608])
    spec = too_deep_spec(FIG2.spec, env.scale, 8.0)
    dec = decompose(env, "auto", goal=goal, min_angle=5.0)
    plan = plan_stabilize(dec)
    ctrl = design("random", dec, plan, spec)
    ref = refine("random", env, StabilizeObjective(goal=tuple(goal)), spec, dec, plan, ctrl,
                 check_controllers(ctrl), min_cell_size=1e-3 * env.scale)
    assert ref.certified, ref.unresolved[:3]
