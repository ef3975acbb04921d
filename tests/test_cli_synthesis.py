"""synthesize and check through the CLI: artifacts, pole checks, infeasible cells, solver
and formulation options."""

import json
import textwrap
from pathlib import Path

import pytest
from click.testing import CliRunner

from polyplan.cli import main

ROOT = Path(__file__).resolve().parents[1]
FIG2 = ROOT / "maps" / "fig2.yaml"
TOO_FAST = ROOT / "maps" / "infeasible" / "fig2-too-fast.yaml"

SQUARE = """
name: sq
environment:
  boundary: [[0, 0], [30, 0], [30, 30], [0, 30]]
objective: {kind: stabilize, goal: [25, 25]}
gains: {K_h: [1.0], K_V: [0.02]}
"""


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _write(tmp_path, text):
    p = tmp_path / "m.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def test_synthesize_writes_the_contract_and_check_certifies(tmp_path):
    r = _run("run", FIG2, "--out", tmp_path, "-v")
    assert r.exit_code == 0, r.output
    assert "| cell | mode | status | objective |" in r.stdout  # the summary table (-v)
    data = json.loads((tmp_path / "fig2" / "synthesize" / "controllers.json").read_text())
    for key in ("map", "order", "dimension", "gains", "input_set", "velocity_set", "cells"):
        assert key in data
    cell_keys = {"id", "vertices", "A", "b", "landmarks", "mode", "exit_face", "goal_vertex",
                 "next_cell", "n", "v0", "barrier_faces", "status", "k", "slacks", "objective"}
    for c in data["cells"]:
        assert cell_keys <= set(c)
        assert set(c["slacks"]) == {"beta", "S_l", "S_b", "S_w"}
    assert (tmp_path / "fig2" / "synthesize" / "summary.md").read_text().startswith("# Synthesis")
    chk = json.loads((tmp_path / "fig2" / "check" / "check.json").read_text())
    assert chk["all_certified"] and chk["certified_cells"] == len(data["cells"])
    assert chk["gain_poles"]["K_V"] == [[-0.02, 0.0]]


@pytest.mark.parametrize("gains, name, pole", [
    ("{K_h: [1.0], K_V: [-0.02]}", "K_V", "0.02"),
    ("{K_h: [0.0], K_V: [0.02]}", "K_h", "0"),
])
def test_unstable_gains_stop_before_any_lp(tmp_path, gains, name, pole):
    p = _write(tmp_path, SQUARE.replace("{K_h: [1.0], K_V: [0.02]}", gains))
    r = _run("synthesize", p, "--out", tmp_path / "a")
    assert r.exit_code == 2
    err = r.stderr.strip()
    assert f"gains.{name}: the transversal dynamics" in err and f"poles [{pole}]" in err, err
    assert not (tmp_path / "a" / "sq" / "synthesize").exists()


def test_unstable_second_order_gain_lists_both_poles(tmp_path):
    text = SQUARE.replace("gains: {K_h: [1.0], K_V: [0.02]}",
                          "dynamics: {order: 2, velocity_bound: 1.0}\n"
                          "gains: {K_h: [0.1, -0.5], K_V: [0.01, 0.5], K_vel: [1.0]}")
    r = _run("synthesize", _write(tmp_path, text), "--out", tmp_path / "a")
    assert r.exit_code == 2
    assert "gains.K_h" in r.stderr and "poles [" in r.stderr and "," in r.stderr


