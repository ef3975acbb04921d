"""The margin design (FORMULATION 4d): the largest radii rho*/delta*, robust rows, the check
under the design's errors, goal cells, deformation, configuration."""

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from strategies import environment_and_goal, environments
from synth_helpers import CACHE, W1, bisect_radius, controllers_for, random_cell, solve, spec

from polyplan.certify import certify_cell, certify_first_order
from polyplan.config import JitterDeformation, load_map
from polyplan.deformation import run_deformations
from polyplan.pipeline import compute
from polyplan.synthesis import BoxSet, first_order
from polyplan.synthesis.margins import delta_max, rho_max
from polyplan.synthesis.robust import dual_program
from polyplan.synthesis.solve import ConicCache, solve_cell

SQUARE = np.array([(0, 0), (10, 0), (10, 10), (0, 10)], dtype=float)
BOX = BoxSet.box(1.0)


def _problem(cell, rho=0.0, delta=0.0, K_V=0.02, progress_rho=None, error_form="norm"):
    off = cell.vertices.mean(axis=0)
    return first_order(cell.translated(off), off, [1.0], [K_V], BOX, W1, rho, delta,
                       progress_rho, error_form=error_form)


def _feasible(cell, rho, delta):
    """Feasibility of the dualized design LP (slacks <= 0) at the given radii: an
    independent computation from the Charnes-Cooper LP on the vertex form (the errors as
    the generic dualizer's box factors, not the closed form that the design uses)."""
    p = _problem(cell, rho, delta, error_form="factors")
    return CACHE.solve("highs", dual_program(p.sets, p.lb, p.ub, p.cost)).ok


@given(random_cell(), st.sampled_from([0.0, 0.01, 0.05]))
@settings(max_examples=25, deadline=None)
def test_rho_max_agrees_with_bisection_on_lp_feasibility(cell, delta):
    assume(cell.mode == "exit")
    nominal = _problem(cell)
    r = rho_max(nominal, delta, CACHE)
    assume(r > 1e-6)
    b = bisect_radius(lambda rho: _feasible(cell, rho, delta), r * 1.5 + 1e-3)
    assert r == pytest.approx(b, rel=1e-6)


@given(random_cell())
@settings(max_examples=20, deadline=None)
def test_delta_max_agrees_with_bisection_on_lp_feasibility(cell):
    assume(cell.mode == "exit")
    nominal = _problem(cell)
    rho = 0.5 * rho_max(nominal, 0.0, CACHE)
    d = delta_max(nominal, rho, CACHE)
    assume(d > 1e-6)
    b = bisect_radius(lambda delta: _feasible(cell, rho, delta), d * 1.5 + 1e-3)
    assert d == pytest.approx(b, rel=1e-6)


def test_closed_form_radii_of_the_square():
    # the 10 x 10 square of FORMULATION 4c: rho* = 2.5 (at delta 0), delta* = 0.25 (at rho 0)
    cell = spec(SQUARE, "exit", 1)
    nominal = _problem(cell)
    assert rho_max(nominal, 0.0, CACHE) == pytest.approx(2.5, rel=1e-9)
    assert delta_max(nominal, 0.0, CACHE) == pytest.approx(0.25, rel=1e-9)


def _perturbed(cell, deltas):
    """The cell with its landmark measurements off by ``deltas``: the controller
    ``sum_j k_j (y_j + delta_j - x)`` is the nominal one on moved landmarks."""
    return dataclasses.replace(cell, landmarks=cell.landmarks + deltas)


def _designed(cell, fraction=0.5):
    """As the margin design does it: every row at rho_d, progress half-way to rho*."""
    nominal = _problem(cell)
    r_star = rho_max(nominal, 0.0, CACHE)
    rho_d = fraction * r_star
    res = solve(_problem(cell, rho_d, progress_rho=0.5 * (rho_d + r_star)))
    return res, r_star, rho_d


