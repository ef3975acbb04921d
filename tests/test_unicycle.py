"""The unicycle through its look-ahead point (issue 25, FORMULATION 10): the wheel limits,
the erosion by radius + lookahead, the exact heading, simulated starts with random
headings (body clearance >= 0, arrival, no exception), the C and CasADi exports of
(x, y, th) -> (v, omega), the CLI, and bad input."""

from __future__ import annotations

import ctypes
import json
import subprocess
from math import sqrt

import casadi as ca
import numpy as np
import pytest
import yaml
from c_export import CC, DP, load_controller
from click.testing import CliRunner
from design_cache import ROOT, design
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from unicycle_harness import LAB, lab, random_maps

from polyplan.cli import main
from polyplan.config import DynamicsSpec, load_map
from polyplan.models import UNICYCLE, model_for
from polyplan.models.unicycle import (
    axle,
    heading_along,
    input_bound,
    lookahead_point,
    wheel_input,
)
from polyplan.simulate import Propagator, cell_loop
from polyplan.trajectories import random_points

N = 10_000

LIMITS = {"lookahead": 0.08, "v_max": 0.22, "omega_max": 2.84}  # the lab map's


def _lab():
    return design(str(LAB))


def _poses(d, n: int, seed: int, outside: int = 0) -> np.ndarray:
    """``n`` poses whose look-ahead point is uniform in the cells (random headings), then
    ``outside`` poses anywhere around the map."""
    rng = np.random.default_rng(seed)
    dyn = d.map.config.spec.dynamics
    P = np.array(dyn.robot.random_starts(random_points(d.decomposition, n, rng), rng, dyn))
    lo, hi = d.decomposition.vertices.min(axis=0), d.decomposition.vertices.max(axis=0)
    box = np.column_stack([rng.uniform(lo[0] - 0.3, hi[0] + 0.3, outside),
                           rng.uniform(lo[1] - 0.3, hi[1] + 0.3, outside),
                           rng.uniform(-4, 4, outside)])
    return np.vstack([P, box])


# ---------------------------------------------------------------------------- limits


@given(st.floats(0.001, 10), st.floats(0.001, 10), st.floats(0.001, 10), st.integers(0, 2**16))
@settings(max_examples=20)
def test_the_input_box_keeps_v_and_omega_within_their_limits(lookahead, v_max, omega_max, seed):
    """10,000 random states: u in the box, any heading: |v| <= v_max, |omega| <= omega_max;
    at the corner u = (ub, ub) with th = pi/4 one of the two limits is reached."""
    ub = input_bound(lookahead, v_max, omega_max)
    rng = np.random.default_rng(seed)
    u = rng.uniform(-ub, ub, size=(N, 2))
    u[:8] = ub * np.array([[1, 1], [-1, 1], [1, -1], [-1, -1]] * 2)  # the corners
    th = rng.uniform(-10, 10, N)
    v, w = wheel_input(u[:, 0], u[:, 1], th, lookahead)
    assert np.all(np.abs(v) <= v_max * (1 + 1e-12))
    assert np.all(np.abs(w) <= omega_max * (1 + 1e-12))
    v = wheel_input(ub, ub, np.pi / 4, lookahead)[0]  # sqrt(2) ub
    w = wheel_input(ub, ub, -np.pi / 4, lookahead)[1]  # sqrt(2) ub / l
    assert max(v / v_max, w / omega_max) == pytest.approx(1.0, rel=1e-12)  # the box is tight


def test_the_design_keeps_v_and_omega_within_the_limits_at_random_poses():
    """The exported law at 10,000 random poses of the lab map: within the limits, and the
    check says how the box was chosen."""
    d = _lab()
    assert d.certified
    VW = d.wheel_speeds(_poses(d, N, 0))
    assert np.abs(VW[:, 0]).max() <= LIMITS["v_max"] * (1 + 1e-12)
    assert np.abs(VW[:, 1]).max() <= LIMITS["omega_max"] * (1 + 1e-12)
    w = d.check.wheel_limits
    assert w["holds"] and w["input_bound"] == pytest.approx(0.22 / sqrt(2))
    assert w["max_speed"] == pytest.approx(0.22) and w["max_turn_rate"] <= 2.84
    assert float(d.controllers.input_set.b[0]) == pytest.approx(0.22 / sqrt(2))


