"""The robot radius (issue 11): the free space of the robot's centre is the map shrunk by
the radius with mitred corners; trajectories keep the radius from everything drawn."""

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon

from polyplan.cli import main
from polyplan.config import load_map
from polyplan.errors import GeometryError
from polyplan.geometry.robot import clearance, inflate
from polyplan.pipeline import compute

ROOT = Path(__file__).resolve().parents[1]
FIG7 = (ROOT / "maps" / "fig7.yaml").read_text()
FIG2 = (ROOT / "maps" / "fig2.yaml").read_text()


def _with_radius(tmp_path, text, r, name):
    text = text.replace("dynamics: {order: 1, input_bound: 1.0}",
                        f"dynamics: {{order: 1, input_bound: 1.0}}\nrobot: {{radius: {r}}}")
    text = text.replace("\nname: fig7\n", f"\nname: {name}\n").replace("\nname: fig2\n",
                                                                       f"\nname: {name}\n")
    text = text.split("\ndeformations:")[0] + "\n"  # their vertices are the drawn map's
    p = tmp_path / f"{name}.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("r", [1.0, 3.0])
def test_trajectories_keep_the_radius_from_every_original_obstacle(tmp_path, r):
    cfg = load_map(_with_radius(tmp_path, FIG7, r, "fig7-robot"))
    env = cfg.environment
    assert env.original is not None and env.holes[0].name == "obstacle"
    # the shrunk map lies inside the exact erosion: every point of it keeps r
    assert Polygon(env.boundary, [h.vertices for h in env.holes]).difference(
        env.original.buffer(-r + 1e-9)).area <= 1e-9
    v = compute(cfg, "simulate")
    sim = v["simulate"]
    assert not sim.failed
    pts = np.vstack([run.z[:, :2] for run in sim.runs])
    assert len(pts) > 100
    assert clearance(env.original, pts) >= r - 1e-9 * env.scale


def test_mitred_corners_stay_polygons_and_holes_merge_by_name():
    from polyplan.geometry.polygon import RingInput, build_environment
    env = build_environment(
        RingInput("environment.boundary", np.array([[0, 0], [40, 0], [40, 20], [0, 20.0]])),
        [RingInput("a", np.array([[10, 8], [12, 8], [12, 12], [10, 12.0]]), "a"),
         RingInput("b", np.array([[13, 8], [15, 8], [15, 12], [13, 12.0]]), "b"),
         RingInput("c", np.array([[30, 8], [32, 8], [32, 12], [30, 12.0]]), "c")])
    shrunk, original = inflate(env, 1.0)
    assert sorted(h.name for h in shrunk.holes) == ["a-b", "c"]
    c = next(h for h in shrunk.holes if h.name == "c")
    assert len(c.vertices) == 4  # a mitred square, not a rounded one
    assert np.allclose(sorted(map(tuple, c.vertices)), [(29, 7), (29, 13), (33, 7), (33, 13)])
    assert original.equals(env.polygon)


@given(st.floats(0.05, 4.0), st.floats(0, 1), st.floats(0, 1))
@settings(max_examples=40, deadline=None)
def test_every_point_of_the_shrunk_map_keeps_the_radius(r, s, t):
    cfg = load_map(ROOT / "maps" / "office.yaml")
    try:
        shrunk, original = inflate(cfg.environment, r)
    except GeometryError:
        return
    poly = shrunk.polygon
    lo, hi = np.array(poly.bounds[:2]), np.array(poly.bounds[2:])
    p = lo + np.array([s, t]) * (hi - lo)
    if poly.contains(Point(p)):
        assert clearance(original, p[None]) >= r * (1 - 1e-9)


def test_start_or_goal_too_close_to_a_wall_is_an_error_naming_it(tmp_path):
    runner = CliRunner()
    p = _with_radius(tmp_path, FIG2, 5, "fig2-robot")  # fig2's start (10, 45)... is fine
    text = p.read_text().replace("goal: [85, 45]", "goal: [99, 45]")
    p.write_text(text)
    r = runner.invoke(main, ["validate", str(p)])
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert "objective.goal" in r.output and "robot" in r.output
    p.write_text(_with_radius(tmp_path, FIG2, 5, "fig2-robot").read_text().replace(
        "starts: [[10, 45]", "starts: [[1, 45]"))
    r = runner.invoke(main, ["validate", str(p)])
    assert r.exit_code == 2 and "simulation.starts[0]" in r.output
    assert "closer than robot.radius" in r.output
    p.write_text(FIG2.replace("dynamics: {order: 1, input_bound: 1.0}",
                              "dynamics: {order: 1, input_bound: 1.0}\nrobot: {radius: -1}"))
    r = runner.invoke(main, ["validate", str(p)])
    assert r.exit_code == 2 and "robot.radius" in r.output and "must be >= 0" in r.output
    p.write_text(FIG2.replace("dynamics: {order: 1, input_bound: 1.0}",
                              "dynamics: {order: 1, input_bound: 1.0}\nrobot: {radius: 500}"))
    r = runner.invoke(main, ["validate", str(p)])
    assert r.exit_code == 2 and "does not fit" in r.output, r.output
    # a deformation that names a drawn vertex says why it is not found
    p.write_text(FIG2.replace("dynamics: {order: 1, input_bound: 1.0}",
                              "dynamics: {order: 1, input_bound: 1.0}\nrobot: {radius: 1}"))
    r = runner.invoke(main, ["run", str(p), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "moves name vertices of the shrunk map" in r.output, r.output


def test_a_start_in_a_part_the_radius_cut_off_says_so(tmp_path):
    """Two rooms joined by a neck narrower than the robot: the shrunk space falls apart,
    the part with the goal is kept, and a start in the other room is named for that reason
    (it is far from every wall)."""
    p = tmp_path / "dumbbell.yaml"
    p.write_text("""name: dumbbell
environment:
  boundary: [[0, 0], [20, 0], [20, 9], [30, 9], [30, 0], [50, 0], [50, 20], [30, 20],
             [30, 11], [20, 11], [20, 20], [0, 20]]
objective: {kind: stabilize, goal: [40, 10]}
dynamics: {order: 1, input_bound: 1.0}
robot: {radius: 1.5}
gains: {K_h: [1.0], K_V: [0.02]}
simulation: {starts: [[10, 10]]}
""")
    r = CliRunner().invoke(main, ["validate", str(p)])
    assert r.exit_code == 2 and "simulation.starts[0]" in r.output
    assert "falls apart" in r.output and "Traceback" not in r.output
