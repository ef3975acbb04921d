"""FORMULATION 4f: the margin design for order 2 (``synthesis: {design: margin}``, opt-in).

* the Charnes-Cooper radius is a lower bound of the exact ``rho*`` (bisection on the
  feasibility of the exact robust rows);
* the design at 0.5 rho* certifies the three shipped order-2 maps (goal cells: rho = 0);
* exact simulations under constant worst-case errors of the design radii, from vertices of
  each exit cell's certified set, through the simulated-error machinery
  (:mod:`polyplan.perturb`): no crossing, every run exits into the next cell's set;
* at 1.001 rho* (exact) the certificate's binding row fails, whatever the gains;
* config: design margin for order 2, its keys, bad radii refused in one line.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polyplan import api
from polyplan.cellspec import cell_specs
from polyplan.certify import certify_second_order
from polyplan.config import MapSpec, load_model
from polyplan.errors import ConfigError
from polyplan.models.double_integrator import DOUBLE_INTEGRATOR, landmark_columns
from polyplan.perturb import ErrorPath, Piece, error_settings
from polyplan.simulate import Propagator, cell_loop, first_crossing_linear
from polyplan.synthesis.designs import Setup
from polyplan.synthesis.designs.handoff_margin import HANDOFF_MARGIN_DESIGN
from polyplan.synthesis.margins_order2 import Radii2
from polyplan.synthesis.problem import BoxSet
from polyplan.synthesis.solve import ConicCache
from polyplan.vocab import EXIT, GOAL

MAPS = Path(__file__).resolve().parent.parent / "maps"
ORDER2 = ("fig2-order2", "fig7-order2", "apartment-order2")


def _margin_map(name: str, tmp: Path, **syn) -> Path:
    data = yaml.safe_load((MAPS / f"{name}.yaml").read_text())
    data.setdefault("synthesis", {}).update({"design": "margin", **syn})
    p = tmp / f"{name}-margin.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@functools.cache
def _design(name: str):
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        return api.synthesize(_margin_map(name, Path(d)))


@functools.cache
def _radii(name: str):
    """Per exit cell: its Radii2 over the nominal rows (frame units) and its frame."""
    des = _design(name)
    cfg = des.map.config.spec
    dyn, syn = cfg.dynamics, cfg.synthesis
    model = DOUBLE_INTEGRATOR
    setup = Setup(model, model.design_gains(cfg.gains), BoxSet.box(dyn.input_bound),
                  model.velocity_set(dyn), syn.weights.model_dump(), syn, ConicCache(),
                  model.characteristic_speed(dyn.input_bound, dyn.velocity_bound))
    walls = HANDOFF_MARGIN_DESIGN.shared(des.decomposition, des.plan, cfg)
    specs = cell_specs(des.decomposition, des.plan, range(len(des.plan.cells)))
    _, entries = HANDOFF_MARGIN_DESIGN.prepare(setup, specs, walls)
    out = {}
    for cell in specs:
        if cell.mode != EXIT:
            continue
        frame = setup.frame(des.decomposition, cell)
        local = cell.in_frame(frame, rounded=True)
        Q, carried = HANDOFF_MARGIN_DESIGN.in_frame(entries[cell.id], walls[cell.id], frame)
        nom = setup.nominal(local, frame, Q=Q, walls=carried)
        out[cell.id] = (Radii2(nom, setup.cache, model.with_errors, landmark_columns), nom.frame)
    return out


# ------------------------------------------------------------------ the radius LPs


@pytest.mark.parametrize("name", ["fig2-order2", "fig7-order2"])
def test_charnes_cooper_is_a_lower_bound_of_the_exact_radius(name):
    for cid, (r, fr) in _radii(name).items():
        cc = r.rho_max(0.0)
        exact = r.rho_exact(0.0)
        assert 0 < cc <= exact * (1 + 1e-7), (cid, cc, exact)
        assert r.feasible(cc) and not r.feasible(exact * 1.001), cid
        # the stored rho_max is the Charnes-Cooper radius, in map units
        stored = next(c for c in _design(name).controllers.cells if c.spec.id == cid)
        assert stored.rho_max == pytest.approx(fr.size_to_map(cc), rel=1e-9)


@settings(max_examples=6, deadline=None, suppress_health_check=list(HealthCheck))
@given(frac=st.floats(0.0, 0.9))
def test_the_bound_stays_below_the_exact_radius_at_any_acceleration_error(frac):
    r, _ = _radii("fig2-order2")[6]  # the tightest exit cell of fig2-order2
    d = frac * r.delta_max(0.0)
    cc, exact = r.rho_max(d), r.rho_exact(d, rtol=1e-6)
    assert cc <= exact * (1 + 1e-6)
    assert r.feasible(cc, d)
    # delta* at the Charnes-Cooper radius is feasible, and a little more is not
    dm = r.delta_max(cc)
    assert r.feasible(cc, dm) and not r.feasible(cc, dm * 1.01 + 1e-12)


# ------------------------------------------------------------- the design certifies


@pytest.mark.parametrize("name", ORDER2)
def test_the_margin_design_certifies_the_shipped_order2_maps(name):
    des = _design(name)
    ctrl, check = des.controllers, des.check
    assert ctrl.design == "margin" and not des.refinement.rounds
    assert [c.cell for c in check.certificates if not c.certified] == []
    for c, cert in zip(ctrl.cells, check.certificates, strict=True):
        if c.spec.mode == GOAL:  # 4f: rho* = delta* = 0 at the goal vertex
            assert (c.rho_max, c.rho_design, c.delta_max, c.delta_design) == (0, 0, 0, 0)
            continue
        assert c.rho_max > 0 and c.rho_design == pytest.approx(0.5 * c.rho_max, rel=1e-12)
        assert c.delta_max > 0 and c.delta_design == 0.0  # velocity_error: 0 (the default)
        assert cert.rho == c.rho_design and cert.robust_margin >= -max(m.tol for m in
                                                                        cert.margins)
        # the ECLF is strictly negative under the design errors
        clf = next(m for m in cert.margins if m.family == "clf")
        assert clf.robust_margin(cert.rho, cert.delta) > clf.tol


def test_controllers_json_keeps_the_radii(tmp_path):
    from polyplan import artifacts

    ctrl = _design("fig2-order2").controllers
    back = artifacts.controllers_from_json(artifacts.controllers_to_json(ctrl))
    for a, b in zip(ctrl.cells, back.cells, strict=True):
        assert (a.rho_max, a.rho_design, a.delta_max, a.delta_design) == \
            (b.rho_max, b.rho_design, b.delta_max, b.delta_design)


def test_an_acceleration_error_is_designed_and_certified(tmp_path):
    des = api.synthesize(_margin_map("fig2-order2", tmp_path, velocity_error="auto"))
    assert not des.check.failed
    ex = [c for c in des.controllers.cells if c.spec.mode == EXIT]
    assert all(c.delta_design > 0 and c.rho_design > 0 for c in ex)


# ------------------------------------------------ worst-case errors, exact simulation


def _worst_errors(spec, K1, rng, n_random=3):
    """Unit landmark errors (m, 2): per row direction w the maximizer sign(K1_j^T w) of
    its error term, its negative, and random box vertices."""
    m = len(spec.landmarks)
    dirs = [spec.n] + list(spec.A) + [np.array(v, float) for v in
                                      ([1, 0], [0, 1], [-1, 0], [0, -1])]
    out = []
    for w in dirs:
        e = np.array([np.sign(K1[:, 2 * j:2 * j + 2].T @ w) for j in range(m)])
        out += [e, -e]
    out += [rng.choice([-1.0, 1.0], size=(m, 2)) for _ in range(n_random)]
    return list({e.tobytes(): e for e in out}.values())


def _run(loop, entry, z0, horizon, scale):
    """(end, z1): 'exit' through the exit row of E, 'left' through another, or 'time'."""
    prop = Propagator(loop, z0)
    nr = np.linalg.norm(entry.G, axis=1)
    Q = np.hstack([-entry.G / nr[:, None], (entry.h / nr)[:, None]])
    level = np.full(len(Q), -1e-9 * scale)
    level[[r for r, k in enumerate(entry.kind) if k == "exit"]] = 0.0
    hit = first_crossing_linear(prop, Q, level, horizon, scale_t=horizon)
    if hit is None:
        return "time", prop.z(horizon)
    t, r = hit
    return ("exit" if entry.kind[r] == "exit" else "left"), prop.z(t)


def _simulate(name, scale_rho=1.0, per_cell=12, seed=0):
    """Counts of exact runs under constant worst-case errors at ``scale_rho`` times the
    design radii, from ``per_cell`` vertices of each exit cell's set E."""
    from polyplan.polytope import vertices as enum_vertices

    des = _design(name)
    ctrl = des.controllers
    rng = np.random.default_rng(seed)
    settings_ = error_settings(ctrl, "design", "design", "constant", 0, None)
    settings_ = replace(settings_, rho=settings_.rho * scale_rho)
    by_id = {c.spec.id: c for c in ctrl.cells}
    vmax = float(np.max(ctrl.velocity_set.b))
    counts = {"exit": 0, "outside_next": 0, "left": 0, "time": 0}
    for i, c in enumerate(ctrl.cells):
        spec, entry = c.spec, c.entry_set
        if spec.mode != EXIT:
            continue
        K1 = DOUBLE_INTEGRATOR.gains(c.gains).K1
        S = enum_vertices(entry.G, entry.h).points
        S = S[rng.choice(len(S), size=min(per_cell, len(S)), replace=False)]
        diam = float(np.max(np.ptp(spec.vertices, axis=0)))
        base = {i: cell_loop(ctrl, c)}
        nxt = by_id[spec.next_cell].entry_set
        for e in _worst_errors(spec, K1, rng):
            path = ErrorPath(settings_, 0)
            unit = np.zeros((len(settings_.points), 2))
            unit[settings_.index[i]] = e
            path.pieces = [Piece(0.0, np.inf, unit, np.zeros(2))]
            loop, _ = path.at(base, i, 0.0)
            for z0 in S:
                end, z1 = _run(loop, entry, z0, 20.0 * diam / vmax, diam)
                if end == "exit":
                    ok = nxt.margin(z1[:2], z1[2:])[0] >= -1e-7 * diam
                    counts["exit" if ok else "outside_next"] += 1
                else:
                    counts[end] += 1
    return counts


