"""Deformations (FORMULATION 8) and landmark measurement-error margins."""

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from shapely.geometry import Polygon
from synth_helpers import controllers_for, problem, random_cell, solve

from polyplan.certify import certify_cell
from polyplan.config import AffineDeformation, JitterDeformation, MoveDeformation, load_map
from polyplan.deformation import deformed_controllers, run_deformations
from polyplan.errors import GeometryError
from polyplan.geometry.deform import invalid_cells, variants
from polyplan.regression import ROOT, synthesize_map


def _fig2(**deformations):
    cfg = load_map(ROOT / "maps" / "fig2.yaml")
    dec, plan, ctrl = synthesize_map(cfg)
    return cfg, dec, plan, ctrl


def _margins(ctrl):
    return np.array([m.margin for c in ctrl.cells for m in certify_cell(ctrl, c).margins])


def test_zero_deformation_changes_no_margin():
    cfg, dec, plan, ctrl = _fig2()
    same = deformed_controllers(ctrl, dec, plan, dec.vertices.copy())
    np.testing.assert_allclose(_margins(same), _margins(ctrl), rtol=0, atol=1e-12)
    for spec in (MoveDeformation(name="z", move=[{"from": list(dec.vertices[0]),
                                                   "to": list(dec.vertices[0])}]),
                 AffineDeformation(name="z", affine=[[1, 0], [0, 1]], offset=[0, 0])):
        (v,) = variants(spec, cfg.environment, dec, "d")
        np.testing.assert_allclose(_margins(deformed_controllers(ctrl, dec, plan, v.vertices)),
                                   _margins(ctrl), rtol=0, atol=1e-12)


def test_translation_changes_nothing_and_scaling_scales_first_order_margins():
    cfg, dec, plan, ctrl = _fig2()
    base = _margins(ctrl)
    moved = deformed_controllers(ctrl, dec, plan, dec.vertices + [1234.5, -987.0])
    np.testing.assert_allclose(_margins(moved), base, atol=1e-9)
    # uniform scaling by s about the origin: u = Y k - (1^T k) x scales by s, and so do the
    # CLF and barrier terms (c_V V, c_h h): progress, CLF and barrier margins scale by s;
    # input margins are b_u - s |a.u|
    s = 1.7
    scaled = deformed_controllers(ctrl, dec, plan, dec.vertices * s)
    for c0, c1 in zip(ctrl.cells, scaled.cells, strict=True):
        m0 = {m.name: m.margin for m in certify_cell(ctrl, c0).margins}
        m1 = {m.name: m.margin for m in certify_cell(scaled, c1).margins}
        for name, v in m0.items():
            if name.startswith("input"):
                assert m1[name] == pytest.approx(1.0 - s * (1.0 - v), abs=1e-9)
            else:
                assert m1[name] == pytest.approx(s * v, abs=1e-9)


def test_a_vertex_pushed_through_a_face_is_an_invalid_deformation_of_that_cell():
    cfg, dec, plan, ctrl = _fig2()
    # push a boundary vertex of cell 0 far inwards, past its opposite side
    cell = dec.cells[0]
    v = cell[0]
    P = dec.vertices[list(cell)]
    target = P.mean(axis=0) + 3 * (P.mean(axis=0) - dec.vertices[v])
    moved = dec.vertices.copy()
    moved[v] = target
    bad = invalid_cells(dec, moved, cfg.environment.tol)
    assert 0 in bad
    assert all(c in bad for c in range(len(dec.cells)) if v in dec.cells[c])
    assert all("flipped" in r or "convex" in r or "overlaps" in r for r in bad.values())


def test_unknown_vertex_is_an_error_naming_it():
    cfg, dec, plan, ctrl = _fig2()
    spec = MoveDeformation(name="m", move=[{"from": [55.5, 1.0], "to": [56, 2]}])
    with pytest.raises(GeometryError, match=r"d.move\[0\].from: no vertex at \(55.5, 1\)"):
        variants(spec, cfg.environment, dec, "d")


def test_jitter_is_reproducible_and_sweeps_radii():
    cfg, dec, plan, ctrl = _fig2()
    spec = JitterDeformation(name="j", jitter=1.0, seed=5, samples=4)
    a = variants(spec, cfg.environment, dec, "d")
    b = variants(spec, cfg.environment, dec, "d")
    assert len(a) == 16 and all(np.array_equal(x.vertices, y.vertices) for x, y in zip(a, b, strict=True))
    for v in a:
        assert np.hypot(*(v.vertices - dec.vertices).T).max() <= v.magnitude + 1e-12
    c = variants(JitterDeformation(name="j", jitter=1.0, seed=6, samples=4), cfg.environment,
                 dec, "d")
    assert not np.array_equal(a[0].vertices, c[0].vertices)


def test_deform_stage_on_the_map_deformations():
    cfg, dec, plan, ctrl = _fig2()
    rep = run_deformations(cfg, dec, plan, ctrl)
    names = [d.name for d in rep.results]
    assert names == [d.name for d in cfg.spec.deformations]
    shear = next(d for d in rep.results if d.name == "shear")
    (v,) = shear.variants
    assert v.simulation is not None and not v.simulation.failed
    jit = next(d for d in rep.results if d.kind == "jitter")
    assert [r for r, _ in jit.jitter_curve] == [0.5, 1.0, 1.5, 2.0]


