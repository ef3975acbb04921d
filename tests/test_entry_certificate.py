"""The certificate of second-order cells with a certified set E (FORMULATION 5b): the
vertex enumeration of E, the invariance rows, E inside the cell and the velocity set, the
handoff L_j ⊂ E_next, simulation starts in E, and exact simulations as witnesses.

The closed-form cell: the square [0, 10]^2 leaving through x1 = 10 (face 1), with
``u = (a - d v1, -d v2)`` (``K1`` moves the landmarks' constant part only, ``Kbar = 0``,
``K2 = -d I``), ``K_h = [0.06, 0.5]`` (``p1 = 0.3``, ``p2 = 0.2``), ``K_V = [0.01, 0.5]``,
``K_vel = [1]``, ``|v_i| <= 1``, and ``E`` = cell x velocity box ∩ {psi_i >= 0}. With
``d = k1`` every kept row holds (e.g. the bottom face's psi row: ``psidot + p2 psi =
(k1 - d) v2 + k0 x2``) and the ECLF margin is ``a - 10 c0``.
"""

from __future__ import annotations

import itertools
import json
import types
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.optimize import linprog

from polyplan.artifacts import check_from_json, check_to_json, controllers_from_json
from polyplan.cellspec import cell_spec
from polyplan.certify import certify_cell, check_controllers
from polyplan.entry_set import EntrySet
from polyplan.handoff import check_handoffs, entry_margin, into_entry_set
from polyplan.polytope import combinatorial_vertices, unit_rows, vertices
from polyplan.simulate import cell_loop, sample, simulate
from polyplan.synthesis.design import ControllerCell, Controllers
from polyplan.synthesis.models import BoxSet
from polyplan.trajectories import SimSettings, simulate_start

DATA = Path(__file__).parent / "data" / "entry_sets"
SAMPLES = ("fig2", "fig7", "apartment")
P1, P2 = 0.3, 0.2
GAINS = {"K_h": [0.06, 0.5], "K_V": [0.01, 0.5], "K_vel": [1.0]}


# ------------------------------------------------------------------ vertex enumeration


def brute_vertices(G, h, tol=1e-9):
    """Every choice of 4 rows, solved, kept when it satisfies all rows: the reference."""
    G = np.asarray(G, float)
    h = np.asarray(h, float)
    norm = np.linalg.norm(G, axis=1)
    G, h = G / norm[:, None], h / norm
    scale = 1.0 + np.abs(h).max()
    out = []
    for idx in itertools.combinations(range(len(G)), 4):
        M = G[list(idx)]
        with np.errstate(all="ignore"):
            det = np.linalg.det(M)
        if not abs(det) >= 1e-9:
            continue
        p = np.linalg.solve(M, h[list(idx)])
        if np.all(G @ p <= h + tol * scale) and \
                not any(np.abs(p - q).max() <= 1e-7 * scale for q in out):
            out.append(p)
    return np.array(out).reshape(-1, 4)


def hull_distance(q, P) -> float:
    """The inf-norm distance from ``q`` to the convex hull of the points ``P`` (an LP)."""
    k, n = P.shape
    c = np.zeros(k + 1)
    c[-1] = 1.0
    A = np.block([[P.T, -np.ones((n, 1))], [-P.T, -np.ones((n, 1))]])
    b = np.concatenate([q, -q])
    lp = linprog(c, A_ub=A, b_ub=b, A_eq=np.append(np.ones(k), 0.0)[None], b_eq=[1.0],
                 bounds=[(0, None)] * (k + 1), method="highs")
    assert lp.status == 0
    return float(lp.fun)


def same_points(P, Q, tol):
    """The two point sets have the same convex hull up to ``tol`` (Hausdorff, inf-norm):
    what the certificate needs. Almost coincident vertices of a near-degenerate set may be
    merged by one enumeration and not by the other; a point matched by a point is cheap,
    the others are measured against the hull."""
    if len(P) == 0 or len(Q) == 0:
        return len(P) == len(Q)
    for A, B in ((P, Q), (Q, P)):
        for p in A:
            if np.min(np.abs(B - p).max(axis=1)) > tol and hull_distance(p, B) > tol:
                return False
    return True


