"""Stored-gain regression: every map resynthesizes to its golden controllers
(objectives relative 1e-7, gains absolute 1e-6), and the golden gains still certify on
today's decomposition. Regenerate with `make regen-gains` (see docs/regression.md)."""

import json

import pytest

from polyplan.config import load_map
from polyplan.regression import (
    compare,
    golden_json,
    golden_path,
    map_files,
    recertify,
    synthesize_map,
)

MAPS = map_files()


@pytest.mark.parametrize("path", MAPS, ids=[p.stem for p in MAPS])
def test_map_matches_its_golden_controllers(path):
    cfg = load_map(path)
    gp = golden_path(cfg.name)
    assert gp.is_file(), f"no golden for {cfg.name}: run `make regen-gains` and commit {gp}"
    golden = json.loads(gp.read_text())
    _, _, ctrl = synthesize_map(cfg)
    diffs = compare(golden, golden_json(ctrl))
    assert not diffs, f"{cfg.name} differs from {gp}:\n  " + "\n  ".join(diffs)
    failures = recertify(golden, ctrl)
    assert not failures, f"golden gains of {cfg.name} no longer certify:\n  " + "\n  ".join(failures)


def test_every_map_in_maps_certifies_every_cell():
    """Every map at the top of maps/ certifies; maps/infeasible/ and maps/uncertified/ do not."""
    from polyplan.certify import check_controllers
    from polyplan.regression import ROOT

    paths = sorted((ROOT / "maps").glob("*.yaml"))
    assert len(paths) >= 3
    for path in paths:
        cfg = load_map(path)
        _, _, ctrl = synthesize_map(cfg)
        rep = check_controllers(ctrl)
        assert not ctrl.infeasible, (path, [c.spec.id for c in ctrl.infeasible])
        assert not rep.failed, (path, [(c.cell, c.failures) for c in rep.failed])


def test_uncertified_second_order_maps_fail_their_handoff_and_really_crash():
    """maps/uncertified/: the paper's second-order design meets every row of FORMULATION 4b,
    but some states that leave a cell enter the next outside its certified set (5b). The
    check says so, and an exact simulation from the reported state crosses the barrier."""
    import numpy as np

    from polyplan.certify import check_controllers
    from polyplan.regression import ROOT
    from polyplan.simulate import cell_loop, simulate

    for path in sorted((ROOT / "maps" / "uncertified").glob("*.yaml")):
        cfg = load_map(path)
        _, _, ctrl = synthesize_map(cfg)
        rep = check_controllers(ctrl)
        assert rep.failed, path
        lines = [f for c in rep.failed for f in c.failures]
        assert all("handoff to cell" in f for f in lines), lines
        # the worst handoff is a real crash: start just inside the next cell from there
        worst = min((h for hs in rep.handoffs.values() for h in hs), key=lambda h: h.value)
        loops = [cell_loop(ctrl, c) for c in ctrl.cells]
        nxt = ctrl.cells[worst.next_cell].spec
        x = np.asarray(worst.x) + 1e-6 * (nxt.vertices.mean(axis=0) - worst.x)
        goal = cfg.objective.goal if cfg.objective.kind == "stabilize" else None
        tr = simulate(loops, worst.next_cell, np.r_[x, worst.v], goal=goal, arrival_tol=1e-3,
                      time_limit=1e4, scale=cfg.environment.scale)
        assert tr.status == "failed" and "crosses barrier face" in tr.message, tr.message


def test_compare_reports_cell_gain_old_and_new():
    cfg = load_map(MAPS[0])
    golden = json.loads(golden_path(cfg.name).read_text())
    changed = json.loads(json.dumps(golden))
    key = "k" if golden["order"] == 1 else "K2"
    if key == "k":
        changed["cells"][1]["k"][2] += 1e-3
    else:
        changed["cells"][1]["K2"][0][1] += 1e-3
    changed["cells"][0]["objective"] *= 1 + 1e-5
    diffs = compare(golden, changed)
    assert any(d.startswith("cell 1: ") and key in d and "->" in d for d in diffs), diffs
    assert any(d.startswith("cell 0: objective") for d in diffs), diffs


def test_recertify_catches_broken_golden_gains():
    cfg = load_map([p for p in MAPS if p.stem == "fig2"][0])
    golden = json.loads(golden_path(cfg.name).read_text())
    _, _, ctrl = synthesize_map(cfg)
    broken = json.loads(json.dumps(golden))
    broken["cells"][0]["k"] = [10.0 * v for v in broken["cells"][0]["k"]]
    failures = recertify(broken, ctrl)
    assert failures and failures[0].startswith("cell 0: ")