@given(random_cell())
@settings(max_examples=15, deadline=None)
def test_no_landmark_error_within_the_design_radius_breaks_the_certificate(cell):
    assume(cell.mode == "exit")
    res, r_star, rho_d = _designed(cell)
    assume(res.status == "optimal" and r_star > 1e-6)
    k = res.block("k")
    m = len(k)
    rng = np.random.default_rng(0)
    for d in rng.uniform(-rho_d, rho_d, size=(1000, m, 2)):
        cert = certify_first_order(_perturbed(cell, d), k, [1.0], [0.02], BOX.A, BOX.b)
        assert cert.certified, cert.failures
    # the worst error of every row, delta_j = rho sign(k_j) sign(w) (w the row's direction):
    # every row holds and progress stays strict (the progress row has extra room)
    for w in [cell.n, *cell.A, *BOX.A]:
        d = rho_d * np.sign(k)[:, None] * np.sign(w)[None, :]
        cert = certify_first_order(_perturbed(cell, d), k, [1.0], [0.02], BOX.A, BOX.b)
        assert cert.certified, cert.failures
    # the check under the design's errors agrees
    ctrl, cc = controllers_for(cell, res)
    cc.rho_design = rho_d
    cert = certify_cell(ctrl, cc)
    assert cert.certified and cert.measurement_margin >= rho_d * (1 - 1e-6)


@given(random_cell())
@settings(max_examples=15, deadline=None)
def test_just_above_rho_max_the_worst_error_breaks_the_certificate(cell):
    assume(cell.mode == "exit")
    res, r_star, _ = _designed(cell)
    assume(res.status == "optimal" and r_star > 1e-6)
    k = res.block("k")
    ctrl, cc = controllers_for(cell, res)
    cert = certify_cell(ctrl, cc)
    # no gains tolerate more than rho*: the binding row's worst error at 1.001 rho* breaks it
    worst = min(cert.margins, key=lambda mg: mg.measurement_margin)
    assert worst.measurement_margin <= r_star * (1 + 1e-6)
    rho = 1.001 * r_star
    w = {"progress": cell.n, "clf": cell.n}.get(worst.family)
    if w is None:
        w = cell.A[worst.index] if worst.family == "barrier" else BOX.A[worst.index]
    d = rho * np.sign(k)[:, None] * np.sign(w)[None, :]
    broken = certify_first_order(_perturbed(cell, d), k, [1.0], [0.02], BOX.A, BOX.b)
    assert not broken.certified


def test_check_refuses_a_controller_that_does_not_cover_its_design_radius():
    cell = spec(SQUARE, "exit", 1)
    res, r_star, rho_d = _designed(cell)
    ctrl, cc = controllers_for(cell, res)
    cc.rho_design = 1.5 * r_star  # claims more room than any gains can have
    cert = certify_cell(ctrl, cc)
    assert not cert.certified
    assert any("under the design's errors" in f for f in cert.failures)


def test_goal_cell_offset_per_error_is_the_closed_form():
    tri = np.array([(0, 0), (12, 2), (5, 9), (-1, 6)], dtype=float)
    cfg = load_map("maps/fig2.yaml")
    ctrl = compute(cfg, "synthesize")["synthesize"]
    goal = [c for c in ctrl.cells if c.spec.mode == "goal"]
    assert goal
    for c in goal:  # the goal region (FORMULATION 4e): room like an exit cell
        k = c.gains["k"]
        assert c.spec.goal_point is not None
        assert c.rho_max > 0 and c.rho_design == pytest.approx(0.5 * c.rho_max)
        assert c.goal_offset_per_error == pytest.approx(np.abs(k).sum() / k.sum())
        # the worst equilibrium shift under errors of radius r is exactly r times it
        r = 0.1
        d = r * np.sign(k)[:, None] * np.array([1.0, 0.0])[None, :]
        shift = (d.T @ k) / k.sum()
        assert abs(shift[0]) == pytest.approx(r * c.goal_offset_per_error)
    del tri


@pytest.mark.parametrize("path", ["maps/fig2.yaml", "maps/fig7.yaml", "maps/office.yaml"])
def test_every_exit_cell_has_strict_progress_and_room(path):
    cfg = load_map(path)
    values = compute(cfg, "check")
    ctrl, rep = values["synthesize"], values["check"]
    for c, cert in zip(ctrl.cells, rep.certificates, strict=True):
        assert cert.certified, (c.spec.id, cert.failures)
        if c.spec.mode == "exit":
            assert c.design == "margin" and c.rho_design > 0
            assert c.rho_design == pytest.approx(0.5 * c.rho_max)
            assert cert.worst("progress") > 0  # strictly positive progress
            assert cert.measurement_margin >= c.rho_design * (1 - 1e-6)


def _fig2(design=None):
    cfg = load_map("maps/fig2.yaml")
    if design is not None:
        cfg = cfg.with_synthesis(design=design)
    v = compute(cfg, "synthesize")
    return cfg, v["decompose"], v["plan"], v["synthesize"]