def test_the_lab_map_is_a_turtlebot3_burger():
    dyn = load_map(LAB).spec.dynamics
    assert dyn.robot is UNICYCLE and model_for("unicycle") is UNICYCLE
    assert (dyn.lookahead, dyn.v_max, dyn.omega_max) == (0.08, 0.22, 2.84)
    assert dyn.input_bound == pytest.approx(min(0.22, 0.08 * 2.84) / sqrt(2))
    assert "TurtleBot3 Burger" in LAB.read_text()


# ----------------------------------------------------------------------------- body


def test_the_free_space_of_p_is_the_map_eroded_by_radius_plus_lookahead():
    cfg = load_map(LAB)
    env = cfg.environment
    r = cfg.spec.robot.radius + cfg.spec.dynamics.lookahead
    assert env.radius == pytest.approx(0.185) and "lookahead" in env.eroded_by
    expect = env.original.buffer(-r, join_style="mitre", mitre_limit=5.0)
    assert env.polygon.symmetric_difference(expect).area <= 1e-9 * expect.area
    # every point of p's free space keeps the whole body (any heading) off the walls
    d = _lab()
    P = _poses(d, 2000, 5)
    ax = axle(np.column_stack(lookahead_point(P[:, 0], P[:, 1], P[:, 2], 0.08)), P[:, 2], 0.08)
    np.testing.assert_allclose(ax, P[:, :2], atol=1e-12)
    import shapely

    rings = shapely.union_all([env.original.exterior, *env.original.interiors])
    dist = shapely.distance(rings, shapely.points(P[:, :2]))
    assert dist.min() >= cfg.spec.robot.radius - 1e-9
    cells = json.loads((_run_lab_cli()[1] / "decompose" / "cells.json").read_text())
    assert cells["eroded_by"] == {"what": "robot.radius + dynamics.lookahead",
                                  "distance": pytest.approx(0.185)}


# -------------------------------------------------------------------------- heading


def test_the_heading_is_the_integral_of_omega_along_the_exact_path():
    """The closed-form heading (a tractrix per segment) against solve_ivp of thdot =
    omega(u(p(t)), th) along the exact p(t), for starts with random headings."""
    d = _lab()
    loops = [cell_loop(d.controllers, c) for c in d.controllers.cells]
    for pose in _poses(d, 6, 11):
        r = d.simulate(pose)
        assert r.trajectory.status == "arrived", r.trajectory.message
        th = pose[2]
        for k, seg in enumerate(r.trajectory.segments):
            loop = loops[seg.cell]
            prop = Propagator(loop, seg.z0)

            def rhs(t, y, prop=prop, loop=loop):
                u = loop.field(prop.z(t))
                return [wheel_input(u[0], u[1], y[0], 0.08)[1]]

            sol = solve_ivp(rhs, (0.0, seg.t1 - seg.t0), [th], rtol=1e-11, atol=1e-12,
                            dense_output=True, method="DOP853")
            sel = np.flatnonzero((r.cell == seg.cell) & (r.t >= seg.t0) & (r.t <= seg.t1))
            want = sol.sol(r.t[sel] - seg.t0)[0]
            got = r.body.th[sel]
            assert np.abs(np.angle(np.exp(1j * (got - want)))).max() <= 1e-7, k
            th = float(sol.y[0, -1])