@pytest.mark.parametrize("name", ORDER2)
def test_worst_case_errors_at_the_design_radii_never_cross(name):
    counts = _simulate(name)
    assert counts["exit"] > 100 and counts["outside_next"] == counts["left"] == \
        counts["time"] == 0, counts


def test_beyond_the_exact_radius_the_binding_row_fails():
    """At 1.001 rho* (exact) no gains hold every row: the certificate of the designed gains
    at that radius fails, on a row the LP had (not a certificate artefact)."""
    des = _design("fig2-order2")
    ctrl = des.controllers
    g, inp, vel = ctrl.gains, ctrl.input_set, ctrl.velocity_set
    for cid, (r, fr) in _radii("fig2-order2").items():
        c = next(c for c in ctrl.cells if c.spec.id == cid)
        gains = DOUBLE_INTEGRATOR.gains(c.gains)
        rho_star = fr.size_to_map(r.rho_exact(0.0))

        def cert(rho, gains=gains, c=c):
            return certify_second_order(c.spec, gains.K1, gains.K2, g["K_h"], g["K_V"],
                                        g["K_vel"], inp.A, inp.b, vel.A, vel.b, vel.vertices,
                                        entry_set=c.entry_set, rho=rho)

        assert cert(c.rho_design).certified
        bad = cert(1.001 * rho_star)
        assert not bad.certified and any("under the design's errors" in f or "strict" in f
                                         for f in bad.failures), (cid, bad.failures)