def _jitter_fraction(cfg, dec, plan, ctrl, radius, samples=25):
    spec_ = JitterDeformation(name="j", jitter=radius, seed=3, samples=samples)
    cfg2 = cfg.__class__(cfg.path, cfg.name, cfg.spec.model_copy(update={"deformations": [spec_]}),
                         cfg.environment)
    (res,) = run_deformations(cfg2, dec, plan, ctrl).results
    return np.mean([v.all_certified for v in res.variants]), res


def test_jitter_within_half_the_design_radius_certifies_the_margin_design():
    cfg, dec, plan, ctrl = _fig2()
    radius = 0.5 * min(c.rho_design for c in ctrl.cells if c.spec.mode == "exit")
    frac, res = _jitter_fraction(cfg, dec, plan, ctrl, radius)
    assert frac >= 0.95, [v.failures[:1] for v in res.variants if not v.all_certified][:3]
    # the paper's design (zero room) certifies none of the same samples
    cfgp, decp, planp, ctrlp = _fig2("paper")
    frac_paper, _ = _jitter_fraction(cfgp, decp, planp, ctrlp, radius)
    assert frac_paper < frac and frac_paper <= 0.05


def test_configuration_of_the_margin_design(tmp_path):
    from click.testing import CliRunner

    from polyplan.cli import main

    base = open("maps/fig2.yaml").read()
    cases = [
        ("synthesis: {margin_fraction: 0}", "synthesis.margin_fraction: must be in (0, 1]"),
        ("synthesis: {margin_fraction: 1.5}", "synthesis.margin_fraction: must be in (0, 1]"),
        ("synthesis: {landmark_error: -1}", "synthesis.landmark_error: must be 'auto' or >= 0"),
        ("synthesis: {velocity_error: fast}", "synthesis.velocity_error: expected 'auto' or a number"),
        ("synthesis: {design: nope}", "synthesis.design: must be 'margin', 'paper' or 'handoff'"),
        ("synthesis: {design: handoff}", "synthesis.design: the handoff design"),
        ("synthesis: {design: paper, landmark_error: 0.1}",
         "synthesis.landmark_error: is only used with design 'margin'"),
    ]
    for i, (extra, message) in enumerate(cases):
        p = tmp_path / f"m{i}.yaml"
        p.write_text(base + extra + "\n")
        r = CliRunner().invoke(main, ["validate", str(p)])
        assert r.exit_code == 2, (extra, r.output)
        assert message in r.output, (extra, r.output)
        assert "Traceback" not in r.output


def test_an_absolute_radius_above_rho_max_fails_naming_the_cell(tmp_path):
    from click.testing import CliRunner

    from polyplan.cli import main

    p = tmp_path / "fig2.yaml"
    p.write_text(open("maps/fig2.yaml").read() + "synthesis: {landmark_error: 3.2}\n")
    r = CliRunner().invoke(main, ["synthesize", str(p), "--out", str(tmp_path / "a")])
    assert r.exit_code == 1, r.output
    assert "synthesis.landmark_error 3.2 exceeds the largest landmark-error radius" in r.output
    data = json.loads((tmp_path / "a" / "fig2" / "synthesize" / "controllers.json").read_text())
    bad = [c for c in data["cells"] if c["status"] == "infeasible"]
    assert bad and all(c["rho_max"] < 3.2 for c in bad)
    ok = [c for c in data["cells"] if c["status"] == "optimal" and c["mode"] == "exit"]
    assert all(c["rho_max"] >= 3.2 and c["rho_design"] == 3.2 for c in ok)


def test_at_the_largest_radius_the_check_refuses_a_stalling_exit():
    # review finding: at rho_d = rho* the worst constant error puts the equilibrium on the
    # exit face of the square (the robot never leaves); the check must not certify it
    cell = spec(SQUARE, "exit", 1)
    res, r_star, _ = _designed(cell, fraction=1.0)
    ctrl, cc = controllers_for(cell, res)
    cc.rho_design = r_star
    cert = certify_cell(ctrl, cc)
    assert not cert.certified
    assert any("no strict margin under the design's errors" in f for f in cert.failures)