@st.composite
def polytopes(draw):
    """A box in R^4 (random half-widths) cut by random rows: generic ones, rows through a
    vertex of the box (degenerate vertices), duplicates and scaled duplicates; moved by a
    random translation. Bounded; non-empty (the origin before the move is inside)."""
    w = np.array(draw(st.lists(st.floats(0.5, 3.0), min_size=4, max_size=4)))
    G = np.vstack([np.eye(4), -np.eye(4)])
    h = np.concatenate([w, w])
    for _ in range(draw(st.integers(0, 7))):
        how = draw(st.sampled_from(["generic", "vertex", "duplicate", "scaled"]))
        if how in ("duplicate", "scaled"):
            r = draw(st.integers(0, len(h) - 1))
            f = 1.0 if how == "duplicate" else draw(st.floats(0.2, 5.0))
            G = np.vstack([G, f * G[r]])
            h = np.append(h, f * h[r])
            continue
        g = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
        assume(np.linalg.norm(g) > 0.1)
        if how == "generic":
            off = draw(st.floats(0.05, 1.0)) * np.abs(g) @ w
        else:  # through a box vertex on the far side: that vertex becomes degenerate
            signs = np.array(draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=4,
                                           max_size=4)))
            off = float(g @ (signs * w))
            assume(off > 0.05 * np.abs(g) @ w)
        G = np.vstack([G, g])
        h = np.append(h, off)
    t = np.array(draw(st.lists(st.floats(-5, 5), min_size=4, max_size=4)))
    return G, h + G @ t


@given(polytopes())
def test_vertices_match_the_brute_force_enumeration(poly):
    G, h = poly
    ref = brute_vertices(G, h)
    got = vertices(G, h)
    assert got.ok
    tol = 1e-7 * got.scale
    assert np.all(got.points @ G.T <= h + 1e-9 * got.scale * np.linalg.norm(G, axis=1))
    assert same_points(got.points, ref, tol), (len(got.points), len(ref))
    Gn, hn = unit_rows(G, h)
    assert same_points(combinatorial_vertices(Gn, hn, 1e-9 * got.scale), ref, tol)


def test_empty_flat_and_unbounded_sets_are_answered_not_raised():
    G = np.vstack([np.eye(4), -np.eye(4)])
    box = np.ones(8)
    assert vertices(G, box).ok and len(vertices(G, box).points) == 16
    empty = box.copy()
    empty[0], empty[4] = -1.0, -1.0  # x1 <= -1 and x1 >= 1
    assert vertices(G, empty).status == "empty"
    flat = box.copy()
    flat[0], flat[4] = 0.0, 0.0  # x1 = 0
    assert vertices(G, flat).status == "flat"
    assert vertices(G[1:], box[1:]).status == "unbounded"


# --------------------------------------------------------------- the closed-form cell


SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])


def square_set(spec, vmax=1.0, wall=None, next_id=1):
    """E = cell x velocity box ∩ {psi_i >= 0 for the barrier faces} (and optionally a wall
    ``a . x <= b`` carried from ``next_id`` with its psi row)."""
    G, h, rate, kind, src = [], [], [], [], []

    def row(g, hh, c, k, s):
        G.append(g)
        h.append(hh)
        rate.append(c)
        kind.append(k)
        src.append(s)

    for i, (a, b) in enumerate(zip(spec.A, spec.b, strict=True)):
        ex = spec.mode == "exit" and i == spec.exit_face
        row([a[0], a[1], 0, 0], b, np.nan if ex else P1, "exit" if ex else "face", (spec.id, i))
    for a in np.vstack([np.eye(2), -np.eye(2)]):
        row([0, 0, a[0], a[1]], vmax, 1.0, "velocity", None)
    walls = [(spec.A[i], spec.b[i], (spec.id, i), "face") for i in spec.barrier_faces]
    if wall is not None:
        walls.append((wall[0], wall[1], (next_id, -1), "wall"))
    for a, b, s, k in walls:
        if k == "wall":
            row([a[0], a[1], 0, 0], b, P1, "wall", s)
        row([P1 * a[0], P1 * a[1], a[0], a[1]], P1 * b, P2, "psi", s)
    return EntrySet(np.array(G, float), np.array(h, float), np.array(rate, float),
                    tuple(kind), tuple(src))