def test_infeasible_map_exits_1_with_diagnostics_unless_allowed(tmp_path):
    r = _run("synthesize", TOO_FAST, "--out", tmp_path)
    assert r.exit_code == 1
    err = r.stderr.strip()
    assert "\n" not in err
    assert "cells are infeasible" in err and "CLF decrease fails by" in err
    assert "lower K_V" in err and "--allow-infeasible" in err
    # the artifacts that explain it are written
    data = json.loads((tmp_path / "fig2-too-fast" / "synthesize" / "controllers.json").read_text())
    # (every exit cell: the goal region's law, u = (1^T k) (g - x), needs no speed K_V V)
    assert all(c["status"] == "infeasible" and c["violations"] for c in data["cells"]
               if c["mode"] == "exit")
    # a second run (cached) fails the same way
    r = _run("synthesize", TOO_FAST, "--out", tmp_path)
    assert r.exit_code == 1 and "[synthesize] skipped" in r.stdout
    r = _run("synthesize", TOO_FAST, "--out", tmp_path, "--allow-infeasible")
    assert r.exit_code == 0
    r = _run("run", TOO_FAST, "--out", tmp_path, "--allow-infeasible", "--until", "check")
    assert r.exit_code == 0
    assert "no (infeasible)" in (tmp_path / "fig2-too-fast" / "check" / "summary.md").read_text()
    # simulating the uncertified design shows that it is unsafe: that still fails
    r = _run("run", TOO_FAST, "--out", tmp_path, "--allow-infeasible")
    assert r.exit_code == 1 and "trajectories fail" in r.stderr


def test_uncertified_cell_fails_the_check_stage(tmp_path):
    # fig7 with the paper's design (equal weights): one cycle cell trades all of its progress
    # for barrier slack; the margin design (the default) does not (tests/test_margins.py)
    text = (ROOT / "maps" / "fig7.yaml").read_text() + "synthesis: {design: paper}\n"
    p = tmp_path / "fig7.yaml"
    p.write_text(text + "decomposition: {refine: false}\n")
    r = _run("run", p, "--out", tmp_path / "a")
    assert r.exit_code == 1
    assert "not certified" in r.stderr and "no strict margin" in r.stderr
    chk = json.loads((tmp_path / "a" / "fig7" / "check" / "check.json").read_text())
    assert not chk["all_certified"]
    # with refinement (the default) the failing cell is split and the design certifies;
    # the first decomposition's check still records the failure
    p.write_text(text)
    r = _run("run", p, "--out", tmp_path / "b", "--until", "refine")
    assert r.exit_code == 0, r.output
    chk = json.loads((tmp_path / "b" / "fig7" / "check" / "check.json").read_text())
    ref = json.loads((tmp_path / "b" / "fig7" / "refine" / "refinement.json").read_text())
    final = json.loads((tmp_path / "b" / "fig7" / "refine" / "check.json").read_text())
    assert not chk["all_certified"] and final["all_certified"]
    assert ref["rounds"] >= 1 and ref["cells_after"] > ref["cells_before"]
    assert any(s["kind"] == "cut" and "no strict margin" in s["reason"] for s in ref["splits"])


def test_solver_and_formulation_options_give_the_same_gains(tmp_path):
    out = {}
    for opts in ([], ["--solver", "clp"], ["--formulation", "vertex"]):
        d = tmp_path / "_".join(opts or ["default"])
        r = _run("synthesize", FIG2, "--out", d, *opts)
        assert r.exit_code == 0, r.output
        data = json.loads((d / "fig2" / "synthesize" / "controllers.json").read_text())
        out[tuple(opts)] = data
        if opts:
            assert data["solver" if opts[0] == "--solver" else "formulation"] == opts[1]
    ref = out[()]
    for data in out.values():
        for a, b in zip(ref["cells"], data["cells"], strict=True):
            assert a["k"] == pytest.approx(b["k"], abs=1e-7)
            assert a["objective"] == pytest.approx(b["objective"], rel=1e-7)


def test_unknown_solver_is_a_one_line_error(tmp_path):
    r = _run("synthesize", FIG2, "--out", tmp_path, "--solver", "nosuchsolver")
    assert r.exit_code == 2
    assert "synthesis.solver: unsupported solver 'nosuchsolver' (polyplan supports: highs, clp)" \
        in r.stderr
    assert not (tmp_path / "fig2").exists()  # rejected before any stage ran
