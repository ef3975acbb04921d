"""The public API: maps from files, dicts and shapely; designs, failures, evaluation and
simulation through the pipeline's own stage functions."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from design_cache import ROOT, design
from shapely.geometry import Polygon

import polyplan
from polyplan import pipeline
from polyplan.config import load_map as load_config

FIG2 = ROOT / "maps" / "fig2.yaml"
TOO_FAST = ROOT / "maps" / "infeasible" / "fig2-too-fast.yaml"


def test_public_names_are_reexported():
    for name in ("load_map", "synthesize", "Map", "Design", "Failure", "ConfigError",
                 "GeometryError", "DesignError", "GeometryWarning"):
        assert hasattr(polyplan, name), name
        assert name in dir(polyplan)
    with pytest.raises(AttributeError):
        polyplan.no_such_name  # noqa: B018
    # importing polyplan alone stays cheap (the CLI imports it): no casadi, no matplotlib
    code = "import sys, polyplan; print('casadi' in sys.modules, 'matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_design_of_a_map_file():
    m = polyplan.load_map(FIG2)
    assert repr(m) == ("Map('fig2': 22 boundary vertices, 0 hole(s), order 1, stabilize at "
                       "(85, 45))")
    d = polyplan.synthesize(m)
    assert d.certified and d.failures == []
    assert repr(d) == "Design('fig2': order 1, 18 cells, certified)"
    assert d.require_certified() is d
    x = [10.0, 45.0]
    c = d.cell_of(x)
    assert isinstance(c, int) and d.cell_of([-50.0, 0.0]) is None
    u = d.controller(x)
    assert u.shape == (2,)
    k = d.controllers.cells[c].gains["k"]
    lm = d.controllers.cells[c].spec.landmarks
    assert np.allclose(u, (k[:, None] * (lm - x)).sum(axis=0), rtol=1e-14)
    assert np.all(d.controller([-50.0, 0.0]) == 0)
    U = d.controller(np.array([x, [30.0, 40.0]]))
    assert U.shape == (2, 2) and np.array_equal(U[0], u)
    assert list(d.cell_of(np.array([x, [-50.0, 0.0]]))) == [c, -1]
    with pytest.raises(ValueError, match="first order"):
        d.controller(x, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"shape \(2,\) or \(N, 2\)"):
        d.controller([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"shape \(2,\) or \(N, 2\)"):
        d.cell_of([[1.0, 2.0, 3.0]])


def test_api_runs_the_pipeline_stage_functions(monkeypatch):
    """One code path: synthesize calls the registered stage compute functions and gets the
    same values as pipeline.compute."""
    calls = []
    for name in ("decompose", "plan", "synthesize", "check", "refine"):
        stage = pipeline.STAGES[name]

        def wrapped(cfg, up, ctx, _f=stage.compute, _n=name):
            calls.append(_n)
            return _f(cfg, up, ctx)
        monkeypatch.setitem(pipeline.STAGES, name, dataclasses.replace(stage, compute=wrapped))
    d = polyplan.synthesize(FIG2)
    assert calls == ["decompose", "plan", "synthesize", "check", "refine"]
    ref = pipeline.compute(load_config(FIG2), "synthesize")["synthesize"]
    for a, b in zip(d.controllers.cells, ref.cells, strict=True):
        assert np.array_equal(a.gains["k"], b.gains["k"])


def test_simulate_has_the_stage_metrics():
    cfg = load_config(FIG2)
    stage = pipeline.compute(cfg, "simulate")["simulate"]
    d = design(str(FIG2))
    for start, run in zip(cfg.spec.simulation.starts, stage.runs, strict=False):
        mine = d.simulate(start)
        assert mine.metrics == run.metrics
        assert np.array_equal(mine.z, run.z)
    r = d.simulate([10.0, 45.0])
    assert r.trajectory.status == "arrived" and "\n" not in repr(r) and len(repr(r)) < 200
    with pytest.raises(polyplan.GeometryError, match=r"simulate: point \(-50, 0\) is outside"):
        d.simulate([-50.0, 0.0])


def test_second_order_needs_the_velocity():
    d = design(str(ROOT / "maps" / "fig2-order2.yaml"))
    with pytest.raises(ValueError, match=r"controller\(x, v\)"):
        d.controller([10.0, 45.0])
    u0 = d.controller([10.0, 45.0], [0.0, 0.0])
    u1 = d.controller([10.0, 45.0], [0.5, 0.0])
    K2 = d.controllers.cells[d.cell_of([10.0, 45.0])].gains["K2"]
    assert np.allclose(u1 - u0, K2 @ [0.5, 0.0], rtol=1e-12, atol=1e-15)
    assert d.certified  # the handoff design (FORMULATION 5b)
    f = d.to_casadi()
    assert f.name_in() == ["x", "v"] and f.name_out() == ["u", "cell"]
    r = d.simulate([10.0, 45.0], [0.0, 0.0])
    assert r.trajectory.status == "arrived"


def test_failed_design_is_typed_and_never_silent(tmp_path):
    d = polyplan.synthesize(TOO_FAST)
    assert not d.certified
    assert len(d.failures) == 16 and all(isinstance(f, polyplan.Failure) for f in d.failures)
    assert {f.kind for f in d.failures} == {"infeasible"}
    assert d.failures[0].cell == 0 and "CLF decrease fails" in str(d.failures[0])
    assert repr(d) == ("Design('fig2-too-fast': order 1, 17 cells, NOT certified: 16 failure(s), "
                       "see .failures)")
    with pytest.raises(polyplan.DesignError, match="16 of 17 cells fail; first: cell 0") as e:
        d.require_certified()
    assert e.value.exit_code == 1
    with pytest.raises(polyplan.DesignError, match="allow_uncertified"):
        d.to_casadi()
    with pytest.raises(polyplan.DesignError):
        d.export(tmp_path / "x", format="c")
    assert not (tmp_path / "x").exists()
    assert d.to_casadi(allow_uncertified=True).name() == "polyplan_controller"


def test_failed_certificate_is_a_failure():
    """Gains that pass the LP but fail the independent vertex check are reported with
    kind 'certificate' (tampered gain of one cell)."""
    d = design(str(FIG2))
    ctrl = dataclasses.replace(d.controllers, cells=list(d.controllers.cells))
    cell = ctrl.cells[2]
    ctrl.cells[2] = dataclasses.replace(cell, gains={"k": cell.gains["k"] * 40.0})
    from polyplan.certify import check_controllers

    bad = polyplan.Design(d.map, d.decomposition, d.plan, ctrl, check_controllers(ctrl))
    assert not bad.certified
    assert [(f.kind, f.cell) for f in bad.failures] == [("certificate", 2)]


def test_map_from_dict_and_errors():
    data = {"environment": {"boundary": [[0, 0], [10, 0], [10, 10], [0, 10]],
                            "holes": [{"name": "box", "vertices": [[4, 4], [6, 4], [6, 6], [4, 6]]}]},
            "objective": {"kind": "stabilize", "goal": (9, 9)},
            "gains": {"K_h": [1.0], "K_V": [0.02]}}
    m = polyplan.Map.from_dict(data)
    assert m.name == "map" and m.order == 1 and m.config.environment.holes[0].name == "box"
    assert polyplan.synthesize(m).certified
    bad = dict(data, objective={"kind": "stabilize", "goal": [5, 5]})
    with pytest.raises(polyplan.GeometryError) as e:
        polyplan.Map.from_dict(bad)
    assert str(e.value) == "<dict>: objective.goal: point (5, 5) is inside hole 'box'"
    with pytest.raises(polyplan.ConfigError, match=r"^<dict>: gains: unknown key 'K_x'"):
        polyplan.Map.from_dict(dict(data, gains={"K_h": [1.0], "K_V": [0.02], "K_x": 1}))
    with pytest.raises(polyplan.ConfigError, match="a map is a mapping"):
        polyplan.Map.from_dict([1, 2])  # type: ignore[arg-type]


def test_map_from_shapely():
    room = Polygon([(0, 0), (10, 0), (10, 10), (0, 10)], [[(4, 4), (6, 4), (6, 6), (4, 6)]])
    m = polyplan.Map.from_shapely(room, objective={"kind": "patrol", "around": "pillar"},
                                  gains={"K_h": [1.0], "K_V": [0.02]}, hole_names=["pillar"],
                                  name="square")
    assert repr(m) == "Map('square': 4 boundary vertices, 1 hole(s), order 1, patrol ccw around 'pillar')"
    assert m.polygon.equals(room)
    d = polyplan.synthesize(m)
    assert d.certified and d.plan.cycle is not None
    room3 = Polygon([(0, 0, 1), (10, 0, 1), (10, 10, 2), (0, 10, 2)])
    with pytest.warns(polyplan.GeometryWarning, match="z coordinates dropped"):
        m3 = polyplan.Map.from_shapely(room3, objective={"kind": "stabilize", "goal": [9, 9]},
                                       gains={"K_h": [1.0], "K_V": [0.02]})
    assert m3.config.environment.boundary.shape[1] == 2
    with pytest.raises(polyplan.ConfigError, match=r"hole_names: 2 hole name\(s\) for 1 hole\(s\)"):
        polyplan.Map.from_shapely(room, objective={"kind": "stabilize", "goal": [9, 9]},
                                  gains={"K_h": [1.0], "K_V": [0.02]}, hole_names=["a", "b"])
    with pytest.raises(polyplan.GeometryError, match="expected a shapely Polygon"):
        polyplan.Map.from_shapely(room.exterior, objective={}, gains={})


def _doc_blocks(path):
    import re

    text = path.read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def _checked(source: str) -> str:
    """``print(E)  # X`` lines become checks that ``str(E)`` is ``X`` (``...`` in X matches
    anything), so the outputs shown in the docs are the real ones."""
    import re

    out = []
    for line in source.splitlines():
        m = re.match(r"^(\s*)print\((.+)\)\s+# (.+)$", line)
        out.append(f"{m.group(1)}_check({m.group(2)}, {m.group(3)!r})" if m else line)
    return "\n".join(out)


def _check(value, expected: str) -> None:
    import re

    pattern = ".*".join(re.escape(part) for part in expected.split("..."))
    assert re.fullmatch(pattern, str(value), flags=re.S), (str(value), expected)


def test_docs_api_examples(tmp_path, monkeypatch):
    """Every python block of docs/api.md runs, in order, in one namespace, and every
    output it shows in a comment is the real one."""
    import shutil
    import warnings

    blocks = _doc_blocks(ROOT / "docs" / "api.md")
    assert len(blocks) >= 8
    shutil.copytree(ROOT / "maps", tmp_path / "maps")
    monkeypatch.chdir(tmp_path)
    ns = {"_check": _check}
    checks = sum(_checked(b).count("_check(") for b in blocks)
    assert checks >= 7  # the outputs the page shows are compared

    del ns, warnings
    # in a fresh interpreter, as a user runs them (they write files and import modules;
    # nothing of theirs stays in the test process)
    script = ("import sys, warnings\n"
              f"sys.path.insert(0, {str(ROOT / 'tests')!r})\n"
              "from test_api import ROOT, _check, _checked, _doc_blocks\n"
              "ns = {'_check': _check}\n"
              "for i, block in enumerate(_doc_blocks(ROOT / 'docs' / 'api.md')):\n"
              "    with warnings.catch_warnings():\n"
              "        warnings.simplefilter('error')  # the examples must not warn\n"
              "        exec(compile(_checked(block), f'docs/api.md block {i}', 'exec'), ns)\n")
    r = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert (tmp_path / "out" / "polyplan_controller.c").is_file()
    assert (tmp_path / "out" / "polyplan_controller.casadi").is_file()


def test_the_package_namespace_holds_only_public_names():
    """No helper of the package's own code (``TYPE_CHECKING``, ``annotations``) in
    ``polyplan``'s namespace: its public names, ``__version__`` and (once imported) the
    submodules; ``dir()`` lists only the public names. In a fresh interpreter, and here."""
    import types

    code = ("import polyplan, types; print(sorted(k for k, v in vars(polyplan).items() "
            "if not k.startswith('_') and not isinstance(v, types.ModuleType))); "
            "print(dir(polyplan))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out[0] == "[]", out[0]
    assert out[1] == repr(sorted([*polyplan.__all__, "__version__"]))
    extra = [k for k, v in vars(polyplan).items()
             if not k.startswith("_") and not isinstance(v, types.ModuleType)]
    assert extra == [] and "TYPE_CHECKING" not in dir(polyplan)
    assert dir(polyplan) == sorted([*polyplan.__all__, "__version__"])


def test_result_objects_have_short_reprs():
    """One line each, whatever the map's size (repr(design.refinement) was 132 kB)."""
    d = design(str(FIG2))
    objects = {"map": d.map, "design": d, "plan": d.plan, "refinement": d.refinement,
               "law": d.law, "run": d.simulate([10.0, 45.0])}
    for what, obj in objects.items():
        text = repr(obj)
        assert "\n" not in text and len(text) < 200, (what, len(text), text[:300])
    assert repr(d.refinement) == "Refinement(0 round(s), 18 -> 18 cells, 0 split(s), certified)"
    assert repr(d.plan) == "Plan(stabilize: 18 cells, 1 goal cell(s))"
    assert repr(d.law).startswith("SwitchedLaw(order 1, 18 cells, tol ")
    bad = polyplan.synthesize(TOO_FAST)
    assert repr(bad.refinement).endswith("16 cell(s) not certified, stopped: disabled)")