# --------------------------------------------------------------------------- config

BASE = yaml.safe_load((MAPS / "fig2-order2.yaml").read_text())


def _spec(**syn) -> MapSpec:
    data = copy.deepcopy(BASE)
    data["synthesis"] = syn
    return load_model(MapSpec, "m.yaml", data=data)


def _error(**syn) -> str:
    with pytest.raises(ConfigError) as e:
        _spec(**syn)
    text = str(e.value)
    assert "\n" not in text and text.startswith("m.yaml: "), text
    return text.removeprefix("m.yaml: ")


def test_design_margin_is_accepted_for_order2_with_its_keys():
    s = _spec(design="margin", landmark_error=0.5, velocity_error="auto", margin_fraction=0.3)
    assert s.synthesis.design_for(s.dynamics.robot.key) == "margin"
    assert s.goal_region is None  # order 2: no goal region (4f)
    assert _spec().synthesis.design_for(2) == "handoff"  # still the default


@pytest.mark.parametrize("syn, expected", [
    ({"landmark_error": -1.0}, "synthesis.landmark_error"),
    ({"velocity_error": "big"}, "synthesis.velocity_error"),
    ({"margin_fraction": 0.0}, "synthesis.margin_fraction"),
    ({"margin_fraction": 1.5}, "synthesis.margin_fraction"),
])
def test_bad_radii_are_refused_in_one_line(syn, expected):
    assert _error(design="margin", **syn).startswith(expected)


def test_a_goal_radius_is_refused_for_order2():
    data = copy.deepcopy(BASE)
    data["synthesis"] = {"design": "margin"}
    data["objective"] = {**data["objective"], "goal_radius": 2.0}
    with pytest.raises(ConfigError) as e:
        load_model(MapSpec, "m.yaml", data=data)
    assert "\n" not in str(e.value) and "objective.goal_radius" in str(e.value)


def test_an_absolute_radius_above_rho_star_is_refused(tmp_path):
    from polyplan.synthesis.design import design

    base = _design("fig2-order2")
    spec = api.load_map(_margin_map("fig2-order2", tmp_path, landmark_error=3.0)).config.spec
    ctrl = design("t", base.decomposition, base.plan, spec)  # no refinement
    bad = [c for c in ctrl.cells if c.status != "optimal"]
    assert bad and all(c.spec.mode == EXIT for c in bad)
    assert any("landmark_error" in v["message"] for c in bad for v in c.violations)


def test_the_simulation_has_teeth_beyond_the_radii():
    """The same runs at three times the design radii (1.5 rho_max, beyond the exact rho* of
    some cells) leave the certified set: the worst-case errors above are real."""
    counts = _simulate("fig7-order2", scale_rho=3.0)
    assert counts["left"] + counts["time"] + counts["outside_next"] > 0, counts