def square_cell(a=0.3, d=0.5, offset=(0.0, 0.0), cid=0, mode="exit", next_cell=None,
                wall=None, vmax=1.0):
    verts = SQUARE + np.asarray(offset)
    spec = cell_spec(cid, verts, mode, 1 if mode == "exit" else None,
                     None if mode == "exit" else 1, next_cell)
    B = np.array([[a / 10.0, 0.0], [0.0, 0.0]])  # B (y1 - y0) = (a, 0), Kbar = 0
    K1 = np.hstack([-B, B, np.zeros((2, 2)), np.zeros((2, 2))])
    es = square_set(spec, vmax, wall)
    return ControllerCell(spec, "optimal", {"K1": K1, "K2": -d * np.eye(2)}, {}, 0.0,
                          design="handoff", entry_set=es)


def design(*cells, input_bound=None):
    return Controllers("test", 2, dict(GAINS),
                       None if input_bound is None else BoxSet.box(input_bound),
                       BoxSet.box(1.0), list(cells))


def test_closed_form_cell_is_certified_with_its_known_margins():
    cell = square_cell()
    ctrl = design(cell, input_bound=1.0)
    cert = certify_cell(ctrl, cell)
    assert cert.certified, cert.failures
    inv = [m for m in cert.margins if m.family == "invariance"]
    assert sorted(m.index for m in inv) == [r for r in range(len(cell.entry_set.h))
                                            if r != 1]  # every row but the exit row
    assert cert.worst("invariance") == pytest.approx(0.0, abs=1e-12)  # face rows: psi = 0
    assert cert.worst("clf") == pytest.approx(0.3 - 10 * 0.01)  # a - 10 c0
    assert cert.worst("input") == pytest.approx(1.0 - (0.3 + 0.5))  # |a - d v1| <= 0.8


def test_a_too_strong_damping_breaks_the_psi_rows_of_the_side_faces():
    """``d = 0.6 > k1``: at ``x2 = 0`` moving away (``v2 = 1``) the bottom face's psi row
    has ``psidot + p2 psi = (k1 - d) v2 = -0.1``; unit row: ``-0.1 / sqrt(1 + p1^2)``."""
    cell = square_cell(d=0.6)
    cert = certify_cell(design(cell), cell)
    es = cell.entry_set
    bad = {m.index: m for m in cert.margins if m.family == "invariance" and not m.holds}
    psi = {s[1]: r for r, (k, s) in enumerate(zip(es.kind, es.source, strict=True))
           if k == "psi"}
    assert set(bad) == {psi[0], psi[2]}  # bottom and top; the left face still holds
    m = bad[psi[0]]
    assert m.margin == pytest.approx(-0.1 / np.hypot(1, P1))
    assert m.vertex[1] == pytest.approx(0.0) and m.vertex[3] == pytest.approx(1.0)
    line = f"invariance[{psi[0]}] (psi row {psi[0]} of face 0 of cell 0, rate 0.2) is violated"
    assert any(f.startswith(line) for f in cert.failures), cert.failures


def test_a_carried_wall_the_field_pushes_into_fails_as_invariance_only():
    """A wall ``x1 + x2 <= 19`` carried from cell 1: the constant push ``a`` along x1 hits
    it, ``a_w . u + k1 a_w . v - k0 h_w = a / sqrt 2`` on it. No barrier row sees it."""
    wall = (np.array([1.0, 1.0]) / np.sqrt(2), 19 / np.sqrt(2))
    cell = square_cell(wall=wall)
    cert = certify_cell(design(cell), cell)
    assert not cert.certified
    assert all(m.holds for m in cert.margins if m.family != "invariance")
    r = len(cell.entry_set.h) - 1  # the wall's psi row
    (m,) = [m for m in cert.margins if m.family == "invariance" and not m.holds]
    assert m.index == r
    assert m.margin == pytest.approx(-0.3 / np.sqrt(2) / np.hypot(1, P1))
    assert any(f"psi row {r} carried from cell 1, rate 0.2" in f for f in cert.failures)


