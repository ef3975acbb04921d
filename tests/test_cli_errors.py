"""Every bad input gets its own one-line message naming the place, and exit code 2 —
never a traceback, never an artifact."""

import textwrap

import pytest
from click.testing import CliRunner

from polyplan.cli import main

GOOD = """
name: t
environment:
  boundary: [[0, 0], [100, 0], [100, 60], [0, 60]]
  holes:
    - {name: pillar, vertices: [[40, 20], [60, 20], [60, 40], [40, 40]]}
objective: {kind: stabilize, goal: [90, 30]}
gains: {K_h: [1.0], K_V: [0.02]}
"""


def _write(tmp_path, text, name="m.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def _run(args):
    return CliRunner().invoke(main, args)


def test_good_map_validates(tmp_path):
    r = _run(["validate", str(_write(tmp_path, GOOD))])
    assert r.exit_code == 0, r.output
    assert "ok" in r.stdout and "1 hole(s)" in r.stdout


CASES = {
    "self-intersecting boundary": (
        GOOD.replace("[[0, 0], [100, 0], [100, 60], [0, 60]]",
                     "[[0, 0], [100, 60], [100, 0], [0, 60]]"),
        "environment.boundary: the ring intersects itself at (50, 30)"),
    "hole outside the boundary": (
        GOOD.replace("[[40, 20], [60, 20], [60, 40], [40, 40]]",
                     "[[140, 20], [160, 20], [160, 40], [140, 40]]"),
        "environment.holes[0] (pillar): hole 'pillar' lies outside the boundary"),
    "hole overlapping the boundary": (
        GOOD.replace("[[40, 20], [60, 20], [60, 40], [40, 40]]",
                     "[[90, 20], [110, 20], [110, 40], [90, 40]]"),
        "environment.holes[0] (pillar): hole 'pillar' crosses the boundary"),
    "overlapping holes": (
        GOOD.replace("objective:", "    - {name: desk, vertices: [[50, 30], [70, 30], [70, 50], "
                     "[50, 50]]}\nobjective:"),
        "environment.holes[1] (desk): hole 'desk' overlaps hole 'pillar' (overlap area 100"),
    "hole inside a hole": (
        GOOD.replace("objective:", "    - {name: cup, vertices: [[45, 25], [55, 25], [55, 35]]}"
                     "\nobjective:"),
        "environment.holes[1] (cup): hole 'cup' lies inside hole 'pillar'"),
    "holes sharing an edge": (
        GOOD.replace("objective:", "    - {name: desk, vertices: [[60, 20], [70, 20], [70, 40], "
                     "[60, 40]]}\nobjective:"),
        "environment.holes[1] (desk): hole 'desk' shares an edge with hole 'pillar'"),
    "fewer than three vertices": (
        GOOD.replace("[[40, 20], [60, 20], [60, 40], [40, 40]]", "[[40, 20], [60, 20]]"),
        "environment.holes[0] (pillar): needs at least 3 vertices, got 2"),
    "collinear ring": (
        GOOD.replace("[[40, 20], [60, 20], [60, 40], [40, 40]]", "[[40, 20], [50, 20], [60, 20]]"),
        "environment.holes[0] (pillar): all vertices are collinear"),
    "goal outside the free space": (
        GOOD.replace("goal: [90, 30]", "goal: [120, 4]"),
        "objective.goal: point (120, 4) is outside the free space"),
    "goal inside a hole": (
        GOOD.replace("goal: [90, 30]", "goal: [50, 30]"),
        "objective.goal: point (50, 30) is inside hole 'pillar'"),
    "unknown key": (
        GOOD.replace("boundary:", "bondary:"),
        "environment: unknown key 'bondary' (allowed: boundary, holes, geometry, occupancy, simplify, "
        "min_obstacle_area); "
        "did you mean 'boundary'?"),
    "unknown top-level key": (
        GOOD + "solverr: highs\n", "(top level): unknown key 'solverr'"),
    "wrong type": (
        GOOD.replace("K_h: [1.0]", "K_h: fast"),
        "gains.K_h: expected a list of numbers, got 'fast'"),
    "wrong type in a point": (
        GOOD.replace("[100, 60]", "[100, sixty]"),
        "environment.boundary[2]: expected a number, got 'sixty'"),
    "point with three numbers": (
        GOOD.replace("[100, 60]", "[100, 60, 1]"),
        "environment.boundary[2]: a point is [x, y], got [100, 60, 1]"),
    "patrol around a hole that does not exist": (
        GOOD.replace("{kind: stabilize, goal: [90, 30]}", "{kind: patrol, around: pilar}"),
        "objective.around: no hole named 'pilar' (holes: pillar)"),
    "patrol without a target": (
        GOOD.replace("{kind: stabilize, goal: [90, 30]}", "{kind: patrol}"),
        "objective: kind 'patrol' needs exactly one of"),
    "unknown objective kind": (
        GOOD.replace("kind: stabilize", "kind: hover"),
        "objective.kind: must be 'stabilize' or 'patrol' (got 'hover')"),
    "missing gains": (
        GOOD.replace("gains: {K_h: [1.0], K_V: [0.02]}\n", ""),
        "gains: missing required key"),
    "wrong number of gains": (
        GOOD.replace("K_V: [0.02]", "K_V: [0.02, 1]"),
        "gains.K_V: order 1 needs 1 value(s), got 2"),
    "order 2 without velocity bound": (
        GOOD + "dynamics: {order: 2}\n", "dynamics: order 2 needs 'velocity_bound'"),
    "negative bound": (
        GOOD + "dynamics: {input_bound: -1}\n", "dynamics.input_bound: must be positive"),
    "boolean as number": (
        GOOD.replace("goal: [90, 30]", "goal: [true, 30]"),
        "objective.goal: expected a number, got True"),
    "start inside a hole": (
        GOOD + "simulation: {starts: [[50, 30]]}\n",
        "simulation.starts[0]: point (50, 30) is inside hole 'pillar'"),
    "duplicate key": (
        GOOD + "name: u\n", "name: line 9: key 'name' appears twice"),
    "yaml syntax": (
        GOOD.replace("gains: {K_h: [1.0], K_V: [0.02]}", "gains: {K_h: [1.0], K_V: [0.02]"),
        "YAML syntax error"),
    "bad name": (GOOD.replace("name: t", "name: a/b"), "name: must be 1 to 100 letters, digits"),
    "free space cut in two": (
        GOOD.replace("[[40, 20], [60, 20], [60, 40], [40, 40]]",
                     "[[40, 0], [60, 30], [40, 60], [30, 30]]"),
        "environment: the holes cut the free space into separate pieces"),
    "deformation of an unknown vertex": (
        GOOD + "deformations: [{name: m, move: [{from: [55, 1], to: [56, 2]}]}]\n",
        "deformations[0] (m).move[0].from: no vertex at (55, 1) (nearest: (60, 20), 19.6 away)"),
    "deformation of an unknown hole": (
        GOOD + "deformations: [{name: h, hole: desk, scale: 2}]\n",
        "deformations[0] (h).hole: no hole named 'desk' (holes: pillar)"),
    "deformation with two kinds": (
        GOOD + "deformations: [{name: x, stretch: [1, 2], jitter: 0.5}]\n",
        "deformations[0]: give exactly one of move, hole, stretch, affine, jitter (got stretch, jitter)"),
    "deformation hole without an operation": (
        GOOD + "deformations: [{name: x, hole: pillar}]\n",
        "deformations[0]: 'hole' needs exactly one of scale, rotate_deg, translate"),
    "singular affine deformation": (
        GOOD + "deformations: [{name: x, affine: [[1, 2], [2, 4]]}]\n",
        "deformations[0]: the affine matrix is singular"),
    "duplicate deformation names": (
        GOOD + "deformations: [{name: x, stretch: [1, 2]}, {name: x, stretch: [2, 1]}]\n",
        "deformations: deformation names must be unique; repeated: x"),
    "method cells without cells": (
        GOOD + "decomposition: {method: cells}\n",
        "decomposition: method 'cells' needs 'cells: [[[x, y], ...], ...]'"),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("command", ["validate", "run"])
def test_bad_input_one_line_exit_2(tmp_path, case, command):
    text, expected = CASES[case]
    path = _write(tmp_path, text)
    out = tmp_path / "artifacts"
    args = [command, str(path)] + (["--out", str(out)] if command == "run" else [])
    r = _run(args)
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    err = r.stderr.strip()
    assert "\n" not in err, err
    assert "Traceback" not in r.output
    assert err.startswith(f"error: {path}: "), err
    assert expected in err, err
    assert not out.exists(), "a rejected map must not write artifacts"


def test_missing_file(tmp_path):
    r = _run(["validate", str(tmp_path / "nope.yaml")])
    assert r.exit_code == 2 and r.stderr.strip() == f"error: {tmp_path / 'nope.yaml'}: file not found"


def test_geometry_file_geojson_and_wkt(tmp_path):
    import json

    feature = {"type": "Feature", "properties": {}, "geometry": {
        "type": "Polygon",
        "coordinates": [[[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]],
                        [[4, 4], [6, 4], [6, 6], [4, 6], [4, 4]]]}}
    (tmp_path / "f.geojson").write_text(json.dumps({"type": "FeatureCollection",
                                                    "features": [feature]}))
    (tmp_path / "f.wkt").write_text("POLYGON ((0 0, 10 0, 10 10, 0 10, 0 0), "
                                    "(4 4, 6 4, 6 6, 4 6, 4 4))")
    for geo in ("f.geojson", "f.wkt"):
        p = _write(tmp_path, f"""
            environment: {{geometry: {geo}}}
            objective: {{kind: patrol, around: hole0}}
            gains: {{K_h: [1.0], K_V: [0.02]}}
            """)
        r = _run(["validate", str(p)])
        assert r.exit_code == 0, r.output
        assert "1 hole(s)" in r.stdout
    p = _write(tmp_path, """
        environment: {geometry: missing.geojson}
        objective: {kind: stabilize, goal: [1, 1]}
        gains: {K_h: [1.0], K_V: [0.02]}
        """)
    r = _run(["validate", str(p)])
    assert r.exit_code == 2 and "environment.geometry: file 'missing.geojson' not found" in r.stderr


def test_patrol_with_no_possible_cycle_is_exit_2(tmp_path):
    p = _write(tmp_path, GOOD.replace("[[40, 20], [60, 20], [60, 40], [40, 40]]",
                                      "[[40, 0], [60, 30], [40, 40]]").replace(
        "{kind: stabilize, goal: [90, 30]}", "{kind: patrol, around: pillar}"))
    r = _run(["run", str(p), "--out", str(tmp_path / "a")])
    assert r.exit_code == 2
    assert "objective.around: no simple cycle of cells winds around hole 'pillar'" in r.stderr


def test_unknown_stage_in_pipeline_file(tmp_path):
    p = _write(tmp_path, GOOD)
    pipe = _write(tmp_path, "stages: [decompose, plann]\n", "pipe.yaml")
    r = _run(["run", str(p), "--pipeline", str(pipe), "--out", str(tmp_path / "a")])
    assert r.exit_code == 2
    assert "stages[1]: unknown stage 'plann'" in r.stderr
    r = _run(["run", str(p), "--until", "simulat", "--out", str(tmp_path / "a")])
    assert r.exit_code == 2 and "--until: unknown stage 'simulat'" in r.stderr