def test_heading_along_fixed_points():
    d = np.array([1.0, 0.0])
    assert heading_along(0.0, d, np.array([5.0]), 0.1)[0] == pytest.approx(0.0)
    # driving backwards stays backwards (an unstable equilibrium: float pi is 1e-16 off it,
    # which grows like exp(s / l); after s = l it is still 3e-16)
    assert abs(np.angle(np.exp(1j * heading_along(np.pi, d, np.array([0.1]), 0.1)[0]))) == \
        pytest.approx(np.pi, abs=1e-12)
    # tan(psi / 2) = tan(psi0 / 2) exp(-s / l)
    got = heading_along(2.0, d, np.array([0.3]), 0.2)[0]
    assert np.tan(got / 2) == pytest.approx(np.tan(1.0) * np.exp(-1.5), rel=1e-13)
    assert heading_along(1.0, d, np.array([100.0]), 0.1)[0] == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------- simulations


def test_random_starts_on_the_lab_map_arrive_with_clearance():
    t = lab(60, seed=1)
    assert t.ok, t.line() + "\n" + "\n".join(t.failures[:5])
    assert t.min_clearance >= 0


def test_random_starts_on_random_maps_arrive_with_clearance():
    t = random_maps(3, 8)
    assert t.maps == 3, t.line()
    assert t.ok, t.line() + "\n" + "\n".join(t.failures[:5])


def test_the_map_starts_carry_a_heading_and_the_artifacts_report_the_body(tmp_path):
    _, folder = _run_lab_cli()
    summary = json.loads((folder / "simulate" / "summary.json").read_text())
    assert summary["all_ok"] and summary["dynamics"]["model"] == "unicycle"
    assert summary["min_clearance"] >= 0
    starts = load_map(LAB).spec.simulation.starts
    for tr, s in zip(summary["trajectories"], starts, strict=False):
        assert tr["start_pose"] == list(s)
        assert tr["min_clearance"] >= 0 and tr["status"] == "arrived"
        assert tr["max_v"] <= 0.22 * (1 + 1e-12) and tr["max_omega"] <= 2.84 * (1 + 1e-12)
    with np.load(folder / "simulate" / "trajectories.npz") as npz:
        assert npz["th0"].shape == npz["t0"].shape and npz["axle0"].shape == npz["z0"].shape
        assert npz["clearance0"].min() >= 0
    check = json.loads((folder / "check" / "check.json").read_text())
    assert check["all_certified"] and check["wheel_limits"]["holds"]
    assert "min(v_max, lookahead * omega_max) / sqrt(2)" in check["wheel_limits"]["rule"]
    assert "Unicycle wheel limits" in (folder / "check" / "summary.md").read_text()
    assert "robot.radius + dynamics.lookahead" in (folder / "decompose" / "summary.md").read_text()
    ctrl = json.loads((folder / "synthesize" / "controllers.json").read_text())
    assert ctrl["dynamics"] == {"model": "unicycle", **LIMITS}
    import jsonschema

    from polyplan.export import load_schema

    jsonschema.validate(ctrl, load_schema())


_CLI = {}


def _run_lab_cli():
    """``polyplan run maps/unicycle-lab.yaml --out DIR`` once per session."""
    if "out" not in _CLI:
        import tempfile
        from pathlib import Path

        out = Path(tempfile.mkdtemp(prefix="unicycle-lab-"))
        r = CliRunner().invoke(main, ["run", str(LAB), "--out", str(out)])
        _CLI["out"] = (r, out / "unicycle-lab")
    r, folder = _CLI["out"]
    assert r.exit_code == 0, r.output
    return r, folder


def test_cli_run_certifies_the_lab_and_says_how_the_box_was_chosen():
    r, folder = _run_lab_cli()
    assert "wheel limits" in r.output and "min(v_max, l omega_max)/sqrt(2)" in r.output
    assert (folder / "simulate" / "states.png").stat().st_size > 0


# ---------------------------------------------------------------------------- export