def _with_row(es, r, h=None, rate=None):
    hh, rr = es.h.copy(), es.rate.copy()
    if h is not None:
        hh[r] = h
    if rate is not None:
        rr[r] = rate
    return EntrySet(es.G, hh, rr, es.kind, es.source)


def test_rates_must_be_non_negative_and_only_the_exit_face_may_have_none():
    cell = square_cell()
    es = cell.entry_set
    cell.entry_set = _with_row(es, 0, rate=np.nan)  # bottom face row without rate
    cert = certify_cell(design(cell), cell)
    assert any("face row 0 of face 0 of cell 0 has no rate but is not the cell's exit face"
               in f for f in cert.failures), cert.failures
    cell.entry_set = _with_row(es, 0, rate=-0.1)
    cert = certify_cell(design(cell), cell)
    assert any("has a rate -0.1" in f for f in cert.failures), cert.failures
    # a goal cell has no exit: a row without a rate is refused there
    goal = square_cell(mode="goal")
    goal.entry_set = _with_row(goal.entry_set, 1, rate=np.nan)
    assert any("has no rate" in f for f in certify_cell(design(goal), goal).failures)


def test_the_set_must_lie_in_the_cell_and_the_velocity_set():
    cell = square_cell()
    cell.entry_set = _with_row(cell.entry_set, 0, h=1.0)  # x2 >= -1
    cert = certify_cell(design(cell), cell)
    assert any("not inside the cell (face 0 exceeded by 1 " in f for f in cert.failures), \
        cert.failures
    cell = square_cell()
    cell.entry_set = _with_row(cell.entry_set, 4, h=2.0)  # v1 <= 2
    cert = certify_cell(design(cell), cell)
    assert any("not inside the velocity set (row 0 exceeded by 1 " in f
               for f in cert.failures), cert.failures


@pytest.mark.parametrize("how, words", [("empty", "is empty"), ("flat", "has no interior")])
def test_an_empty_or_flat_set_is_a_clear_failure(how, words):
    cell = square_cell()
    es = cell.entry_set
    # bottom face row x2 >= h: empty above the top face, flat on it
    cell.entry_set = _with_row(es, 0, h=-11.0 if how == "empty" else -10.0)
    ctrl = design(cell)
    cert = certify_cell(ctrl, cell)
    assert not cert.certified and any(words in f for f in cert.failures), cert.failures
    assert not check_controllers(ctrl).certificates[0].certified


def test_complex_K_V_poles_refuse_an_exit_cell_with_a_set():
    cell = square_cell()
    ctrl = design(cell)
    ctrl.gains["K_V"] = [0.1, 0.5]  # s^2 + 0.5 s + 0.1: complex
    fails = certify_cell(ctrl, cell).failures
    assert any(f.startswith("gains.K_V:") and "complex poles" in f for f in fails), fails
    rep = check_controllers(ctrl)  # the gains' line once, not twice
    assert sum(f.startswith("gains.K_V:") for f in rep.certificates[0].failures) == 1


def test_without_a_set_the_rows_are_evaluated_on_cell_x_velocity_box():
    cell = square_cell()
    with_set = certify_cell(design(cell), cell)
    cell.entry_set = None
    plain = certify_cell(design(cell), cell)
    assert {m.family for m in plain.margins} == {"clf", "barrier", "velocity"}
    box = [list(p) + list(v) for p in SQUARE for v in BoxSet.box(1.0).vertices]
    assert all(m.vertex in box for m in plain.margins)
    assert {m.name for m in plain.margins} < {m.name for m in with_set.margins}


# -------------------------------------------------------------------------- handoff


