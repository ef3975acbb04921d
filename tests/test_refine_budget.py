"""Refinement stops early and says why (issue 22): the ``depth`` stop before any round on a
hopeless gain, the ``stalled`` stop on an order-2 map whose K_V no cell size fixes, one
line per stop that names the map key to change; the words of a HiGHS failure without a
verdict; no stray library warning on order-2 maps with infeasible cells."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polyplan import refine as R
from polyplan.vocab import STOPPED

ROOT = Path(__file__).resolve().parents[1]

#: first order, K_V 1e6 on a 100-unit square: cells at most 1.4e-6 deep, 5.6e7 of them
HOPELESS = {
    "name": "hopeless",
    "environment": {"boundary": [[0, 0], [100, 0], [100, 100], [0, 100]]},
    "objective": {"kind": "stabilize", "goal": [90, 50]},
    "dynamics": {"input_bound": 1.0},
    "gains": {"K_h": [1.0], "K_V": [1.0e6]},
}

#: order 2, the corridor of docs/api.md with K_V too large: c1 = 5 needs c1 v_max <= u_max
#: and c1 <= 2 K_vel wherever the robot moves away from the exit at full speed
CORRIDOR = {
    "name": "corridor-fast",
    "environment": {"boundary": [[0, 0], [30, 0], [30, 8], [0, 8]]},
    "objective": {"kind": "stabilize", "goal": [29, 4]},
    "dynamics": {"order": 2, "input_bound": 1.0, "velocity_bound": 1.0},
    "gains": {"K_h": [0.06, 0.5], "K_V": [1.0, 5.0], "K_vel": [1.0]},
}


def _write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / f"{data['name']}.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _polyplan(*args, timeout=120):
    """The CLI as the user runs it, in a fresh process (this worktree's polyplan)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "polyplan.cli", *map(str, args)],
                       capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)
    return p, time.perf_counter() - t0


def _lines(p) -> list[str]:
    """stderr without the progress lines (a bar's or a heartbeat's, when a stage is slow)."""
    from polyplan.progress import is_progress_line

    return [ln for ln in p.stderr.splitlines() if not is_progress_line(ln)]


def test_a_hopeless_first_order_gain_stops_before_any_round(tmp_path):
    m = _write(tmp_path, HOPELESS)
    p, seconds = _polyplan("run", m, "--out", tmp_path / "o", "--until", "refine")
    assert p.returncode == 1, p.stderr
    assert seconds < 30
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and len(_lines(p)) == 1, p.stderr
    line = errors[0]
    assert "after 0 refinement round(s)" in line
    assert "refinement cannot certify the map: gains.K_V 1e+06 needs every cell at most " \
           "1.41e-06 deep" in line
    assert "decomposition.max_cells 100000" in line
    assert line.endswith("lower gains.K_V or raise dynamics.input_bound")
    ref = json.loads((tmp_path / "o" / "hopeless" / "refine" / "refinement.json").read_text())
    assert ref["stopped"] == "depth" and ref["rounds"] == 0 and ref["stop"] in line
    summary = (tmp_path / "o" / "hopeless" / "refine" / "summary.md").read_text()
    assert "No round ran: refinement cannot certify the map" in summary
    # skipped on a second run: the same line, read back from refinement.json
    q, _ = _polyplan("run", m, "--out", tmp_path / "o", "--until", "refine")
    assert q.returncode == 1 and _lines(q) == _lines(p)


def test_an_order2_gain_no_cell_size_fixes_stalls_with_the_depth_and_why(tmp_path):
    m = _write(tmp_path, CORRIDOR)
    p, seconds = _polyplan("run", m, "--out", tmp_path / "o", "--until", "refine")
    assert p.returncode == 1, p.stderr
    assert seconds < 30, seconds
    # nothing but polyplan's own error line (no library warning, no traceback)
    assert len(_lines(p)) == 1 and _lines(p)[0].startswith("error: corridor-fast: "), p.stderr
    line = _lines(p)[0]
    assert "refinement stalled after round" in line
    assert "cells must be at most 1.29 deep at rest" in line
    assert "gains.K_V[1] x dynamics.velocity_bound <= dynamics.input_bound (5 > 1)" in line
    assert "gains.K_V[1] <= 2 gains.K_vel (5 > 2)" in line
    assert "lower gains.K_V" in line
    ref = json.loads((tmp_path / "o" / "corridor-fast" / "refine" / "refinement.json")
                     .read_text())
    assert ref["stopped"] == "stalled" and ref["rounds"] <= 3