def test_stage_value_reprs_are_short_too():
    d = design(str(FIG2))
    for obj in (d.decomposition, d.controllers, d.check):
        assert len(repr(obj)) < 200, (type(obj).__name__, len(repr(obj)))


def test_in_certified_set_first_order():
    d = design(str(FIG2))
    x = [10.0, 45.0]
    assert d.in_certified_set(x) == (d.cell_of(x),)
    assert d.in_certified_set([-50.0, 0.0]) == () and not d.in_certified_set([-50.0, 0.0])
    # a point on a shared face: both cells' sets hold it (the law picks one of them)
    dec = d.decomposition
    i, j, fi, _ = dec.adjacency[0]
    a, b = dec.cells[i][fi], dec.cells[i][(fi + 1) % len(dec.cells[i])]
    mid = 0.5 * (dec.vertices[a] + dec.vertices[b])
    assert d.in_certified_set(mid) == tuple(sorted((i, j)))
    assert d.cell_of(mid) in (i, j)
    with pytest.raises(ValueError, match="first order"):
        d.in_certified_set(x, [0.0, 0.0])
    with pytest.raises(ValueError, match="one position"):
        d.in_certified_set([[1.0, 2.0]])
    # a cell whose certificate fails certifies nothing
    ctrl = dataclasses.replace(d.controllers, cells=list(d.controllers.cells))
    c = d.cell_of(x)
    ctrl.cells[c] = dataclasses.replace(ctrl.cells[c], gains={"k": ctrl.cells[c].gains["k"] * 40})
    from polyplan.certify import check_controllers

    bad = polyplan.Design(d.map, d.decomposition, d.plan, ctrl, check_controllers(ctrl))
    assert c in {f.cell for f in bad.failures}
    assert bad.in_certified_set(x) == ()