def two_squares(next_vmax=1.0):
    a = square_cell(cid=0, next_cell=1)
    b = square_cell(cid=1, offset=(10.0, 0.0))
    b.entry_set = square_set(b.spec, vmax=1.0)
    if next_vmax != 1.0:  # the next cell's v1 <= next_vmax
        b.entry_set = _with_row(b.entry_set, 4, h=next_vmax)
    return a, b


def test_collinear_squares_hand_off_and_a_smaller_next_set_does_not():
    a, b = two_squares()
    hs = check_handoffs(design(a, b))
    assert list(hs) == [0] and len(hs[0]) == len(b.entry_set.h)
    assert all(h.holds for h in hs[0])
    a, b = two_squares(next_vmax=0.5)
    ctrl = design(a, b)
    worst = min(check_handoffs(ctrl)[0], key=lambda h: h.value)
    assert (worst.row, worst.kind, worst.source) == (4, "velocity", None)
    assert worst.value == pytest.approx(-0.5) and worst.v[0] == pytest.approx(1.0)
    assert worst.x[0] == pytest.approx(10.0)
    cert = check_controllers(ctrl).certificates[0]
    assert cert.failures == [cert.handoff_failure]
    assert cert.handoff_failure.startswith(
        "handoff to cell 1 fails: leaving through its exit face at (10, ")
    assert "(velocity row 4 violated by 0.5)" in cert.handoff_failure


def test_mixed_designs_and_an_empty_leaving_set():
    a, b = two_squares()
    b.entry_set = None  # the next cell stands for its psi set
    hs = check_handoffs(design(a, b))[0]
    assert hs and all(h.holds for h in hs) and {h.kind for h in hs} == {"face", "psi"}
    a, b = two_squares()
    # nothing can leave: v1 <= -0.5 in the cell being left (never moving out). With a
    # strict ECLF that cannot happen, so it is refused, not passed vacuously (review)
    a.entry_set = _with_row(a.entry_set, 4, h=-0.5)
    (h,) = check_handoffs(design(a, b))[0]
    assert not h.holds and h.kind == "empty"


def test_the_check_report_round_trips_with_set_rows():
    a, b = two_squares(next_vmax=0.5)
    rep = check_controllers(design(a, b))
    data = json.loads(json.dumps(check_to_json("t", rep)))
    assert data["cells"][0]["handoffs"][4]["kind"] == "velocity"
    assert any(m.get("detail") for m in data["cells"][0]["margins"])
    assert json.loads(json.dumps(check_to_json("t", check_from_json(data)))) == data


# ----------------------------------------------------------------- simulation starts


def test_starts_use_the_cells_set():
    wall = (np.array([1.0, 1.0]) / np.sqrt(2), 19 / np.sqrt(2))
    cell = square_cell(wall=wall)
    es = cell.entry_set
    v = into_entry_set(cell.spec, [5.0, 0.5], [0.0, -1.0], P1, es)
    assert v == pytest.approx([0.0, -0.15])  # v2 >= -p1 x2
    assert into_entry_set(cell.spec, [9.8, 9.8], [0.0, 0.0], P1, es) is None  # beyond the wall
    g, r = entry_margin(cell.spec, [9.8, 9.8], [0.0, 0.0], P1, es)
    assert g < 0 and es.kind[r] == "wall"
    loops = [cell_loop(design(cell), cell)]
    assert loops[0].entry_set is es
    plan = types.SimpleNamespace(cells=[types.SimpleNamespace(next_cell=None)])
    st_ = SimSettings(None, 0.5, 1e-2, 10.0, None, 0, 10, P1, 1.0)  # not to the exit
    run = simulate_start(None, plan, loops, st_, [9.8, 9.8], [0.0, 0.0], start_cell=0)
    assert not run.trajectory.certified_start
    assert f"outside the certified set of cell 0 (wall row {r} carried from cell 1 = " \
        in run.trajectory.message, run.trajectory.message
    run = simulate_start(None, plan, loops, st_, [5.0, 5.0], [0.5, 0.0], start_cell=0)
    assert run.trajectory.certified_start


# -------------------------------------------------------------------- sample designs


def load(name):
    return controllers_from_json(json.loads((DATA / f"{name}-order2-controllers.json").read_text()))