def test_sweep_reports_where_it_stops_working():
    cfg, dec, plan, ctrl = _fig2()
    # move the top end of cell 0's exit face outwards step by step
    cell0 = next(c for c in ctrl.cells if c.spec.mode == "exit")
    p = cell0.spec.vertices[cell0.spec.exit_face]
    spec = MoveDeformation(name="sweep", move=[{"from": list(p), "to": [p[0] + 15, p[1]]}],
                           steps=5)
    cfg2 = cfg.__class__(cfg.path, cfg.name, cfg.spec.model_copy(update={"deformations": [spec]}),
                         cfg.environment)
    (res,) = run_deformations(cfg2, dec, plan, ctrl).results
    assert len(res.variants) == 5
    counts = [len(v.certified) for v in res.variants]
    assert counts[-1] < counts[0] or res.limit is None or res.limit < 1.0


@given(random_cell(), st.sampled_from([1, 2]), st.integers(0, 10**6))
def test_measurement_error_bound_is_tight(cell, order, seed):
    res = solve(problem(cell, order))
    assume(res.status == "optimal")
    ctrl, cc = controllers_for(cell, res, order)
    cert = certify_cell(ctrl, cc)
    assume(cert.certified)
    rng = np.random.default_rng(seed)
    Y = cc.spec.landmarks
    for m in cert.margins:
        r = m.measurement_margin
        if not np.isfinite(r) or r <= 1e-9 or m.margin <= 1e-7:
            continue
        # below the bound, random errors never break this constraint
        for _ in range(5):
            delta = rng.uniform(-1, 1, Y.shape) * 0.99 * r
            broken = _perturbed(ctrl, cc, delta)
            assert _margin_of(broken, m) >= -1e-9 * (1 + abs(m.margin))
        # just above it, the worst-case error does
        delta = _worst_delta(cc, m, order) * 1.01 * r
        assert _margin_of(_perturbed(ctrl, cc, delta), m) < 0


def _perturbed(ctrl, cc, delta):
    from dataclasses import replace

    spec = replace(cc.spec, landmarks=cc.spec.landmarks + delta)
    cell = cc.__class__(spec, cc.status, cc.gains, cc.slacks, cc.objective)
    return certify_cell(ctrl, cell)


def _margin_of(cert, m):
    return next(x.margin for x in cert.margins if x.family == m.family and x.index == m.index)


def _weight(cc, m):
    s = cc.spec
    if m.family in ("progress", "clf"):
        return s.n
    if m.family == "barrier":
        return s.A[m.index]
    return np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=float)[m.index]


def _worst_delta(cc, m, order):
    """The landmark error of inf-norm 1 that increases the constraint the most."""
    w = _weight(cc, m)
    if order == 1:
        k = cc.gains["k"]
        return np.sign(k)[:, None] * np.sign(w)[None, :]
    K1 = cc.gains["K1"]
    return np.array([np.sign(K1[:, 2 * j:2 * j + 2].T @ w) for j in range(len(cc.spec.landmarks))])


def test_paper_pipeline_runs_and_states_each_outcome(tmp_path):
    from polyplan.paper import run_paper

    pipe = tmp_path / "paper.yaml"
    pipe.write_text(f"""
description: test
experiments:
  - name: small
    title: "two deformations"
    map: {ROOT / 'maps' / 'fig2.yaml'}
    deformations:
      - {{name: shear, affine: [[1.0, 0.15], [0.0, 1.0]]}}
      - {{name: sweep, move: [{{from: [20, 66], to: [35, 66]}}], steps: 3}}
""")
    lines = []
    report = run_paper(pipe, out=tmp_path / "out", echo=lines.append)
    text = report.read_text()
    assert "**shear**: still certified; 13 of 13 trajectories still safe and arriving" in text
    assert "**sweep** sweep (certified cells per step:" in text
    assert "![shear](small/fig2/deform/shear.png)" in text
    assert (tmp_path / "out" / "paper" / "small" / "fig2" / "deform" / "shear.png").is_file()


def test_paper_pipeline_errors_name_the_experiment(tmp_path):
    from polyplan.paper import run_paper

    pipe = tmp_path / "paper.yaml"
    pipe.write_text(f"""
experiments:
  - name: bad
    title: "no such hole"
    map: {ROOT / 'maps' / 'fig7.yaml'}
    deformations:
      - {{name: h, hole: nothing, scale: 2}}
""")
    with pytest.raises(GeometryError, match=r"experiments\[0\] \(bad\): deformations\[0\] \(h\).hole: "
                       r"no hole named 'nothing'"):
        run_paper(pipe, out=tmp_path / "out", echo=lambda s: None)


def test_convex_overlap_area_agrees_with_shapely_and_survives_its_overlay_bug():
    """The deformation's overlap test clips convex cells exactly; on random convex pairs it
    agrees with shapely, and on a pair where GEOS 3.14's overlay returned the whole piece
    as lying outside its parent it gives the right area."""
    from shapely.geometry import MultiPoint

    from polyplan.geometry.deform import convex_overlap_area

    rng = np.random.default_rng(3)
    for _ in range(200):
        P = np.asarray(MultiPoint(rng.uniform(0, 10, (8, 2))).convex_hull.exterior.coords)[:-1]
        Q = np.asarray(MultiPoint(rng.uniform(3, 13, (8, 2))).convex_hull.exterior.coords)[:-1]
        P, Q = P[::-1], Q[::-1]  # shapely's hull is clockwise
        want = Polygon(P).intersection(Polygon(Q)).area
        assert convex_overlap_area(P, Q) == pytest.approx(want, rel=1e-9, abs=1e-9)
    W = np.array([[-3.1250000000000027, -4.41265877365274], [-6.25, 1.0000000000000007],
                  [-60.67627457812107, -43.08389392193548],
                  [15.450849718747362, -46.55282581475768]])
    T = np.array([[-22.61271242968685, -12.25337963358271],
                  [-60.67627457812107, -43.08389392193548],
                  [-22.61271242968685, -44.818359868346576]])
    assert convex_overlap_area(T, W) == pytest.approx(Polygon(T).area, rel=1e-12)