def test_in_certified_set_second_order_is_the_set_E():
    d = design(str(ROOT / "maps" / "fig2-order2.yaml"))
    x = [10.0, 45.0]
    c = d.cell_of(x)
    E = d.controllers.cells[c].entry_set
    assert E is not None
    assert d.in_certified_set(x, [0.0, 0.0]) == (c,)
    assert E.margin(x, [0.0, 0.0])[0] >= 0
    # the fastest speed the set allows at x, in every direction of the box: just inside
    # holds, twice over does not
    r = float(E.safe_speed([x])[0])
    assert r > 0
    assert d.in_certified_set(x, [0.99 * r, 0.99 * r]) == (c,)
    far = [4 * r + 1, 4 * r + 1]
    assert E.margin(x, far)[0] < 0 and d.in_certified_set(x, far) == ()
    with pytest.raises(ValueError, match=r"in_certified_set\(x, v\)"):
        d.in_certified_set(x)
    # a state the set holds is one the exact simulation takes safely to the goal
    run = d.simulate(x, [0.99 * r, 0.99 * r])
    assert run.trajectory.status == "arrived"
    assert run.metrics.min_barrier >= -1e-9 * d.map.config.environment.scale  # round-off


def test_in_certified_set_skips_the_cells_of_a_failed_handoff():
    d = polyplan.synthesize(ROOT / "maps" / "uncertified" / "fig2-order2-paper.yaml")
    failed = {f.cell for f in d.failures}
    assert failed
    for cell in d.controllers.cells:
        P = cell.spec.vertices
        inside = d.in_certified_set(P.mean(axis=0), [0.0, 0.0])
        assert inside == (() if cell.spec.id in failed else (cell.spec.id,))


def test_in_certified_set_of_a_unicycle_pose_is_its_look_ahead_point():
    d = design(str(ROOT / "maps" / "unicycle-lab.yaml"))
    dyn = d.map.config.spec.dynamics
    start = d.map.config.spec.simulation.starts[0]
    p, _ = dyn.robot.start_point(start, dyn)
    assert d.in_certified_set(start) == d.in_certified_set(p) == (d.cell_of(p),)
