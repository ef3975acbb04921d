"""The handoff design (FORMULATION 5b, polyplan/synthesis/entry.py): carried walls, the
certified sets they make, the vertex enumeration the LP uses, and progress first.

The certificate side (vertices of E, kept rows, the handoff LP) has its own tests; here the
sets are checked against sampled states and against SciPy's Qhull, independently of the
code that builds them."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial import HalfspaceIntersection

from polyplan.cellspec import cell_spec
from polyplan.config import load_map
from polyplan.synthesis.entry import MU, carry_walls, entry_set, propagation_order, psi_roots, vertices
from polyplan.synthesis.models import BoxSet

ROOT = Path(__file__).resolve().parents[1]
K_H, K_VEL = [0.06, 0.5], [1.0]
P1, P2 = psi_roots(K_H)
VEL = BoxSet.box(1.0)


def _ccw(pts):
    pts = np.asarray(pts, dtype=float)
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    return pts if area > 0 else pts[::-1]


def _pair(r, t):
    """Cell 0 = triangle (p, q, r) exiting through p-q into cell 1 = triangle (q, p, t),
    a goal cell with its goal at t."""
    p, q = np.array([0.0, 0.0]), np.array([0.0, 10.0])
    c0 = _ccw([p, q, r])
    c1 = _ccw([q, p, t])

    def face_of(cell, a, b):
        d = len(cell)
        for i in range(d):
            e = {tuple(cell[i]), tuple(cell[(i + 1) % d])}
            if e == {tuple(a), tuple(b)}:
                return i
        raise AssertionError

    g = int(np.flatnonzero(np.all(c1 == t, axis=1))[0])
    s0 = cell_spec(0, c0, "exit", face_of(c0, p, q), None, 1)
    s1 = cell_spec(1, c1, "goal", None, g, None)
    return s0, s1


apex = st.tuples(st.floats(-20, -1), st.floats(-8, 18))
apex_r = st.tuples(st.floats(1, 20), st.floats(-8, 18))


@given(apex, apex_r)
@settings(max_examples=60, deadline=None)
def test_carried_walls_make_every_leaving_state_enter_the_next_set(r, t):
    """Sampled states leaving cell 0 (on the exit face, moving out, in E_0) are in E_1: the
    handoff holds by construction, checked here by sampling, not by the LP that built it."""
    s0, s1 = _pair(np.array(r), np.array(t))
    walls, done = carry_walls([s0, s1], [1, 0], VEL.A, VEL.b, K_H)
    assert done
    E0 = entry_set(s0, walls[0], VEL.A, VEL.b, K_H, K_VEL)
    E1 = entry_set(s1, walls[1], VEL.A, VEL.b, K_H, K_VEL)
    rng = np.random.default_rng(0)
    p, q = s0.vertices[s0.exit_face], s0.vertices[(s0.exit_face + 1) % 3]
    n_in = 0
    for _ in range(400):
        x = p + rng.uniform(0, 1) * (q - p)
        v = rng.uniform(-1, 1, 2)
        if rng.uniform() < 0.3:  # slow states near the corners matter most
            v *= rng.uniform(0, 0.05)
        s = np.r_[x, v]
        if s0.n @ v > 0 or np.any(E0.values(s) < 0):
            continue
        n_in += 1
        assert np.all(E1.values(s) >= -1e-9 * (1 + np.abs(E1.h))), (s, E1.values(s))
    assert n_in > 0


@given(apex, apex_r)
@settings(max_examples=60, deadline=None)
def test_a_carried_wall_equals_the_next_wall_on_the_exit_face_and_spares_the_cell(r, t):
    """h' = h_w + mu |a| V: equal to h_w on the exit face, and (mu = 1, a face of the next
    cell through a corner of the exit face) non-negative on the whole cell: it limits speed,
    never position."""
    s0, s1 = _pair(np.array(r), np.array(t))
    walls, _ = carry_walls([s0, s1], [1, 0], VEL.A, VEL.b, K_H)
    carried = [w for w in walls[0] if w.carried]
    p, q = s0.vertices[s0.exit_face], s0.vertices[(s0.exit_face + 1) % 3]
    for w in carried:
        i = w.source[1]
        a, b = s1.A[i], s1.b[i]
        k = np.linalg.norm(a - MU * np.linalg.norm(a) * s0.n)  # stored with a unit normal
        for x in (p, q, 0.5 * (p + q), 0.3 * p + 0.7 * q):
            assert w.b - w.a @ x == pytest.approx((b - a @ x) / k, abs=1e-9)
        assert np.linalg.norm(w.a) == pytest.approx(1.0)
        assert MU == 1.0
        # the half-plane contains the cell when theta' <= pi - theta / 2 at the corner the
        # wall shares with the exit face (docs/formulation.md, carried walls); past it the
        # wall forbids positions of the cell near that corner, which are then outside its
        # certified set (sound). The doc's argument that such a wall is never carried
        # (theta + theta' >= pi makes it implied) fails at r = (-1, 16), t = (1, 10): it is
        # carried there and cuts the cell (issue notes).
        corner = p if abs(w.b - w.a @ p) <= 1e-9 * (1 + abs(w.b)) else q
        if _angle(s0.vertices, corner) <= np.pi - _angle(s1.vertices, corner) / 2 + 1e-9:
            assert np.all(w.b - s0.vertices @ w.a >= -1e-9)


def _angle(vertices: np.ndarray, corner: np.ndarray) -> float:
    """The interior angle of the convex polygon ``vertices`` at its vertex ``corner``."""
    k = int(np.argmin(np.abs(vertices - corner).sum(axis=1)))
    a, b = vertices[k - 1] - vertices[k], vertices[(k + 1) % len(vertices)] - vertices[k]
    return float(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_a_straight_continuation_needs_no_carried_wall():
    """Collinear faces at both corners (a rectangle cut in two): the next cell's walls are
    implied on the leaving states, nothing is carried (FORMULATION 5b)."""
    a = cell_spec(0, [[0, 0], [10, 0], [10, 5], [0, 5]], "exit", 1, None, 1)
    b = cell_spec(1, [[10, 0], [20, 0], [20, 5], [10, 5]], "goal", None, 1, None)
    walls, done = carry_walls([a, b], [1, 0], VEL.A, VEL.b, K_H)
    assert done and not any(w.carried for w in walls[0])


def test_a_corner_needs_a_speed_limit():
    """The next cell turns at the corner (0, 0): without the carried wall some state leaves
    cell 0 into cell 1 outside E_1 (the paper design's crash); with it none does, and the
    slowed velocity of such a state is in E_0."""
    s0, s1 = _pair(np.array([-8.0, 5.0]), np.array([6.0, -6.0]))
    walls, _ = carry_walls([s0, s1], [1, 0], VEL.A, VEL.b, K_H)
    assert any(w.carried for w in walls[0])
    E0 = entry_set(s0, walls[0], VEL.A, VEL.b, K_H, K_VEL)
    E1 = entry_set(s1, walls[1], VEL.A, VEL.b, K_H, K_VEL)
    plain = entry_set(s0, [w for w in walls[0] if not w.carried], VEL.A, VEL.b, K_H, K_VEL)
    rng = np.random.default_rng(3)
    bad = []
    for _ in range(2000):
        x = np.array([0.0, rng.uniform(0, 2)])
        v = rng.uniform(-1, 1, 2)
        s = np.r_[x, v]
        if s0.n @ v <= 0 and np.all(plain.values(s) >= 0) and np.any(E1.values(s) < -1e-9):
            bad.append(s)
    assert bad  # leaving the plain set can enter cell 1 outside its set
    for s in bad:
        assert np.any(E0.values(s) < 0)  # the carried wall forbids every one of them
        v = E0.velocity_into(s[:2], s[2:])
        assert v is not None and np.all(E0.values(np.r_[s[:2], v]) >= -1e-12)


@st.composite
def polytopes(draw):
    """A random bounded polytope in R^4: a box with random cuts through its interior."""
    k = draw(st.integers(0, 8))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    G = np.vstack([np.eye(4), -np.eye(4), rng.normal(size=(k, 4))])
    h = np.concatenate([rng.uniform(0.5, 3, 8), rng.uniform(0.2, 2, k)])
    return G, h


@given(polytopes())
@settings(max_examples=60, deadline=None)
def test_vertex_enumeration_agrees_with_qhull(P):
    G, h = P
    V = vertices(G, h)
    hs = HalfspaceIntersection(np.hstack([G, -h[:, None]]), np.zeros(4))
    Q = np.unique(np.round(hs.intersections, 7), axis=0)
    assume(len(Q) > 0)
    mine = np.unique(np.round(V, 7), axis=0)
    assert len(mine) == len(Q)
    d = np.abs(mine[:, None, :] - Q[None, :, :]).max(axis=2)
    assert d.min(axis=1).max() < 1e-6 and d.min(axis=0).max() < 1e-6


def test_progress_first_every_exit_cell_keeps_a_strict_clf_slack():
    """Without progress first, cell 6 of fig2-order2 gives up all progress (S_l = 0) for
    barrier slack; the design keeps S_l <= margin_fraction * S_l* < 0 in every exit cell."""
    from polyplan.pipeline import compute

    cfg = load_map(ROOT / "maps" / "fig2-order2.yaml")
    ctrl = compute(cfg, "synthesize")["synthesize"]
    assert ctrl.design == "handoff"
    exits = [c for c in ctrl.cells if c.spec.mode == "exit"]
    assert exits and all(c.slacks["S_l"] < -1e-3 for c in exits)
    assert all(c.entry_set is not None for c in ctrl.cells)
    assert sum(c.entry_set.carried for c in ctrl.cells) >= 1


def test_speed_limits_of_a_corner_are_the_carried_walls_sines():
    """A carried wall through the corner p caps the speed towards it at p1 * dist(x, line),
    at least p1 * min(sine to the cell's edges at p) * |x - p|: checked against the angle
    computed from the geometry directly."""
    s0, s1 = _pair(np.array([-8.0, 5.0]), np.array([6.0, -6.0]))
    walls, _ = carry_walls([s0, s1], [1, 0], VEL.A, VEL.b, K_H)
    E0 = entry_set(s0, walls[0], VEL.A, VEL.b, K_H, K_VEL)
    lims = E0.speed_limits(s0.vertices, P1)
    assert len(lims) == E0.carried >= 1
    for lim in lims:
        if lim["corner"] is None:
            continue
        p = np.array(lim["corner"])
        t = np.array([-lim["towards"][1], lim["towards"][0]])  # direction of the line
        sines = []
        for q in s0.vertices:
            if np.allclose(q, p):
                continue
            d = (q - p) / np.linalg.norm(q - p)
            sines.append(abs(d[0] * t[1] - d[1] * t[0]))
        # the cell's edges at p are the extreme directions: the two smallest sines among
        # the directions to the other vertices of a triangle are those edges
        assert lim["per_distance"] == pytest.approx(P1 * min(sines), rel=1e-9)


def test_safe_speed_is_the_largest_box_inside_the_set():
    s0, s1 = _pair(np.array([-8.0, 5.0]), np.array([6.0, -6.0]))
    walls, _ = carry_walls([s0, s1], [1, 0], VEL.A, VEL.b, K_H)
    E0 = entry_set(s0, walls[0], VEL.A, VEL.b, K_H, K_VEL)
    rng = np.random.default_rng(5)
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
    w = rng.dirichlet(np.ones(3), size=40)
    for x in w @ s0.vertices:
        r = float(E0.safe_speed(x)[0])
        assert r >= 0
        inside = [np.all(E0.values(np.r_[x, r * c]) >= -1e-12) for c in corners]
        assert all(inside)
        bigger = [np.all(E0.values(np.r_[x, (r + 1e-6) * c]) >= 0) for c in corners]
        assert not all(bigger)


def test_check_json_round_trips_the_speed_limits():
    from polyplan import artifacts
    from polyplan.certify import check_controllers
    from polyplan.pipeline import compute

    cfg = load_map(ROOT / "maps" / "apartment-order2.yaml")
    rep = check_controllers(compute(cfg, "synthesize")["synthesize"])
    assert rep.speed_limits and not rep.failed
    data = artifacts.check_to_json(cfg.name, rep)
    back = artifacts.check_from_json(data)
    assert back.speed_limits == rep.speed_limits
    assert artifacts.check_to_json(cfg.name, back) == data


def test_a_floor_plan_certifies_at_second_order_after_refinement():
    """The office floor plan (doors, pillars, thin walls) with a double integrator: 4 cells
    are too large for the CLF rate; refinement halves them and the whole design certifies,
    and exact simulations from random starts in the certified sets all arrive."""
    import polyplan
    from polyplan.falsify import falsify

    text = (ROOT / "maps" / "office.yaml").read_text()
    text = text.replace("name: office", "name: office-order2").replace(
        "dynamics: {order: 1, input_bound: 1.0}",
        "dynamics: {order: 2, input_bound: 1.0, velocity_bound: 0.5}").replace(
        "gains: {K_h: [1.0], K_V: [0.02]}",
        "gains: {K_h: [0.06, 0.5], K_V: [0.01, 0.5], K_vel: [1.0]}")
    m = polyplan.Map.from_dict(__import__("yaml").safe_load(text), base=ROOT / "maps")
    d = polyplan.synthesize(m)
    assert d.certified and d.refinement.rounds >= 1
    assert all(c.entry_set is not None for c in d.controllers.cells)
    res = falsify(d.decomposition, d.plan, d.controllers, 12, np.random.default_rng(0),
                  m.config.environment.scale, 0.5)
    assert res.map_certified and res.crashes == 0 and res.guaranteed_crashes == 0
    assert res.trajectories - res.outside >= 10


def test_configuration_of_the_handoff_design(tmp_path):
    from click.testing import CliRunner

    from polyplan.cli import main

    base = (ROOT / "maps" / "fig2-order2.yaml").read_text()
    cases = [
        ("synthesis: {landmark_error: 0.1}",
         "synthesis.landmark_error: is only used with design 'margin'"),
        ("synthesis: {design: paper, margin_fraction: 0.3}",
         "synthesis.margin_fraction: is only used with design 'margin'"),
    ]
    for i, (extra, message) in enumerate(cases):
        p = tmp_path / f"m{i}.yaml"
        p.write_text(base + extra + "\n")
        r = CliRunner().invoke(main, ["validate", str(p)])
        assert r.exit_code == 2 and message in r.output, (extra, r.output)
    p = tmp_path / "ok.yaml"  # the progress fraction is the handoff design's one option
    p.write_text(base + "synthesis: {design: handoff, margin_fraction: 0.3}\n")
    r = CliRunner().invoke(main, ["validate", str(p)])
    assert r.exit_code == 0, r.output
    # the margin design (FORMULATION 4f) is opt-in for order 2, with its keys
    p.write_text(base + "synthesis: {design: margin, landmark_error: 0.1}\n")
    r = CliRunner().invoke(main, ["validate", str(p)])
    assert r.exit_code == 0, r.output


# ---- findings of the independent review, each with its reproduction


def test_a_carried_wall_that_cannot_be_kept_is_an_infeasible_cell_not_a_crash():
    """Velocity bound 4x the input bound: some cells cannot keep their carried walls' speed
    limits. The synthesis reports them as infeasible cells (a one-line reason each) instead
    of failing with a KeyError."""
    from polyplan.pipeline import compute

    cfg = load_map(ROOT / "tests" / "data" / "handoff-fast.yaml")
    ctrl = compute(cfg, "synthesize")["synthesize"]
    bad = ctrl.infeasible
    assert bad
    assert all(c.violations and c.violations[0]["message"].startswith(f"cell {c.spec.id}: ")
               for c in bad)
    fams = {v["family"] for c in bad for v in c.violations}
    assert "handoff" in fams
    line = next(v["message"] for c in bad for v in c.violations if v["family"] == "handoff")
    assert "speed limit of carried wall" in line and "with velocity" in line


def _fig2_order2():
    from polyplan.pipeline import compute

    cfg = load_map(ROOT / "maps" / "fig2-order2.yaml")
    return compute(cfg, "synthesize")["synthesize"]


def test_a_stored_cell_that_hands_off_to_itself_is_not_certified():
    """With next_cell = its own id the inclusion L_j in E_next holds trivially; the check
    refuses the structure instead (and the other inconsistencies a hand-edited file can
    have: barrier faces, n and v0, faces that are not the vertices')."""
    import dataclasses

    from polyplan.certify import check_controllers

    for tamper, words in [
        (lambda s: dataclasses.replace(s, next_cell=s.id), "hands off to itself"),
        (lambda s: dataclasses.replace(s, barrier_faces=s.barrier_faces[1:]), "barrier faces"),
        (lambda s: dataclasses.replace(s, v0=s.v0 + 1.0), "Lyapunov direction"),
        (lambda s: dataclasses.replace(s, b=s.b + 0.5), "faces A, b"),
    ]:
        ctrl = _fig2_order2()
        c0 = next(c for c in ctrl.cells if c.spec.mode == "exit")
        c0.spec = tamper(c0.spec)
        rep = check_controllers(ctrl)
        cert = rep.certificates[c0.spec.id]
        assert not cert.certified and any(words in f for f in cert.failures), cert.failures


def test_a_set_that_never_reaches_its_exit_face_fails_the_handoff():
    """An exit row a hair inside the face leaves no state on the exit face: nothing leaves,
    which with a strict ECLF is a numerical inconsistency, not a handoff that holds."""
    import dataclasses

    from polyplan.entry_set import EntrySet
    from polyplan.handoff import check_handoffs

    ctrl = _fig2_order2()
    c = next(c for c in ctrl.cells if c.spec.mode == "exit")
    E = c.entry_set
    r = E.kind.index("exit")
    h = E.h.copy()
    h[r] -= 1e-6
    c.entry_set = EntrySet(E.G, h, E.rate, E.kind, E.source)
    (ho,) = check_handoffs(ctrl)[c.spec.id]
    assert not ho.holds and ho.kind == "empty" and "no state of the cell's certified" in ho.line()
    assert dataclasses.replace(ho).what() == "no leaving state"


def test_a_start_velocity_outside_the_velocity_set_is_not_a_certified_start():
    import polyplan

    d = polyplan.synthesize(ROOT / "maps" / "uncertified" / "fig2-order2-paper.yaml")
    r = d.simulate([10.0, 45.0], [5.0, 0.0])  # |v_i| <= 1 is the velocity set
    assert not r.trajectory.certified_start and "velocity row 0" in r.trajectory.message
    assert d.simulate([10.0, 45.0], [0.1, 0.0]).trajectory.certified_start


def test_a_moved_goal_is_not_certified_at_second_order():
    """Order 2: the practical criterion for goal cells proves nothing (their states can
    cross the faces through a moved goal), so a variant is certified only when its goal
    cells certify exactly; moving the goal of fig2-order2 breaks them, and indeed exact
    simulations from the goal cells' sets then cross faces."""
    import polyplan
    from polyplan.deformation import _evaluate
    from polyplan.falsify import falsify
    from polyplan.geometry.decompose import Decomposition
    from polyplan.geometry.deform import Variant

    d = polyplan.synthesize(ROOT / "maps" / "fig2-order2.yaml")
    dec, plan, ctrl = d.decomposition, d.plan, d.controllers
    env = d.map.config.environment
    V = dec.vertices.copy()
    V[dec.goal_vertex] += (0.5, 0.3)
    res, dctrl = _evaluate(Variant("goal moved", V, None, 1.0), dec, plan, ctrl, env.tol)
    assert res.exit_certified == res.exit_cells and res.strict_goals
    assert res.goal_exact < res.goal_cells and not res.all_certified
    ddec = Decomposition(V, dec.cells, dec.method, dec.goal_vertex)
    f = falsify(ddec, plan, dctrl, 60, np.random.default_rng(0), env.scale, 1.0)
    assert f.crashes > 0 and f.guaranteed_crashes == 0  # the crashes are where it says so


def test_a_cell_without_progress_keeps_the_tie_broken_gains():
    """An exit cell whose progress-first LP finds no progress (here: fig2-order2 with a
    K_V its cells cannot meet) is reported with that LP's gains after the tie-break (4c:
    the unique minimum-norm gains), not with whatever vertex the LP solver stopped at
    (found by review)."""
    from polyplan.config import load_map
    from polyplan.geometry import decompose
    from polyplan.planning import make_plan
    from polyplan.synthesis.design import design
    from polyplan.synthesis.designs import Setup
    from polyplan.synthesis.designs.handoff import HANDOFF_DESIGN
    from polyplan.synthesis.solve import ConicCache

    cfg = load_map(ROOT / "maps" / "fig2-order2.yaml")
    spec = cfg.spec.model_copy(update={"gains": cfg.spec.gains.model_copy(
        update={"K_V": (0.06, 0.5)})})
    dec = decompose(cfg.environment, "auto", goal=spec.objective.goal)
    plan = make_plan(dec, cfg.environment, spec.objective)
    ctrl = design("x", dec, plan, spec)
    stuck = [c for c in ctrl.cells if c.spec.mode == "exit" and c.status != "optimal"]
    assert stuck
    model = ctrl.model
    setup = Setup(model, model.design_gains(spec.gains), ctrl.input_set, ctrl.velocity_set,
                  {"S_l": 1.0}, spec.synthesis, ConicCache(), spec.dynamics.velocity_bound)
    walls, _ = carry_walls([c.spec for c in ctrl.cells], propagation_order(plan),
                           ctrl.velocity_set.A, ctrl.velocity_set.b, spec.gains.K_h)
    for c in stuck:
        frame = setup.frame(dec, c.spec)  # as the design solves it (polyplan/frame.py)
        Q, carried = HANDOFF_DESIGN.in_frame(c.entry_set, walls[c.spec.id], frame)
        tied = setup.solve(setup.nominal(c.spec.in_frame(frame, rounded=True), frame, Q=Q,
                                         walls=carried))
        gains = model.gains_to_map(model.stored_gains(tied.block), frame)
        assert np.allclose(c.gains["K1"], gains["K1"], atol=1e-9)
        assert np.allclose(c.gains["K2"], gains["K2"], atol=1e-9)