def test_the_check_applies_the_pole_rules_to_stored_gains():
    from polyplan.certify import check_controllers

    cfg = load_map("maps/fig2-order2.yaml")
    ctrl = compute(cfg, "synthesize")["synthesize"]
    ctrl.gains["K_h"] = [0.1, 0.5]  # complex poles: a tampered artifact
    rep = check_controllers(ctrl)
    assert all(any("complex poles" in f for f in c.failures) for c in rep.certificates)


def test_the_check_reports_python_controls_transversal_poles(monkeypatch):
    # FORMULATION 6 by python-control in the check (validation uses numpy alone); the two
    # must agree, or no cell is certified
    from polyplan import certify
    from polyplan.poles import transversal_poles

    cfg = load_map("maps/fig2-order2.yaml")
    ctrl = compute(cfg, "synthesize")["synthesize"]
    rep = certify.check_controllers(ctrl)
    for name, K in ctrl.gains.items():
        np.testing.assert_array_equal(rep.gain_poles[name], transversal_poles(K))
    assert all(c.certified for c in rep.certificates)
    real = certify.closed_loop_poles
    monkeypatch.setattr(certify, "closed_loop_poles", lambda A: real(A) + 1e-6)  # a fault
    rep = certify.check_controllers(ctrl)
    assert all(any("python-control's transversal poles" in f for f in c.failures)
               for c in rep.certificates)


def test_a_margin_design_cell_without_room_is_not_certified():
    from polyplan.certify import check_controllers

    cfg = load_map("maps/fig2.yaml")
    ctrl = compute(cfg, "synthesize")["synthesize"]
    victim = next(c for c in ctrl.cells if c.spec.mode == "exit")
    victim.rho_design = 0.0
    rep = check_controllers(ctrl)
    cert = rep.certificates[victim.spec.id]
    assert not cert.certified and "no room for errors" in cert.failures[-1]


@pytest.mark.parametrize("rho", [float("nan"), -1.0])
def test_a_margin_design_cell_with_a_meaningless_radius_is_not_certified(rho):
    """A hand-edited radius that is NaN or negative makes the certificate skip its rows
    under the design's errors (``r < -tol`` is False for NaN; a negative radius is not
    ``> 0``): such a cell had no room for errors checked, and was certified."""
    import dataclasses

    from polyplan.certify import check_controllers

    cfg = load_map("maps/fig2.yaml")
    ctrl = compute(cfg, "synthesize")["synthesize"]
    i = next(i for i, c in enumerate(ctrl.cells) if c.spec.mode == "exit")
    cells = list(ctrl.cells)
    cells[i] = dataclasses.replace(cells[i], rho_design=rho, delta_design=0.0)
    cert = check_controllers(dataclasses.replace(ctrl, cells=cells)).certificates[i]
    assert not cert.certified
    assert any("rho_design" in f and "not finite numbers >= 0" in f for f in cert.failures)


def test_margin_at_the_design_velocity_error():
    # landmark and velocity errors both 'auto': the landmark margin is reported at the
    # design's velocity error, and it covers the landmark design radius
    cfg = load_map("maps/fig2.yaml").with_synthesis(landmark_error="auto", velocity_error="auto")
    values = compute(cfg, "check")
    for c, cert in zip(values["synthesize"].cells, values["check"].certificates, strict=True):
        assert cert.certified, cert.failures
        if c.spec.mode == "exit":
            assert c.delta_design > 0 and c.rho_design > 0
            assert cert.measurement_margin >= c.rho_design * (1 - 1e-6)
            assert c.delta_design == pytest.approx(0.5 * c.delta_max, rel=1e-9)


@given(environments(max_holes=2, touching=False), st.floats(0, 1))
@settings(max_examples=15, deadline=None)
def test_margin_design_on_random_polygons_never_leaves_an_exit_cell_without_progress(data,
                                                                                    goal_s):
    """Every exit cell the margin design solves with room is certified at its design radius,
    with strictly positive progress; one without room is refused by the check."""
    from polyplan.certify import check_controllers
    from polyplan.geometry import decompose
    from polyplan.planning import plan_stabilize
    from polyplan.synthesis.design import design

    env, goal = environment_and_goal(data, goal_s)
    dec = decompose(env, "auto", goal=goal)
    plan = plan_stabilize(dec)
    sp = load_map("maps/fig2.yaml").spec
    s = env.scale / 100.0  # positions and speeds scale with the map, rates do not
    sp = sp.model_copy(update={"dynamics": sp.dynamics.model_copy(
        update={"input_bound": sp.dynamics.input_bound * s})})
    ctrl = design("random", dec, plan, sp)
    rep = check_controllers(ctrl)
    for c, cert in zip(ctrl.cells, rep.certificates, strict=True):
        if c.spec.mode != "exit" or c.status != "optimal":
            continue
        assert c.design == "margin"
        if c.rho_design > 0:
            assert cert.certified, cert.failures  # at the design radius, to CERT_TOL
            assert cert.worst("progress") > 0
            # tiny cells: the LP's absolute feasibility tolerance is a relative 1e-5 of rho
            assert cert.measurement_margin >= c.rho_design * (1 - 1e-4)
        else:
            assert not cert.certified


