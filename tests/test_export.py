"""Export of the switched law: the compiled C code, the reloaded .casadi Function and the
Python controller agree (same cell, same u) on every map, and drive the same trajectory
as the exact simulator; controllers.json validates against its JSON Schema."""

from __future__ import annotations

import copy
import ctypes
import json
import subprocess

import casadi as ca
import jsonschema
import numpy as np
import pytest
from c_export import CC, DP, load_controller
from click.testing import CliRunner
from design_cache import MAPS, ROOT, design
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from strategies import environment_and_goal, environments

import polyplan
from polyplan.cellspec import cell_specs
from polyplan.cli import main
from polyplan.export import LawCell, SwitchedLaw, casadi_function, load_schema
from polyplan.geometry import decompose
from polyplan.planning import locate_cell, plan_stabilize
from polyplan.simulate import cell_loop
from polyplan.trajectories import random_points

#: the maps whose exported law takes the position (and velocity): every map but the
#: unicycle's, whose export takes the pose (x, y, th) (tests/test_unicycle.py)
LAW_MAPS = [p for p in MAPS if "model: unicycle" not in p.read_text()]
LAW_IDS = [p.stem for p in LAW_MAPS]
N_POINTS = 10_000
RTOL = 1e-12


def _points(d: polyplan.Design, seed: int = 0):
    """10,000 random points of the free space, plus every cell vertex, every face
    midpoint (points on shared faces) and points outside; velocities for order 2 (some
    outside the velocity set)."""
    rng = np.random.default_rng(seed)
    dec = d.decomposition
    inside = random_points(dec, N_POINTS, rng)
    special = [dec.vertices]
    for c in range(len(dec.cells)):
        p = dec.cell_vertices(c)
        q = np.roll(p, -1, axis=0)
        special.append(0.5 * (p + q))
        for t in rng.random(4):  # points on the faces, where the tie rule decides
            special.append(p + t * (q - p))
    lo, hi = dec.vertices.min(axis=0), dec.vertices.max(axis=0)
    box = rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo), size=(500, 2))
    X = np.vstack([inside, *special, box])
    V = None
    if d.order == 2:
        vb = float(d.controllers.velocity_set.b[0])
        V = rng.uniform(-1.5 * vb, 1.5 * vb, size=X.shape)
    return X, V, len(inside)


def _rel(u, ref) -> float:
    """Largest |u - ref| relative to |ref| (max norm) over the rows; a zero ref needs a
    zero u."""
    diff = np.abs(u - ref).max(axis=1)
    scale = np.abs(ref).max(axis=1)
    if np.any(diff[scale == 0] != 0):
        return np.inf
    ok = scale > 0
    return float((diff[ok] / scale[ok]).max(initial=0.0))


def _compile_shared(tmp_path, d: polyplan.Design, name="polyplan_controller"):
    fn, iw, w, files = load_controller(tmp_path, d, name)
    x, v, u, cell = (ctypes.c_double * 2)(), (ctypes.c_double * 2)(), (ctypes.c_double * 2)(), \
        (ctypes.c_double * 1)()
    args = (DP * 2)(ctypes.cast(x, DP), ctypes.cast(v, DP))
    res = (DP * 2)(ctypes.cast(u, DP), ctypes.cast(cell, DP))

    def call(X, V):
        U, C = np.empty((len(X), 2)), np.empty(len(X), dtype=int)
        for i in range(len(X)):
            x[0], x[1] = X[i]
            if V is not None:
                v[0], v[1] = V[i]
            assert fn(args, res, iw, w, 0) == 0
            U[i] = u[0], u[1]
            C[i] = int(cell[0])
        return U, C

    return call


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
@pytest.mark.parametrize("path", LAW_MAPS, ids=LAW_IDS)
def test_compiled_c_equals_python(tmp_path, path):
    d = design(str(path))
    X, V, n_inside = _points(d)
    U_py = d.controller(X, V)
    C_py = d.cell_of(X)
    U_c, C_c = _compile_shared(tmp_path, d)(X, V)
    assert np.array_equal(C_c, C_py), np.flatnonzero(C_c != C_py)[:10]
    assert _rel(U_c, U_py) <= RTOL
    # every random point is in the free space, and some box points are outside
    assert np.all(C_py[:n_inside] >= 0) and np.any(C_py == -1)
    assert np.all(U_c[C_c == -1] == 0)