def _compile(tmp_path, d, name="polyplan_controller"):
    fn, iw, w, files = load_controller(tmp_path, d, name)
    pose, vw, cell = (ctypes.c_double * 3)(), (ctypes.c_double * 2)(), (ctypes.c_double * 1)()
    args = (DP * 1)(ctypes.cast(pose, DP))
    res = (DP * 2)(ctypes.cast(vw, DP), ctypes.cast(cell, DP))

    def call(P):
        VW, C = np.empty((len(P), 2)), np.empty(len(P), dtype=int)
        for i in range(len(P)):
            pose[0], pose[1], pose[2] = P[i]
            assert fn(args, res, iw, w, 0) == 0
            VW[i] = vw[0], vw[1]
            C[i] = int(cell[0])
        return VW, C

    return call, files


def _rel(a, ref) -> float:
    diff = np.abs(a - ref).max(axis=1)
    scale = np.abs(ref).max(axis=1)
    if np.any(diff[scale == 0] != 0):
        return np.inf
    ok = scale > 0
    return float((diff[ok] / scale[ok]).max(initial=0.0))


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine")
def test_compiled_c_equals_python_at_10000_random_poses(tmp_path):
    d = _lab()
    P = _poses(d, N, 3, outside=500)
    VW_py, C_py = d.law.wheels(P)
    call, files = _compile(tmp_path, d)
    VW_c, C_c = call(P)
    assert np.array_equal(C_c, C_py), np.flatnonzero(C_c != C_py)[:10]
    assert _rel(VW_c, VW_py) <= 1e-12
    assert np.all(C_py[:N] >= 0) and np.any(C_py == -1) and np.all(VW_c[C_c == -1] == 0)
    # the example program builds and prints the same numbers
    exe = tmp_path / "main"
    subprocess.run([CC, "-O2", "-ffp-contract=off", "-o", str(exe), str(files[2]), str(files[0]),
                    "-lm"], check=True, capture_output=True)
    out = subprocess.run([str(exe), *[repr(float(q)) for q in P[0]]], capture_output=True,
                         text=True, check=True).stdout.split()
    assert out[0] == "cell" and int(out[1]) == C_py[0]
    assert float(out[3]) == pytest.approx(VW_py[0, 0], rel=1e-15, abs=0)
    assert float(out[5]) == pytest.approx(VW_py[0, 1], rel=1e-15, abs=0)


def test_reloaded_casadi_takes_the_pose_and_returns_v_omega(tmp_path):
    d = _lab()
    P = _poses(d, 2000, 4, outside=100)
    (f,) = d.export(tmp_path, format="casadi")
    g = ca.Function.load(str(f))
    assert g.name_in() == ["pose"] and g.name_out() == ["vw", "cell"]
    out = g.map(len(P))(P.T)
    VW, C = np.array(out[0]).T, np.array(out[1]).ravel().astype(int)
    ref, cells = d.law.wheels(P)
    assert np.array_equal(C, cells) and _rel(VW, ref) <= 1e-12


# ------------------------------------------------------------------------- bad input


def _lab_data() -> dict:
    return yaml.safe_load(LAB.read_text())


def _with(**changes) -> dict:
    data = _lab_data()
    for path, value in changes.items():
        section, key = path.split("__")
        if value is None:
            data[section].pop(key, None)
        else:
            data[section][key] = value
    return data