def test_no_masked_element_warning_on_an_order2_map_with_infeasible_cells(tmp_path):
    m = _write(tmp_path, CORRIDOR)
    p, _ = _polyplan("run", m, "--out", tmp_path / "o", "--until", "synthesize")
    assert p.returncode == 1
    assert "warning" not in p.stderr.lower() and "masked" not in p.stderr, p.stderr
    assert (tmp_path / "o" / "corridor-fast" / "synthesize" / "start_speed.png").is_file()


def test_value_maps_without_any_value_draw_without_warnings(recwarn):
    import io

    from polyplan import plots
    from polyplan.config import load_map
    from polyplan.geometry import decompose

    cfg = load_map(ROOT / "maps" / "fig2.yaml")
    dec = decompose(cfg.environment, "auto", goal=np.array([85.0, 45.0]))
    for vals in (np.full(len(dec.cells), np.nan), np.r_[np.nan, np.ones(len(dec.cells) - 1)]):
        fig = plots.value_map_figure(cfg.environment, dec, vals, "rho", "fig2")
        fig.savefig(io.BytesIO(), format="png")
    assert not [w for w in recwarn if "masked" in str(w.message)]


# the stop lines --------------------------------------------------------------------------

def test_every_stop_has_a_line_that_names_a_map_key():
    class Ref:  # what stop_line reads
        stop_reason = ""
        check = type("C", (), {"failed": [], "certificates": [], "statuses": []})()
        decomposition = type("D", (), {"cells": [0] * 7})()
        controllers = type("K", (), {"design": "paper"})()

    for word in STOPPED:
        if word in ("certified", "depth", "stalled", "solver"):
            continue  # certified: no line; the others carry their own (tests above)
        ref = Ref()
        ref.stopped = word
        line = R.stop_line(ref, max_rounds=8, min_cell_size=0.1, max_cells=100)
        assert "\n" not in line
        assert any(k in line for k in ("decomposition.", "gains.", "synthesis.")), (word, line)
    ref = Ref()
    ref.stopped = "certified"
    assert R.stop_line(ref) == ""


def test_the_stopped_words_are_the_vocabulary():
    import typing

    hints = typing.get_type_hints(R.Refinement)
    assert typing.get_args(hints["stopped"]) == STOPPED


# the depth budget is necessary, never a stop of a refinement that certifies --------------