@pytest.mark.parametrize("path", LAW_MAPS, ids=LAW_IDS)
def test_reloaded_casadi_equals_python(tmp_path, path):
    d = design(str(path))
    X, V, _ = _points(d, seed=1)
    (f,) = d.export(tmp_path, format="casadi")
    g = ca.Function.load(str(f))
    assert g.name_in() == (["x"] if d.order == 1 else ["x", "v"])
    assert g.name_out() == ["u", "cell"]
    gm = g.map(len(X))
    out = gm(X.T) if d.order == 1 else gm(X.T, V.T)
    U, C = np.array(out[0]).T, np.array(out[1]).ravel().astype(int)
    assert np.array_equal(C, d.cell_of(X))
    assert _rel(U, d.controller(X, V)) <= RTOL


@pytest.mark.parametrize("path", LAW_MAPS, ids=LAW_IDS)
def test_python_law_is_the_simulators_field(path):
    """The law's cell is the (only) cell holding an interior point, and its u is the
    closed-loop field the simulator integrates (cell_loop), up to round-off of the sums."""
    d = design(str(path))
    X, V, n = _points(d, seed=2)
    X, V = X[:n], None if V is None else V[:n]
    cells = d.cell_of(X)
    U = d.controller(X, V)
    tol = d.map.config.environment.tol
    loops = [cell_loop(d.controllers, c) for c in d.controllers.cells]
    for i in range(0, n, 7):
        assert cells[i] == locate_cell(d.decomposition, X[i], tol)
        loop = loops[cells[i]]
        z = X[i] if d.order == 1 else np.concatenate([X[i], V[i]])
        ref = loop.field(z)[-2:]
        terms = np.abs(loop.M[-2:]) @ np.abs(z) + np.abs(loop.c[-2:])
        assert np.abs(U[i] - ref).max() <= 1e-13 * terms.max()


@pytest.mark.parametrize("path", LAW_MAPS, ids=LAW_IDS)
def test_points_on_faces_follow_the_switching_rule(path):
    """On every face: the acting cell holds the point (within tol); on an exit face the
    cell being left acts only while the point is strictly inside its half-plane (the
    simulator switches at h_e = 0), and otherwise the next cell acts unless a lower-id
    cell holds the point too."""
    d = design(str(path))
    tol = d.map.config.environment.tol
    law = d.law
    rng = np.random.default_rng(3)
    for i, cell in enumerate(law.cells):
        d_faces = len(cell.b)
        verts = d.decomposition.cell_vertices(i)
        for f in range(d_faces):
            p, q = verts[f], verts[(f + 1) % d_faces]
            X = p + rng.random((50, 1)) * (q - p)
            got = d.cell_of(X)
            r_own = law._residuals(cell, X)  # the rule's arithmetic (as in the C code)
            for k, (x, c) in enumerate(zip(X, got, strict=True)):
                assert c >= 0
                assert law._residuals(law.cells[c], x[None])[0].max() <= tol
                if f == cell.exit_face:
                    r_e = r_own[k, f]
                    # on or past its exit face the cell being left no longer acts; strictly
                    # inside, it is a member, so the acting cell is it or a lower id
                    assert c != i if r_e >= 0 else c <= i
                    if r_e >= 0 and c != d.plan.cells[i].next_cell:
                        assert c < d.plan.cells[i].next_cell  # a lower-id member (a vertex)


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
@pytest.mark.parametrize("mapname", ["fig2", "fig7-order2"])
def test_example_main_compiles_and_runs(tmp_path, mapname):
    d = design(str(ROOT / "maps" / f"{mapname}.yaml"))
    # order-2 maps are not certified (their handoff fails): the export is tested as code
    files = d.export(tmp_path, format="c", name="ctl", allow_uncertified=not d.certified)
    exe = tmp_path / "ctl_main"
    subprocess.run([CC, "-O2", "-ffp-contract=off", "-o", str(exe), str(files[2]),
                    str(files[0]), "-lm"], check=True, capture_output=True, cwd=tmp_path)
    x, v = [12.5, 40.25], [0.1, -0.2]
    argv = [str(exe), *map(repr, x)] + ([] if d.order == 1 else [*map(repr, v)])
    out = subprocess.run(argv, check=True, capture_output=True, text=True).stdout.split()
    assert out[0] == "cell" and int(out[1]) == d.cell_of(x)
    u = d.controller(x) if d.order == 1 else d.controller(x, v)
    assert np.allclose([float(out[3]), float(out[4])], u, rtol=1e-15, atol=0)
    bad = subprocess.run([str(exe)], capture_output=True, text=True)
    assert bad.returncode == 2 and "usage" in bad.stderr