BAD = {
    "lookahead zero": (_with(dynamics__lookahead=0), "dynamics.lookahead: must be positive"),
    "lookahead negative": (_with(dynamics__lookahead=-0.1), "dynamics.lookahead: must be positive"),
    "missing v_max": (_with(dynamics__v_max=None), "model unicycle needs 'v_max'"),
    "missing omega_max": (_with(dynamics__omega_max=None), "model unicycle needs 'omega_max'"),
    "missing lookahead": (_with(dynamics__lookahead=None), "model unicycle needs 'lookahead'"),
    "input_bound given": (_with(dynamics__input_bound=1.0),
                          "'input_bound' is derived for model unicycle"),
    "velocity_bound given": (_with(dynamics__velocity_bound=1.0),
                             "'velocity_bound' is only used with order 2"),
    "order 2": (_with(dynamics__order=2), "'order' is 1 for model unicycle"),
    "K_vel given": (_with(gains__K_vel=[1.0, 2.0]),
                    "gains.K_vel: is only used with dynamics.order 2"),
    "unknown model": (_with(dynamics__model="unicyle"), "did you mean 'unicycle'?"),
    "start without heading": (_with(simulation__starts=[[0.4, 0.4]]),
                              "simulation.starts[0]: a start of the unicycle is [x, y, th]"),
    "start in the pillar": (_with(simulation__starts=[[2.1, 1.9, 0.0]]),
                            "simulation.starts[0]: the start with axle (2.1, 1.9)"),
    "start too near a wall": (_with(simulation__starts=[[0.25, 0.25, 3.1416]]),
                              "closer than robot.radius + dynamics.lookahead"),
    "lookahead on an integrator": (
        {**_lab_data(), "dynamics": {"order": 1, "lookahead": 0.1},
         "simulation": {"starts": [[0.4, 0.4]]}},
        "dynamics: 'lookahead' is only used with model unicycle"),
    "handoff design": ({**_lab_data(), "synthesis": {"design": "handoff"}},
                       "the handoff design is for dynamics.order 2; model unicycle uses"),
    "deformations": ({**_lab_data(), "deformations": [{"name": "s", "stretch": [1, 2]}]},
                     "deformations: deformations are not supported with model unicycle"),
}


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("command", ["validate", "run"])
def test_bad_unicycle_input_is_one_line_exit_2(tmp_path, case, command):
    data, expected = BAD[case]
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "artifacts"
    args = [command, str(path)] + (["--out", str(out)] if command == "run" else [])
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    err = r.stderr.strip()
    assert "\n" not in err and "Traceback" not in r.output, err
    assert err.startswith(f"error: {path}: ") and expected in err, err
    assert not out.exists()


def test_the_integrator_maps_dump_their_dynamics_as_before():
    """A map that selects its model by order keeps the keys it had (the settings' hashes
    and the artifacts of the shipped maps do not change)."""
    for name in ("fig2.yaml", "fig2-order2.yaml", "office.yaml"):
        dyn = load_map(ROOT / "maps" / name).spec.dynamics
        assert set(dyn.model_dump()) == {"order", "input_bound", "velocity_bound"}
    assert DynamicsSpec.model_validate({"model": "unicycle", **LIMITS}).model_dump() == \
        {"model": "unicycle", "order": 1, "velocity_bound": None, **LIMITS}


def test_every_stage_value_of_the_lab_round_trips_through_its_files(tmp_path):
    """As tests/test_architecture.py does for fig2: the unicycle's additions (the wheel
    limits, the body samples, the stored dynamics) are read back from the files."""
    from polyplan.pipeline import STAGES, RunContext, compute

    cfg = load_map(LAB)
    values = compute(cfg, "report", RunContext())
    for name, stage in STAGES.items():
        if name in ("deform", "report"):
            continue
        up = {r: values[r] for r in stage.requires}
        settings = stage.settings(cfg)
        files = stage.files(settings, values[name], up)
        folder = tmp_path / name
        folder.mkdir()
        for fname, content in files.items():
            (folder / fname).write_bytes(content)
        back = stage.load(folder)
        again = stage.files(settings, back, up)
        for fname, content in files.items():
            if fname.endswith(".json"):
                assert json.loads(content) == json.loads(again[fname]), (name, fname)
            elif fname.endswith(".npz"):
                import io

                with np.load(io.BytesIO(content)) as a, np.load(io.BytesIO(again[fname])) as b:
                    assert sorted(a.files) == sorted(b.files)
                    for k in a.files:
                        np.testing.assert_array_equal(a[k], b[k])
    assert values["check"].wheel_limits["holds"]
    assert values["synthesize"].dynamics["model"] == "unicycle"