@pytest.mark.parametrize("name", SAMPLES)
def test_the_sample_designs_are_certified(name):
    ctrl = load(name)
    assert all(c.entry_set is not None for c in ctrl.cells)
    rep = check_controllers(ctrl)
    assert [c.failures for c in rep.certificates] == [[] for _ in ctrl.cells]
    assert all(any(m.family == "invariance" for m in c.margins) for c in rep.certificates)
    exits = [c.spec.id for c in ctrl.cells if c.spec.mode == "exit"]
    assert sorted(rep.handoffs) == exits
    assert all(h.row is not None and h.holds for hs in rep.handoffs.values() for h in hs)


@pytest.mark.parametrize("name", SAMPLES)
def test_the_sample_sets_enumerate_like_the_brute_force(name):
    for c in load(name).cells:
        es = c.entry_set
        o = c.spec.vertices.mean(axis=0)
        h = es.h - es.G[:, :2] @ o
        got = vertices(es.G, h)
        assert got.ok and same_points(got.points, brute_vertices(es.G, h), 1e-7 * got.scale)


def test_a_scaled_K2_is_refused_with_its_rows():
    ctrl = load("fig2")
    cell = ctrl.cells[6]
    cell.gains["K2"] = 1.5 * cell.gains["K2"]
    cert = check_controllers(ctrl).certificates[6]
    assert not cert.certified
    assert any(f.startswith("invariance[") and "psi row" in f and "with velocity" in f
               for f in cert.failures), cert.failures


def test_dropping_the_carried_walls_breaks_the_handoff_they_were_carried_for():
    """fig2's cell 6 carries two walls from cell 3 (its next cell): without them a state
    leaving cell 6 near the corner enters cell 3 outside its set."""
    ctrl = load("fig2")
    cell = ctrl.cells[6]
    es = cell.entry_set
    keep = [s is None or s[0] == 6 for s in es.source]
    assert not all(keep)
    idx = np.flatnonzero(keep)
    cell.entry_set = EntrySet(es.G[idx], es.h[idx], es.rate[idx],
                              tuple(es.kind[i] for i in idx), tuple(es.source[i] for i in idx))
    cert = check_controllers(ctrl).certificates[6]
    assert cert.failures == [cert.handoff_failure]
    assert cert.handoff_failure.startswith("handoff to cell 3 fails: leaving through its exit "
                                           "face at (80, ")
    assert "of cell 3 violated by" in cert.handoff_failure


# ---------------------------------------------------------------- exact simulations


def _area(P):
    x, y = P[:, 0], P[:, 1]
    return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))


def _in_set(es, z, tol):
    return es.margin(z[:2], z[2:])[0] >= -tol


def _random_state(c, vb, rng):
    """A state drawn uniformly in the cell x velocity box, kept when in the cell's set."""
    P = c.spec.vertices
    lo, hi = P.min(axis=0), P.max(axis=0)
    for _ in range(10_000):
        z = np.concatenate([rng.uniform(lo, hi), rng.uniform(-vb, vb, 2)])
        if np.all(c.spec.A @ z[:2] <= c.spec.b) and _in_set(c.entry_set, z, 0.0):
            return z
    raise AssertionError(f"cell {c.spec.id}: no state of its set drawn")