def _dedupe(seq):
    out = []
    for s in seq:
        if not out or out[-1] != s:
            out.append(int(s))
    return out


@pytest.mark.parametrize("mapname,start,velocity", [
    ("fig2", [10.0, 45.0], None),
    ("fig7", [10.0, 40.0], None),
    ("fig2-order2", [10.0, 45.0], [0.0, 0.0]),
])
def test_exported_function_drives_the_simulated_trajectory(tmp_path, mapname, start, velocity):
    d = design(str(ROOT / "maps" / f"{mapname}.yaml"))
    run = d.simulate(start, velocity)
    segs = run.trajectory.segments
    assert len(segs) >= 4  # a few switches
    T = segs[3].t1 if run.trajectory.status == "patrolling" else segs[-1].t1
    (f,) = d.export(tmp_path, format="casadi", allow_uncertified=not d.certified)
    g = ca.Function.load(str(f))
    scale = d.map.config.environment.scale

    if d.order == 1:
        def rhs(t, x):
            return np.array(g(x)[0]).ravel()
        z0 = np.array(start)
    else:
        def rhs(t, z):
            return np.concatenate([z[2:], np.array(g(z[:2], z[2:])[0]).ravel()])
        z0 = np.array(start + velocity)
    keep = np.flatnonzero((run.t <= T) & np.r_[True, np.diff(run.t) > 0])  # segment ends repeat
    t_eval, z_ref = run.t[keep], run.z[keep]
    sol = solve_ivp(rhs, (0.0, T), z0, method="DOP853", t_eval=t_eval, rtol=1e-11,
                    atol=1e-12 * scale)
    assert sol.success
    err = np.abs(sol.y.T - z_ref).max()
    assert err <= 1e-7 * scale, err  # measured: 1e-9 to 2e-8 of the scale
    cells_ivp = [int(float(g(*([z[:2]] if d.order == 1 else [z[:2], z[2:]]))[1]))
                 for z in sol.y.T[sol.t < T]]  # at T it sits on an exit face
    want = [s.cell for s in segs if s.t0 < T]
    assert _dedupe(cells_ivp) == want


def test_shared_face_tie_rule_in_python_and_c(tmp_path):
    """Two unit squares side by side, the left one exits through x = 1: a point on that
    face belongs to the right cell (the cell the simulator switches into); a point on the
    outer boundary to its cell; outside: -1 and u = 0."""
    m = polyplan.Map.from_dict({
        "name": "two-squares",
        "environment": {"boundary": [[0, 0], [2, 0], [2, 1], [0, 1]]},
        "objective": {"kind": "stabilize", "goal": [2, 1]},
        "gains": {"K_h": [1.0], "K_V": [0.02]},
        "synthesis": {"design": "paper"},  # the goal a vertex: the two squares stay the cells
        "decomposition": {"method": "cells",
                          "cells": [[[0, 0], [1, 0], [1, 1], [0, 1]], [[1, 0], [2, 0], [2, 1], [1, 1]]]},
    })
    d = polyplan.synthesize(m)
    left = d.cell_of([0.5, 0.5])
    right = d.cell_of([1.5, 0.5])
    assert {left, right} == {0, 1} and d.plan.cells[left].next_cell == right
    X = np.array([[1.0, 0.5], [1.0 - 1e-12, 0.5], [0.0, 0.5], [2.0, 0.5], [1.0, 0.0],
                  [2.5, 0.5], [1.0, 1.0 + 1e-3]])
    want = [right, left, left, right, right, -1, -1]
    assert list(d.cell_of(X)) == want
    assert d.cell_of([2.5, 0.5]) is None
    assert np.all(d.controller([2.5, 0.5]) == 0)
    if CC is not None:
        U, C = _compile_shared(tmp_path, d, "two")(X, None)
        assert list(C) == want and np.array_equal(U, d.controller(X))