# ---------------------------------------------------------------- the closed-form error rows


def _forms(cell, rho, delta, progress_rho):
    off = cell.vertices.mean(axis=0)
    return [first_order(cell.translated(off), off, [1.0], [0.02], BOX, W1, rho, delta,
                        progress_rho, error_form=form) for form in ("norm", "factors")]


@given(random_cell(), st.floats(0.0, 0.3), st.sampled_from([0.0, 0.01, 0.05]),
       st.floats(0.0, 0.2), st.integers(0, 2**31))
@settings(max_examples=30, deadline=None)
def test_norm_term_is_the_exact_worst_case_of_the_error_factors(cell, rho, delta, extra, seed):
    # at any theta, the closed form rho ||w||_1 ||k||_1 + delta ||w||_1 equals the maximum
    # of the factors' terms over their boxes' vertices (an independent computation)
    from polyplan.synthesis.robust import worst_values

    norm, factors = _forms(cell, rho, delta, rho + extra)
    theta = np.random.default_rng(seed).normal(size=norm.layout.size)
    (a, ia), = worst_values(norm.sets, theta)
    (b, ib), = worst_values(factors.sets, theta)
    assert np.allclose(a, b, rtol=1e-12, atol=1e-12)


@given(random_cell(), st.floats(0.0, 1.0), st.sampled_from([0.0, 0.01]),
       st.sampled_from(["dual", "vertex"]))
@settings(max_examples=20, deadline=None)
def test_norm_term_design_equals_the_error_factor_design(cell, frac, delta, formulation):
    # the same robust rows written two ways: one shared t >= |k| against one box factor per
    # landmark (and the velocity box), dualized or enforced at the vertices: the same LP
    # optimum and, after the tie-break, the same gains
    assume(cell.mode == "exit")
    r_star = rho_max(_problem(cell), delta, CACHE)
    assume(r_star > 1e-6)
    rho = frac * r_star
    norm, factors = _forms(cell, rho, delta, max(rho, 0.5 * (rho + r_star)))
    # fresh solvers for each (qpOASES hot-starts: its last digits depend on earlier calls)
    a = solve_cell(norm, ConicCache(), formulation=formulation)
    b = solve_cell(factors, ConicCache(), formulation=formulation)
    assert a.status == b.status
    assert a.lp_objective == pytest.approx(b.lp_objective, rel=1e-7, abs=1e-9)
    if a.status == "optimal":
        # the tie-break's level is J* + 1e-9 |J*| and each form has its own J* (to the LP
        # solver's tolerance), so the gains agree to what that slack allows, not to 1e-9
        ka, kb = a.block("k"), b.block("k")
        assert np.allclose(ka, kb, atol=2e-5)
        assert ka @ ka == pytest.approx(kb @ kb, rel=1e-5, abs=1e-10)
        assert a.objective == pytest.approx(b.objective, rel=1e-6, abs=1e-8)


def test_norm_term_rows_are_smaller():
    cell = spec(SQUARE, "exit", 1)
    norm, factors = _forms(cell, 1.0, 0.1, 1.5)
    from polyplan.synthesis.robust import vertex_program

    vn = vertex_program(norm.sets, norm.lb, norm.ub, norm.cost)
    vf = vertex_program(factors.sets, factors.lb, factors.ub, factors.cost)
    m = len(cell.landmarks)
    assert vn.A.shape[1] == norm.layout.size + m  # theta and t
    assert vf.A.shape[1] > 3 * vn.A.shape[1] // 2
    assert vn.A.shape[0] < vf.A.shape[0]


def test_norm_term_scales_must_be_non_negative():
    from polyplan.synthesis.robust import NormTerm

    with pytest.raises(ValueError, match="non-negative"):
        NormTerm(np.array([0, 1]), np.array([1.0, -0.1]), np.zeros(2))