@pytest.mark.parametrize("name", SAMPLES)
def test_exact_simulations_from_the_sets_stay_in_them_and_arrive(name):
    """Certified implies safe: from random states of random cells' sets, the exact switched
    closed loop never crosses a barrier, is inside the current cell's set at every sample
    and at every switch (the handoff), and arrives or patrols."""
    ctrl = load(name)
    assert check_controllers(ctrl).certificates and all(
        c.certified for c in check_controllers(ctrl).certificates)
    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    allv = np.vstack([c.spec.vertices for c in ctrl.cells])
    scale = float(np.hypot(*np.ptp(allv, axis=0)))
    vb = float(ctrl.velocity_set.b.max())
    goals = [c.spec.goal for c in ctrl.cells if c.spec.mode == "goal"]
    goal = goals[0] if goals else None
    lap = None
    if goal is None:  # patrol: a cell on the cycle
        seen, k = [], 0
        while k not in seen:
            seen.append(k)
            k = ctrl.cells[k].spec.next_cell
        lap = k
    rng = np.random.default_rng(7)
    area = np.array([_area(c.spec.vertices) for c in ctrl.cells])
    tol = 1e-7 * (1.0 + scale)
    for _ in range(20):
        c0 = int(rng.choice(len(ctrl.cells), p=area / area.sum()))
        z0 = _random_state(ctrl.cells[c0], vb, rng)
        tr = simulate(loops, c0, z0, goal=goal, arrival_tol=1e-3 * scale,
                      time_limit=50.0 * scale / vb, scale=scale, lap_cell=lap,
                      laps_wanted=1 if lap is not None else 0)
        assert tr.ok, tr.message
        assert all(s.end not in ("barrier", "velocity") for s in tr.segments), tr.message
        for s in tr.segments:  # the state entering every cell is in its set
            assert _in_set(ctrl.cells[s.cell].entry_set, s.z0, tol), (s.cell, s.z0)
        t, z, cells = sample(tr, loops, tr.segments[-1].t1 / 200)
        for zk, ck in zip(z, cells, strict=True):
            assert _in_set(ctrl.cells[ck].entry_set, zk, tol), (ck, zk)


@given(st.floats(0.08, 0.55), st.floats(-0.05, 0.42), st.floats(0.28, 0.52),
       st.integers(0, 2**31 - 1))
def test_certified_closed_form_cells_keep_their_sets(a, t, d2, seed):
    """Random members of the closed-form family, ``u = (a - d1 v1, -d2 v2)`` with
    ``d1 = a + t``, on both sides of the certificate's boundary (``p1 <= d2 <= k1``,
    ``a <= d1 < a + 0.4``, ``a > 10 c0``): when it holds, trajectories from random states of
    ``E`` stay in ``E`` until they leave through the exit face, which they reach."""
    cell = square_cell(a=a, d=d2)
    cell.gains["K2"] = np.diag([-(a + t), -d2])
    ctrl = design(cell)
    cert = certify_cell(ctrl, cell)
    assume(cert.certified)
    loop = cell_loop(ctrl, cell)
    rng = np.random.default_rng(seed)
    es = cell.entry_set
    for _ in range(3):
        z = _random_state(cell, 1.0, rng)
        M, c = loop.M, loop.c
        for _step in range(4000):  # small explicit steps of the exact flow (expm)
            z = _flow(M, c, z, 0.05)
            if z[0] >= 10.0:  # left through the exit face
                break
            assert _in_set(es, z, 1e-9), (z, es.margin(z[:2], z[2:]))
        else:
            raise AssertionError("the exit face was not reached")


def _flow(M, c, z, dt):
    from scipy.linalg import expm

    Ma = np.zeros((5, 5))
    Ma[:4, :4], Ma[:4, 4] = M, c
    return (expm(Ma * dt) @ np.append(z, 1.0))[:4]


def test_the_falsification_harness_on_a_sample_design():
    """fig7-order2 with the sample's sets: every start is in its cell's set, every segment
    is covered by the certificates, and nothing crashes."""
    from polyplan.api import load_map
    from polyplan.falsify import falsify
    from polyplan.pipeline import RunContext, compute

    m = load_map(Path(__file__).parents[1] / "maps" / "fig7-order2.yaml")
    vals = compute(m.config, "plan", RunContext())
    dec, plan = vals["decompose"], vals["plan"]
    ctrl = load("fig7")
    if len(dec.cells) != len(ctrl.cells) or not all(
            np.allclose(dec.cell_vertices(c.spec.id), c.spec.vertices) for c in ctrl.cells):
        pytest.skip("the map's decomposition is not the sample's any more")
    res = falsify(dec, plan, ctrl, 10, np.random.default_rng(3), m.config.environment.scale,
                  m.config.spec.dynamics.velocity_bound)
    assert res.map_certified and res.outside == 0
    assert res.crashes == 0 and res.guaranteed_segments == res.segments > 0