@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(depth=st.floats(1.0, 30.0), seed=st.integers(0, 2**16))
def test_the_depth_budget_never_stops_a_refinement_that_certifies(depth, seed):
    """Random maps of the refinement benchmark with gains that need cells ``1/depth`` of
    the map deep: where refinement certifies, the budget (with the final cell count as
    max_cells) lets it through at the start."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from falsify import random_environment

    from polyplan.certify import check_controllers
    from polyplan.config import StabilizeObjective, load_map
    from polyplan.errors import PolyplanError
    from polyplan.geometry import decompose, triangulate
    from polyplan.planning import plan_stabilize
    from polyplan.synthesis.design import design

    rng = np.random.default_rng(seed)
    try:
        env = random_environment(rng)
    except PolyplanError:
        return
    verts, tris = triangulate(env)
    goal = verts[list(tris[int(rng.integers(len(tris)))])].mean(axis=0)
    u_max = env.scale / 100.0
    spec = load_map(ROOT / "maps" / "fig2.yaml").spec
    spec = spec.model_copy(update={
        "dynamics": spec.dynamics.model_copy(update={"input_bound": u_max}),
        "gains": spec.gains.model_copy(update={"K_V": (depth * u_max / env.scale,)})})
    dec = decompose(env, "auto", goal=goal, min_angle=5.0)
    plan = plan_stabilize(dec)
    ctrl = design("random", dec, plan, spec)
    rep = check_controllers(ctrl)
    ref = R.refine("random", env, StabilizeObjective(goal=tuple(goal)), spec, dec, plan, ctrl,
                   rep, max_rounds=4, min_cell_size=1e-3 * env.scale)
    assert ref.stopped != "depth"
    if ref.certified:
        final = len(ref.decomposition.cells)
        # with a budget that just allows the final design, the start is let through, and
        # the final design itself satisfies the bound it was held to
        assert R.depth_budget(ctrl, max(1, final // R.GROWTH)) is None
        for cell in ref.controllers.cells:
            s = cell.spec
            deepest = float(np.max(s.vertices @ s.n + s.v0))
            speed, _ = R.rest_speed(ref.controllers, s.n)
            assert deepest <= speed / float(ctrl.gains["K_V"][0]) * (1 + 1e-9)


def test_the_depth_budget_counts_cells_from_area_and_depth():
    """A 100 x 100 square, K_V 1e6, |u_i| <= 1: D = sqrt(2) 1e-6, and the square (one cell)
    needs at least 1e4 / (D 100 sqrt(2)) = 5e7 cells."""
    import polyplan
    from polyplan.pipeline import RunContext, compute

    m = polyplan.Map.from_dict(HOPELESS)
    ctrl = compute(m.config, "check", RunContext(allow_infeasible=True))["synthesize"]
    line = R.depth_budget(ctrl, 100_000)
    assert line is not None and "at most 1.41e-06 deep" in line
    assert R.depth_budget(ctrl, 10**8) is None  # 22 x 1e8 cells could hold them


# the words of a HiGHS failure without a verdict ------------------------------------------

def test_a_leaving_lp_that_highs_stops_on_does_not_say_failed_optimal(monkeypatch):
    """HiGHS stopped ("Dual simplex ratio test failed due to excessive dual values") on the
    LP over a cell's leaving states, and CasADi reported the previous call's "Optimal": the
    line says what happened and what to change."""
    from polyplan.errors import DesignError
    from polyplan.synthesis import entry
    from polyplan.synthesis.solve import ConicCache, SolveOutcome

    calls = []

    def solve(self, plugin, lp, *a, **k):
        calls.append(lp)
        return SolveOutcome(np.zeros(4), False, "Optimal", 0.0, 0.0)

    monkeypatch.setattr(ConicCache, "solve", solve)
    spec = type("Spec", (), {"id": 12, "n": np.array([1.0, 0.0]), "v0": 0.0})()
    G = np.eye(4)
    with pytest.raises(DesignError) as err:
        entry._leaving_max(spec, G, np.ones(4), np.array([[1.5e6, 2e5, 0.0, 0.0]]))
    msg = str(err.value)
    assert "(Optimal)" not in msg and "failed" not in msg
    assert "cell 12: HiGHS stopped without a solution" in msg
    assert "up to 1.5e+06" in msg and "decomposition.min_cell_size" in msg and "gains.K_V" in msg


def test_highs_reports_a_stale_status_on_that_lp():
    """The cause, on the LP of the reproduction (a carried wall grown to 1e6): HiGHS stops,
    and CasADi's status is the previous call's."""
    import dataclasses

    from polyplan.synthesis.robust import LinearProgram
    from polyplan.synthesis.solve import ConicCache

    A = np.array([
        [0.5201010752206462, 0.8541047193139304, 0, 0],
        [-0.9170267536693351, -0.39882569257092854, 0, 0],
        [0.7914231593931159, -0.6112686666075882, 0, 0],
        [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, -1, 0], [0, 0, 0, -1],
        [0.15603032256619387, 0.25623141579417913, 0.5201010752206462, 0.8541047193139304],
        [-0.27510802610080054, -0.11964770777127857, -0.9170267536693351, -0.39882569257092854],
        [0, 0, -0.7914231593931159, 0.6112686666075882],
        [-0.7914231593931159, 0.6112686666075882, 0, 0]])
    uba = np.array([10.184054849962019, -17.55390916688301, 15.149580093454684, 1, 1, 1, 1,
                    3.055216454988606, -5.266172750064904, 0, -15.149580093454684])
    lba = np.full(11, -np.inf)
    lba[-1] = -15.149580093454684
    free = np.full(4, np.inf)
    cost = np.array([-1072104.2902205826, -1017240.7420894739, 0.0, 0.0])
    lp = LinearProgram(A, lba, uba, -free, free, cost, 4, np.ones(A.shape, dtype=bool))
    cache = ConicCache()
    with cache.quiet():
        good = cache.solve("highs", dataclasses.replace(lp, cost=cost * 1e-6))
        bad = cache.solve("highs", lp)
    assert good.ok
    if bad.ok:
        pytest.skip("this HiGHS solves the LP (the message stays right either way)")
    assert bad.status in ("Optimal", "Not Set")  # the previous call's, or HiGHS's own
