"""Robust LP synthesis (FORMULATION 4): closed forms, dual vs vertex LP, invariances,
solvers, infeasibility diagnostics."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from synth_helpers import controllers_for, problem, random_cell, solve, spec

from polyplan.certify import certify_cell
from polyplan.synthesis import ConicCache
from polyplan.synthesis.solve import WORKING_SET_ROWS

SQUARE = np.array([(0, 0), (10, 0), (10, 10), (0, 10)], dtype=float)


def test_worked_example_of_formulation_4c():
    res = solve(problem(spec(SQUARE, "exit", 1)))
    assert res.status == "optimal"
    assert res.lp_objective == pytest.approx(-2.8, rel=1e-9)
    assert res.objective == pytest.approx(-2.8, rel=1e-7)
    np.testing.assert_allclose(res.block("k"), [-0.04, 0.05, 0.05, -0.04], atol=1e-7)
    assert res.block("beta")[0] == pytest.approx(-0.8, abs=1e-7)
    assert res.block("S_l")[0] == pytest.approx(-0.8, abs=1e-7)
    np.testing.assert_allclose(res.block("S_b"), [-0.1, -0.1, -1.0], atol=1e-7)
    # the field points towards (50, 5): equilibrium Y k / 1^T k
    k = res.block("k")
    np.testing.assert_allclose(SQUARE.T @ k / k.sum(), [50, 5], atol=1e-5)


def test_same_gains_with_every_solver_and_formulation():
    prob = problem(spec(SQUARE, "exit", 1))
    ref = solve(prob).block("k")
    for kw in [dict(formulation="vertex"), dict(solver="clp"), dict(tiebreak_solver="highs"),
               dict(solver="clp", formulation="vertex", tiebreak_solver="highs")]:
        np.testing.assert_allclose(solve(prob, **kw).block("k"), ref, atol=1e-7, err_msg=str(kw))


def test_repeated_solves_give_the_same_gains():
    # the solver objects are reused (and may warm-start), so equality is to round-off
    prob = problem(spec(SQUARE, "goal", 2))
    a, b = solve(prob), solve(prob)
    np.testing.assert_allclose(a.theta, b.theta, rtol=0, atol=1e-12)


def test_first_order_goal_cell_has_its_equilibrium_at_the_goal():
    tri = np.array([(0, 0), (12, 2), (5, 9), (-1, 6)], dtype=float)
    for g in range(4):
        cell = spec(tri, "goal", g)
        res = solve(problem(cell))
        assert res.status == "optimal"
        k = res.block("k")
        assert k.sum() > 0  # Hurwitz: xdot = -(1^T k) x + Y k
        np.testing.assert_allclose(tri.T @ k / k.sum(), tri[g], atol=1e-6)
        ctrl, cc = controllers_for(cell, res)
        assert certify_cell(ctrl, cc).certified


def test_a_vertex_a_billionth_from_another_keeps_its_lp():
    # hypothesis found it: HiGHS drops matrix entries below its small_matrix_value (1e-9 by
    # default), and this cell's order-2 LP has hundreds in [5e-19, 1e-9]; with them dropped
    # HiGHS called the dual LP infeasible and failed on the vertex LP ("Not Set")
    ring = np.array([[2.0, 0.0], [0.0, 1e-9], [0.0, -1.0]])
    for order in (1, 2):
        prob = problem(spec(ring, "goal", 0), order)
        dual, vert = solve(prob, formulation="dual"), solve(prob, formulation="vertex")
        assert dual.status == vert.status == "optimal", order
        assert dual.lp_objective == pytest.approx(vert.lp_objective, rel=1e-7, abs=1e-9)
        clp = solve(prob, formulation="vertex", solver="clp")
        assert dual.lp_objective == pytest.approx(clp.lp_objective, rel=1e-7, abs=1e-9)


#: Cells on which the dual and the vertex LP disagree (not yet understood; issue 22's notes):
#: a face 1e-12 off the vertical, whose normal has a component of 1e-13. HiGHS fails on the
#: first one's vertex LP; on the second its vertex LP gives -3.3802, the dual -3.3819, and CLP's
#: vertex LP -0.279.
NEAR_VERTICAL = [
    [[19.984375, 8.0], [1e-12, 6.0], [0.0, 0.0], [19.984375, -1.0]],
    [[19.75, 13.0], [1e-12, 8.0], [0.0, 0.0], [4.0, -1.25]],
]


@pytest.mark.xfail(strict=True, reason="dual and vertex LPs disagree on a face 1e-12 off an "
                   "axis (open): the test fails the day they agree, so that the property "
                   "test below takes such cells again")
@pytest.mark.parametrize("ring", NEAR_VERTICAL)
def test_dual_and_vertex_agree_on_a_face_a_trillionth_off_an_axis(ring):
    from polyplan.cellspec import cell_spec

    prob = problem(cell_spec(0, np.array(ring), "exit", 3, None, 1), 1)
    dual, vert = solve(prob, formulation="dual"), solve(prob, formulation="vertex")
    assert dual.lp_objective == pytest.approx(vert.lp_objective, rel=1e-7, abs=1e-9)
    clp = solve(prob, formulation="vertex", solver="clp")
    assert dual.lp_objective == pytest.approx(clp.lp_objective, rel=1e-7, abs=1e-9)


@given(random_cell(), st.sampled_from([1, 2]))
def test_dual_and_vertex_formulations_agree(cell, order):
    # (faces whose normal has a component of round-off size but not zero: the known
    # disagreement above)
    small = np.abs(cell.A)
    assume(not np.any((small > 0) & (small < 1e-9)))
    prob = problem(cell, order)
    dual = solve(prob, formulation="dual")
    vert = solve(prob, formulation="vertex")
    if dual.status != vert.status:
        # only on the feasibility boundary, where solver tolerances decide: the infeasible
        # one's total excess (its phase-one objective) is then round-off
        bad = dual if dual.status == "infeasible" else vert
        assert bad.lp_objective <= 1e-7, (dual.status, dual.lp_objective, vert.lp_objective)
        return
    if dual.lp_objective != pytest.approx(vert.lp_objective, rel=1e-7, abs=1e-9):
        # HiGHS's absolute feasibility tolerance can mislead it on an ill-conditioned
        # vertex LP (seen once in 600 random cells); an independent solver decides
        vert = solve(prob, formulation="vertex", solver="clp")
    assert dual.lp_objective == pytest.approx(vert.lp_objective, rel=1e-7, abs=1e-9)
    if dual.status == "optimal":
        # a synthesized, optimal cell satisfies its certificate up to its strictness rule
        ctrl, cc = controllers_for(cell, dual, order)
        cert = certify_cell(ctrl, cc)
        assert all(m.holds for m in cert.margins), cert.failures


@given(random_cell())
def test_tampered_gains_are_caught_and_the_broken_constraint_named(cell):
    prob = problem(cell, 1)
    res = solve(prob)
    assume(res.status == "optimal")
    ctrl, cc = controllers_for(cell, res)
    cert = certify_cell(ctrl, cc)
    assume(all(m.holds for m in cert.margins))
    # push one landmark gain until some constraint breaks
    k = cc.gains["k"].copy()
    for step in 10.0 ** np.arange(-3, 3):
        cc.gains["k"] = k.copy()
        cc.gains["k"][0] += step
        bad = certify_cell(ctrl, cc)
        broken = [m for m in bad.margins if not m.holds]
        if broken:
            assert not bad.certified
            assert any(m.name in f for m in broken for f in bad.failures)
            return
    pytest.fail("no perturbation broke the certificate")


def _map_objectives(shift=(0.0, 0.0), scale=1.0, order=1, gains=None):
    cell = spec(SQUARE * scale + shift, "exit", 1)
    res = solve(problem(cell, order, **(gains or {})))
    return res


@pytest.mark.parametrize("order", [1, 2])
def test_translation_changes_nothing(order):
    a = _map_objectives(order=order)
    b = _map_objectives(shift=(1e4, -3e3), order=order)
    assert b.objective == pytest.approx(a.objective, rel=1e-7)
    np.testing.assert_allclose(b.theta, a.theta, atol=1e-7)


def test_scaling_by_1000_is_the_same_as_scaling_the_position_gains():
    # first order: LP at scale s with (c_h, c_V) == LP at scale 1 with (s c_h, s c_V),
    # with k' = k / s (the same velocities at corresponding points)
    s = 1000.0
    big = _map_objectives(scale=s, gains={"K_h": [1.0 / s], "K_V": [0.02 / s]})
    ref = _map_objectives()
    assert big.objective == pytest.approx(ref.objective, rel=1e-7)
    np.testing.assert_allclose(big.block("k") * s, ref.block("k"), atol=1e-7)
    # and with the same gains the barrier and CLF terms grow with the size: the
    # objective changes (here it is as good as the input bound allows)
    same = _map_objectives(scale=s)
    assert same.objective != pytest.approx(ref.objective, rel=1e-3)


def test_second_order_scaling():
    # second order: positions scale, velocities do not: k0 and c0 scale, the rest stays
    s = 1000.0
    big = _map_objectives(scale=s, order=2, gains={"K_h": [0.06 / s, 0.5], "K_V": [0.01 / s, 0.5]})
    ref = _map_objectives(order=2)
    assert big.objective == pytest.approx(ref.objective, rel=1e-7)


SECOND = {"K_vel": (1.0,), "K_h": [0.06, 0.5], "u_max": None}  # real poles -0.2, -0.3


@pytest.mark.parametrize("side", [10.0, 30.0])
def test_second_order_gains_from_the_issue_note(side):
    sq = SQUARE * side / 10
    for mode, face in [("exit", 1), ("goal", 2)]:
        cell = spec(sq, mode, face)
        res = solve(problem(cell, 2, K_V=[0.01, 0.5], **SECOND))
        ctrl, cc = controllers_for(cell, res, 2, K_V=[0.01, 0.5], u_max=None)
        assert res.status == "optimal" and certify_cell(ctrl, cc).certified, (mode, side)
    # K_V = [0.05, 0.5]: the exit cell loses its strict CLF margin (or becomes infeasible)
    cell = spec(sq, "exit", 1)
    res = solve(problem(cell, 2, K_V=[0.05, 0.5], **SECOND))
    ctrl, cc = controllers_for(cell, res, 2, K_V=[0.05, 0.5], u_max=None)
    cert = certify_cell(ctrl, cc)
    assert not cert.certified
    # K_V = [0.01, 1.0]: the goal cell is infeasible, and the CLF is what fails
    cell = spec(sq, "goal", 2)
    res = solve(problem(cell, 2, K_V=[0.01, 1.0], **SECOND))
    assert res.status == "infeasible"
    assert res.violations and res.violations[0].family == "clf"


def test_infeasible_first_order_cell_is_diagnosed_with_a_hint():
    cell = spec(SQUARE, "exit", 1)
    res = solve(problem(cell, 1, K_V=[0.5]))
    assert res.status == "infeasible"
    worst = res.violations[0]
    assert worst.family == "clf"
    assert worst.vertex[0] == pytest.approx(0.0)  # the far side from the exit face x = 10
    assert "needs speed 5 towards the exit" in worst.hint
    assert "input bound allows 1" in worst.hint and "lower K_V" in worst.hint
    assert worst.line(0).startswith("cell 0: CLF decrease fails by")


def test_highs_tiebreak_on_a_near_degenerate_cell_returns(tmp_path):
    """HiGHS's QP solver cycled for ever on this margin tie-break (a square with a corner
    1.6e-3 off straight; found by review): its iterations are capped, so the design
    returns, optimal, with gains that satisfy the cell's rows. Run in a subprocess with a
    time limit, so that a regression fails instead of hanging the suite."""
    import subprocess
    import sys

    script = tmp_path / "hang.py"
    script.write_text('''
import numpy as np
from polyplan.cellspec import cell_spec
from polyplan.models.single_integrator import with_errors
from polyplan.synthesis import BoxSet, first_order
from polyplan.synthesis.margins import rho_max
from polyplan.synthesis.robust import worst_values
from polyplan.synthesis.solve import ConicCache, solve_cell
ring = np.array([[100.0, 100.0], [109.68030873108847, 99.9983835927867],
                 [119.36061746217695, 100.0], [119.36061746217695, 119.36061746217695],
                 [100.0, 119.36061746217695]])
cell = cell_spec(0, ring, "exit", 3, None, 1)
off = cell.vertices.mean(0)
nom = first_order(cell.translated(off), off, [1.0], [0.02], BoxSet.box(1.0),
                  {"beta": 1.0, "S_l": 1.0, "S_b": 1.0})
r = rho_max(nom, 0.0, ConicCache())
prob = with_errors(nom, 0.5 * r, 0.01, 0.75 * r)
res = solve_cell(prob, ConicCache(), tiebreak_solver="highs")
(vals, _), = worst_values(prob.sets, res.theta)
slacks = np.concatenate([res.block(b) for b in prob.slack_blocks])
print(res.status, max(float(np.max(vals)), float(np.max(slacks))))
''')
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    status, worst = out.stdout.split()
    assert status == "optimal" and float(worst) <= 1e-9


def _full_and_working_set(prob):
    """The tie-break QP of an optimal cell solved whole and on a working set."""
    from polyplan.synthesis.robust import LinearProgram, dual_program, vertex_program
    from polyplan.synthesis.solve import _tiebreak_qp, _tight

    cache = ConicCache()
    out = cache.solve("highs", dual_program(prob.sets, prob.lb, prob.ub, prob.cost))
    assume(out.ok)
    start = out.x[:prob.layout.size]
    level = max(float(prob.cost @ out.x[:prob.layout.size]),
                float(prob.cost @ _tight(prob, start)[0])) + 1e-10
    tlp = vertex_program(prob.sets, prob.lb, prob.ub, prob.cost)
    hess = np.zeros(len(tlp.cost))
    hess[:tlp.n_theta][prob.gain_mask] = 2.0
    qp = LinearProgram(tlp.A, tlp.lba, tlp.uba, tlp.lbx, tlp.ubx, np.zeros(len(tlp.cost)),
                       tlp.n_theta, tlp.pattern)
    full = cache.solve("highs", qp, hess_diag=hess, extra_row=(tlp.cost, level))
    ws = _tiebreak_qp(cache, "highs", qp, hess, (tlp.cost, level), start)
    return qp, hess, (tlp.cost, level), full, ws, cache, start


@settings(max_examples=25, deadline=None)
@given(random_cell())
def test_the_working_set_tie_break_is_the_whole_qp(cell):
    # second order's vertex form has some 200-700 rows: the working set solves a few dozen;
    # HiGHS (no hot start) on both, so that the comparison is of the method alone
    prob = problem(cell, 2)
    qp, hess, (c, level), full, ws, cache, start = _full_and_working_set(prob)
    assert len(qp.A) > WORKING_SET_ROWS
    assume(full.ok)
    assert ws.ok
    scale = 1.0 + np.abs(qp.uba)
    assert np.max((qp.A @ ws.x - qp.uba) / scale) <= 1e-9  # every row, not only its own
    assert c @ ws.x <= level + 1e-9 * (1 + abs(level))
    g = prob.gain_mask
    assert ws.x[g] @ ws.x[g] == pytest.approx(full.x[g] @ full.x[g], rel=1e-7, abs=1e-10)
    np.testing.assert_allclose(ws.x[g], full.x[g], atol=1e-5)
    # and it is a working set: no solver of the whole QP's size was built for it
    sizes = {key[1] for key in cache._solvers if key[0] == "highs"}
    assert sum(n >= len(qp.A) for n in sizes) == 1  # the whole QP's own (for the reference)
    # the production path: qpOASES on the working set, against HiGHS on the whole QP
    from polyplan.synthesis.solve import _tiebreak_qp

    with cache.quiet():
        qpo = _tiebreak_qp(cache, "qpoases", qp, hess, (c, level), start)
    if qpo.ok:
        assert np.max((qp.A @ qpo.x - qp.uba) / scale) <= 1e-9
        assert qpo.x[g] @ qpo.x[g] == pytest.approx(full.x[g] @ full.x[g], rel=1e-6, abs=1e-10)



def test_a_tie_break_qpoases_cannot_initialise_is_solved_without_its_round_off():
    # benchmarks/synthesize.py's pillar hall (k = 7), handoff design, cell 15: its vertex form
    # has 828 entries in [1e-17, 1e-12] (round-off of exact zeros); qpOASES's initialisation
    # failed on them at both levels and HiGHS's QP solver gave 'Not Set', so the cell kept
    # the LP's gains (|g|^2 0.51071); without them qpOASES solves it (|g|^2 0.50174)
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from synthesize import pillar_hall
    from synthesize import spec as hall_spec

    from polyplan.geometry import decompose
    from polyplan.planning import plan_stabilize
    from polyplan.synthesis.design import design, design_walls
    from polyplan.synthesis.robust import LinearProgram
    from polyplan.synthesis.solve import _without_roundoff

    env, goal = pillar_hall(7)
    dec = decompose(env, "auto", goal)
    plan = plan_stabilize(dec)
    sp = hall_spec(2, "handoff")
    ctrl = design("hall", dec, plan, sp, cells=range(15, 16), walls=design_walls(dec, plan, sp))
    (cc,) = ctrl.cells
    g = np.concatenate([cc.gains["K1"].ravel(), cc.gains["K2"].ravel()])
    assert cc.status == "optimal" and certify_cell(ctrl, cc).certified
    assert g @ g == pytest.approx(0.5017369216, rel=1e-7)  # tie-broken, not the LP's 0.51071
    # only round-off goes: entries of 1e-14 of their row's largest and below
    A = np.array([[1.0, 1e-15, 0.5], [5e-15, 1.0, -1e-13]])
    qp = LinearProgram(A, np.full(2, -np.inf), np.ones(2), np.zeros(3), np.ones(3), np.zeros(3),
                       3)
    (clean,) = _without_roundoff(qp)
    assert clean.A.tolist() == [[1.0, 0.0, 0.5], [0.0, 1.0, -1e-13]]
    assert clean.pattern.tolist() == (A != 0).tolist()  # the same solver as the QP's own
    assert _without_roundoff(clean) == []
    # up to a larger cut-off, one QP per cut-off that zeroes more (1e-14, then 1e-12)
    first, second = _without_roundoff(qp, 1e-11)
    assert first.A.tolist() == clean.A.tolist()
    assert second.A.tolist() == [[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]]


def test_a_vertex_a_tenth_of_a_billionth_from_another_keeps_its_lp():
    # HiGHS (primal feasibility 1e-10) calls this feasible dual LP infeasible; its relaxation
    # needs no excess, so the LP is solved again with HiGHS's own tolerances (the review
    # found it: at 1e-9 the old small_matrix_value failed, here the new one did)
    ring = np.array([[2.0, 0.0], [0.0, 1e-10], [0.0, -1.0]])
    prob = problem(spec(ring, "goal", 0), 2)
    dual, vert = solve(prob, formulation="dual"), solve(prob, formulation="vertex")
    assert vert.status == "optimal" and vert.lp_objective == pytest.approx(-1.99, rel=1e-7)
    assert dual.status == "optimal", (dual.status, dual.lp_objective, dual.violations)
    assert dual.lp_objective == pytest.approx(-1.99, rel=1e-6)


def test_a_solver_call_reads_the_arrays_as_they_are_when_it_runs():
    """ConicCache.solve sets an input of its CasADi buffer again only for a new array (the
    buffer points at the array's memory): an array changed in place between two calls, or
    a new array with other numbers, is what the second call solves."""
    from polyplan.synthesis.robust import LinearProgram

    cache = ConicCache()
    A = np.array([[1.0, 1.0]])
    uba = np.array([1.0])
    lp = LinearProgram(A, np.array([-np.inf]), uba, np.zeros(2), np.full(2, np.inf),
                       np.array([-1.0, -2.0]), 2)
    first = cache.solve("highs", lp)
    assert first.ok and np.isclose(first.cost, -2.0)
    uba[0] = 3.0  # the same array object, new numbers
    again = cache.solve("highs", lp)
    assert again.ok and np.isclose(again.cost, -6.0)
    other = LinearProgram(A, lp.lba, np.array([0.5]), lp.lbx, lp.ubx, np.array([-3.0, -1.0]), 2)
    third = cache.solve("highs", other)
    assert third.ok and np.isclose(third.cost, -1.5) and np.allclose(third.x, [0.5, 0.0])