@settings(max_examples=30)
@given(environments(max_holes=3), st.floats(0, 1), st.sampled_from([1, 2]),
       st.integers(0, 2**32 - 1))
def test_python_and_casadi_laws_agree_on_random_maps(data, s, order, seed):
    """Random environments (holes touching each other and the boundary, collinear runs),
    random gains: the numpy law and the CasADi Function give the same cell and the same
    u, bit for bit, inside, on every face and vertex, and outside."""
    env, goal = environment_and_goal(data, s)
    dec = decompose(env, "auto", goal=goal)
    plan = plan_stabilize(dec)
    rng = np.random.default_rng(seed)
    cells = []
    for spec in cell_specs(dec, plan):
        m = len(spec.landmarks)
        gains = ({"k": rng.normal(size=m)} if order == 1 else
                 {"K1": rng.normal(size=(2, 2 * m)), "K2": rng.normal(size=(2, 2))})
        cells.append(LawCell(spec.A, spec.b, spec.exit_face, spec.landmarks, gains))
    law = SwitchedLaw(order, tuple(cells), env.tol)
    pts = [random_points(dec, 300, rng), dec.vertices]
    for c in range(len(dec.cells)):
        p = dec.cell_vertices(c)
        q = np.roll(p, -1, axis=0)
        pts += [p + t * (q - p) for t in (0.5, *rng.random(2))]
    lo, hi = dec.vertices.min(axis=0), dec.vertices.max(axis=0)
    pts.append(rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), size=(100, 2)))
    X = np.vstack(pts)
    V = rng.normal(size=X.shape) if order == 2 else None
    C = law.locate(X)
    U = law.input(X, V, C)
    F = casadi_function(law).map(len(X))
    out = F(X.T) if order == 1 else F(X.T, V.T)
    assert np.array_equal(np.array(out[1]).ravel().astype(int), C)
    assert np.array_equal(np.array(out[0]).T, U)
    assert np.all(C[:300] >= 0)  # every point of the free space has a cell
    tol = env.tol
    for i in range(300):  # an interior point's cell holds it
        c = C[i]
        assert (cells[c].A @ X[i] - cells[c].b).max() <= tol * 1.01


# ------------------------------------------------------------------------ JSON Schema


def _validator():
    schema = load_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def test_every_controllers_json_validates(tmp_path):
    v = _validator()
    goldens = sorted((ROOT / "tests" / "regression").glob("*/controllers.json"))
    assert len(goldens) >= 6
    for p in goldens:
        v.validate(json.loads(p.read_text()))
    for path in MAPS:
        files = design(str(path)).export(tmp_path / path.stem, format="json")
        assert [f.name for f in files] == ["controllers.json", "controllers.schema.json"]
        v.validate(json.loads(files[0].read_text()))
        assert json.loads(files[1].read_text()) == load_schema()
    # the artifact the pipeline itself writes
    from polyplan.config import load_map
    from polyplan.pipeline import run

    cfg = load_map(ROOT / "maps" / "fig7-order2.yaml")
    run(cfg, out=tmp_path / "art", until="synthesize")
    v.validate(json.loads((tmp_path / "art" / cfg.name / "synthesize" / "controllers.json").read_text()))


def test_schema_rejects_broken_and_allows_extra_keys():
    v = _validator()
    good = design(str(ROOT / "maps" / "fig2.yaml")).to_json()
    good2 = design(str(ROOT / "maps" / "fig2-order2.yaml")).to_json()
    extra = copy.deepcopy(good)
    extra["cells"][0].update(rho_max=0.5, rho_design=0.25, delta_max=1.0, delta_design=None,
                             goal_offset_per_error=2.0, design={"method": "lp"}, future=1)
    extra["new_top_level_key"] = {"a": 1}
    v.validate(extra)
    broken = []
    for mutate in (lambda d: d.pop("cells"), lambda d: d.update(order=3),
                   lambda d: d["cells"][0].pop("k"), lambda d: d["cells"][0].update(k="0.1"),
                   lambda d: d["cells"][0].update(mode="stop"),
                   lambda d: d["cells"][0].update(A=[[1.0, 0.0, 2.0]]),
                   lambda d: d["cells"][0].update(rho_max="big")):
        doc = copy.deepcopy(good)
        mutate(doc)
        broken.append(doc)
    doc = copy.deepcopy(good2)
    del doc["cells"][1]["K2"]
    broken.append(doc)
    for doc in broken:
        assert not v.is_valid(doc)


# ------------------------------------------------------------------------------- CLI


def test_cli_export(tmp_path):
    r = CliRunner().invoke(main, ["export", str(ROOT / "maps" / "fig7.yaml"), "--format",
                                  "casadi", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    g = ca.Function.load(str(tmp_path / "polyplan_controller.casadi"))
    d = design(str(ROOT / "maps" / "fig7.yaml"))
    assert np.array_equal(np.array(g([10.0, 40.0])[0]).ravel(), d.controller([10.0, 40.0]))
    bad = ROOT / "maps" / "infeasible" / "fig2-too-fast.yaml"
    r = CliRunner().invoke(main, ["export", str(bad), "--format", "c", "--out",
                                  str(tmp_path / "no")])
    assert r.exit_code == 1 and not (tmp_path / "no").exists()
    assert r.stderr.count("\n") == 1 and "cells fail; first: cell 0" in r.stderr
    r = CliRunner().invoke(main, ["export", str(bad), "--format", "c", "--out",
                                  str(tmp_path / "yes"), "--allow-infeasible"])
    assert r.exit_code == 0 and (tmp_path / "yes" / "polyplan_controller.c").is_file()
    r = CliRunner().invoke(main, ["export", str(ROOT / "maps" / "fig7.yaml"), "--format",
                                  "c", "--out", str(tmp_path), "--name", "1bad"])
    assert r.exit_code == 2 and "not a C identifier" in r.stderr


def _header(path) -> list[str]:
    text = path.read_text(encoding="utf-8")
    assert text.startswith("/* polyplan_controller: the switched feedback law")
    return text[:text.index("*/")].splitlines()


def test_c_export_states_its_provenance(tmp_path):
    """Every C file starts with where the law comes from: the map and its file's hash, the
    design's inputs hash (the one refine/manifest.json records), the design, the gains,
    whether it is certified, polyplan's version."""
    import hashlib

    from polyplan.pipeline import run

    path = ROOT / "maps" / "fig2.yaml"
    d = design(str(path))
    files = d.export(tmp_path / "c", format="c")
    heads = [_header(f) for f in files]
    assert heads[0] == heads[1] == heads[2]
    head = "\n".join(heads[0])
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert f"map:        fig2 (file {path}, sha256 {digest})" in head
    assert "design:     margin, order 1, 18 cells" in head
    assert "gains:      K_h = [1.0], K_V = [0.02]" in head
    assert "certified:  yes" in head
    assert f"polyplan:   {polyplan.__version__} (casadi {ca.__version__})" in head
    run(d.map.config, out=tmp_path / "art", until="refine")
    manifest = json.loads((tmp_path / "art" / "fig2" / "refine" / "manifest.json").read_text())
    assert f"inputs:     sha256 {manifest['input_hash']} " in head
    # an uncertified export says so, with the first failure
    bad = polyplan.synthesize(ROOT / "maps" / "infeasible" / "fig2-too-fast.yaml")
    head = "\n".join(_header(bad.export(tmp_path / "bad", format="c",
                                        allow_uncertified=True)[0]))
    assert "certified:  NO: 16 of 17 cells fail, exported anyway" in head
    assert "first: cell 0: CLF decrease fails" in head


def test_provenance_comment_cannot_end_early():
    from polyplan.export import provenance_comment

    text = provenance_comment("f", ["map: x (file a*/b\n\u00e9.yaml)"])
    assert text.count("*/") == 1 and text.endswith(" */\n")
    assert all(" " <= ch <= "~" or ch == "\n" for ch in text)
