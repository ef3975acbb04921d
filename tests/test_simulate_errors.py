"""Simulated landmark and velocity errors (issue 23, part 3; docs/simulation.md, "Errors"):
the exact simulation under constant and piecewise errors agrees with solve_ivp of the law
evaluated on the perturbed measurements, the closed-form equilibrium of a first-order goal
cell, seeded determinism, the errors' boxes, no change at r = d = 0, and the map keys'
errors."""

from functools import cache

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from polyplan import artifacts
from polyplan.cli import main
from polyplan.config import load_map
from polyplan.falsify import falsify
from polyplan.models import model_for
from polyplan.perturb import ErrorPath, error_settings
from polyplan.regression import ROOT, synthesize_map
from polyplan.simulate import cell_loop, simulate
from polyplan.trajectories import random_points, run_simulations


@cache
def _design(name):
    cfg = load_map(ROOT / "maps" / f"{name}.yaml")
    dec, plan, ctrl = synthesize_map(cfg)
    return cfg, dec, plan, ctrl


def _with(cfg, **sim):
    return cfg.spec.model_copy(update={"simulation": cfg.spec.simulation.model_copy(update=sim)})


def _rhs(model, gains, landmarks, delta, d):
    """The law on the perturbed measurements ``y_j + delta_j - x`` (``law_input``, not the
    closed loop's ``(M, c)``), plus ``d`` on the input: an independent right-hand side."""
    lm = landmarks + delta

    def f(_, z):
        x = z[:2]
        v = z[2:] if model.velocity is not None else None
        u = np.array(model.law_input(gains, lm, x, v), dtype=float) + d
        return u if model.velocity is None else np.concatenate([v, u])
    return f


@given(st.sampled_from(["fig2", "fig2-order2"]), st.sampled_from(["constant", "piecewise"]),
       st.integers(0, 2**20))
@settings(max_examples=12, deadline=None)
def test_exact_trajectory_under_errors_agrees_with_solve_ivp(name, model_name, seed):
    cfg, dec, plan, ctrl = _design(name)
    model = model_for(ctrl.order)
    scale = cfg.environment.scale
    r, d = (0.5, 0.02) if ctrl.order == 1 else (0.02, 0.0005)
    errs = error_settings(ctrl, r, d, model_name, seed, 20.0)
    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    rng = np.random.default_rng(seed)
    x0 = random_points(dec, 1, rng)[0]
    from polyplan.planning import locate_cell

    c0 = locate_cell(dec, x0, 1e-9 * scale)
    z0 = model.start_state(x0, np.zeros(2)) if model.velocity is not None else x0
    goal = dec.goal
    path = ErrorPath(errs, 0)
    tr = simulate(loops, c0, z0, goal=goal, arrival_tol=1e-3 * scale, time_limit=2000.0,
                  scale=scale, errors=path)
    assert tr.segments
    if model_name == "piecewise":
        assert all(p.t1 > p.t0 for p in path.pieces)
    z = np.asarray(z0, dtype=float)
    for seg in tr.segments:
        k = path.piece_at(seg.t0)
        delta, dv = path.errors(seg.cell, k)
        spec = ctrl.cells[seg.cell].spec
        f = _rhs(model, errs.gains[seg.cell], spec.landmarks, delta, dv)
        span = seg.t1 - seg.t0
        if seg.end == "error":  # the piece ends where the segment does
            assert seg.t1 == pytest.approx(path.pieces[k].t1, rel=1e-12)
        if span == 0.0:
            continue
        events = None
        if seg.end == "exit":
            e = spec.exit_face

            def exit_event(_, zz, e=e, spec=spec):
                return spec.b[e] - spec.A[e] @ zz[:2]
            exit_event.terminal, exit_event.direction = True, -1
            events = exit_event
        sol = solve_ivp(f, (0.0, span * (1.0 + 1e-6) + 1e-9), z, method="DOP853", rtol=1e-11,
                        atol=1e-12 * scale, events=events, dense_output=True)
        if events is not None:
            assert sol.t_events[0].size >= 1
            rate = abs(spec.A[spec.exit_face] @ (seg.z1[2:] if model.velocity is not None
                                                 else f(0, seg.z1)))
            assert sol.t_events[0][0] == pytest.approx(
                span, rel=1e-6, abs=1e-8 * scale / max(rate, 1e-12))
        np.testing.assert_allclose(sol.sol(span), seg.z1, rtol=1e-6, atol=1e-6 * scale)
        if seg.end == "arrived":  # the first entry into the certified box
            R = errs.ball(seg.cell) + 1e-3 * scale
            assert abs(np.max(np.abs(seg.z1[:2] - goal)) - R) <= 1e-7 * scale
            before = sol.sol(np.linspace(0.0, span * (1 - 1e-6), 400))[:2].T
            assert np.all(np.max(np.abs(before - goal), axis=1) >= R - 1e-6 * scale)
        z = np.asarray(seg.z1, dtype=float)  # the next segment from the exact state


@given(st.integers(0, 2**20), st.floats(0.0, 2.0), st.floats(0.0, 0.1))
@settings(max_examples=25, deadline=None)
def test_first_order_equilibrium_under_constant_errors_is_the_closed_form(seed, r, d):
    """``x* = g + (sum_j k_j delta_j + d) / (1^T k)`` in a goal cell (``Y k = (1^T k) g``),
    inside the certified box ``goal_offset_per_error r + goal_offset_per_velocity_error d``."""
    cfg, dec, plan, ctrl = _design("fig2")
    errs = error_settings(ctrl, r, d, "constant", seed, None)
    path = ErrorPath(errs, seed % 7)
    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    g = dec.goal
    for i, c in enumerate(ctrl.cells):
        if c.spec.mode != "goal":
            continue
        k = np.asarray(c.gains["k"], dtype=float)
        delta, dv = path.errors(i, 0)
        loop, t1 = path.at(loops, i, 0.0)
        assert t1 == np.inf
        xstar = np.linalg.solve(-loop.M, loop.c)
        # the nominal equilibrium Y k / 1^T k is g up to the LP's tolerance (~1e-8 here)
        nominal = c.spec.landmarks.T @ k / k.sum()
        assert np.max(np.abs(nominal - g)) <= 1e-6 * cfg.environment.scale
        np.testing.assert_allclose(xstar, nominal + (k @ delta + dv) / k.sum(), rtol=1e-12,
                                   atol=1e-12 * cfg.environment.scale)
        np.testing.assert_allclose(xstar, g + (k @ delta + dv) / k.sum(), rtol=0,
                                   atol=1e-6 * cfg.environment.scale)
        ball = c.goal_offset_per_error * r + c.goal_offset_per_velocity_error * d
        assert errs.ball(i) == pytest.approx(ball, rel=1e-12, abs=1e-15)
        assert np.max(np.abs(xstar - nominal)) <= ball * (1 + 1e-9) + 1e-12
        # and the exact propagation converges to it
        from polyplan.simulate import Propagator

        prop = Propagator(loop, c.spec.vertices.mean(axis=0))
        np.testing.assert_allclose(prop.z(200.0 / k.sum()), xstar, rtol=0,
                                   atol=1e-9 * cfg.environment.scale)


@given(st.integers(0, 2**30), st.sampled_from(["constant", "piecewise"]),
       st.floats(0.01, 5.0), st.floats(0.0, 1.0))
@settings(max_examples=30, deadline=None)
def test_errors_are_inside_their_boxes(seed, model_name, r, d):
    _, _, _, ctrl = _design("fig2")
    errs = error_settings(ctrl, r, d, model_name, seed, 3.0)
    path = ErrorPath(errs, 1)
    path.piece_at(60.0)
    assert (len(path.pieces) > 1) == (model_name == "piecewise")
    for k, p in enumerate(path.pieces):
        assert np.all(np.abs(p.landmark) <= 1.0) and np.all(np.abs(p.velocity) <= 1.0)
        for c in range(len(ctrl.cells)):
            delta, dv = path.errors(c, k)
            assert delta.shape == ctrl.cells[c].spec.landmarks.shape
            assert np.all(np.abs(delta) <= r) and np.all(np.abs(dv) <= d)
        if k:
            assert p.t0 == path.pieces[k - 1].t1
    # a landmark shared by two cells has one error
    pts = [tuple(p) for c in ctrl.cells for p in c.spec.landmarks]
    assert len(errs.points) < len(pts)


def test_design_radii_are_each_cells_own():
    _, _, _, ctrl = _design("fig2")
    errs = error_settings(ctrl, "design", "design", "constant", 0, None)
    assert errs.rho.tolist() == [c.rho_design for c in ctrl.cells]
    assert errs.delta.tolist() == [c.delta_design for c in ctrl.cells]


def test_a_seeded_run_is_deterministic_and_recorded():
    cfg, dec, plan, ctrl = _design("fig2")
    spec = _with(cfg, landmark_error=0.5, velocity_error=0.02, error_model="piecewise",
                 starts=[[10.0, 45.0]], random_starts=3, seed=4)
    runs = [run_simulations("fig2", dec, plan, ctrl, spec, cfg.environment.scale)
            for _ in range(2)]
    a, b = (artifacts.simulation_to_json(s) for s in runs)
    assert a == b and artifacts.trajectories_npz(runs[0]) == artifacts.trajectories_npz(runs[1])
    assert a["errors"]["model"] == "piecewise" and a["errors"]["landmark_error"] == 0.5
    assert len(a["errors"]["goal_balls"]) == sum(c.spec.mode == "goal" for c in ctrl.cells)
    for i, tr in enumerate(a["trajectories"]):
        assert tr["errors"]["seed"] == [23, 4, i]
        if tr["status"] != "arrived":  # fig2's goal cells have rho* = 0: 0.5 is beyond them
            continue
        ball = tr["errors"]["goal_ball"]
        end = np.array(tr["events"][-1]["z1"])
        radius = ball["radius"] + a["arrival_tol"]
        assert np.max(np.abs(end - a["goal"])) <= radius * (1 + 1e-9)
        assert tr["cells"][-1] == ball["cell"]
    assert any(e["end"] == "error" for tr in a["trajectories"] for e in tr["events"])
    assert any(tr["status"] == "arrived" for tr in a["trajectories"])
    # the starts are those of the run without errors; another seed, other errors
    nominal = run_simulations("fig2", dec, plan, ctrl, _with(cfg, starts=[[10.0, 45.0]],
                              random_starts=3, seed=4), cfg.environment.scale)
    assert [r.trajectory.start for r in nominal.runs] == [r.trajectory.start for r in runs[0].runs]
    other = run_simulations("fig2", dec, plan, ctrl, _with(
        cfg, landmark_error=0.5, velocity_error=0.02, error_model="piecewise",
        starts=[[10.0, 45.0]], random_starts=3, seed=5), cfg.environment.scale)
    assert artifacts.simulation_to_json(other)["trajectories"][0]["errors"]["pieces"] != \
        a["trajectories"][0]["errors"]["pieces"]
    # the errors read back
    back = artifacts.simulation_from(a, np.load(__import__("io").BytesIO(
        artifacts.trajectories_npz(runs[0]))))
    assert artifacts.simulation_to_json(back) == a


@pytest.mark.parametrize("name", ["fig2", "fig2-order2", "unicycle-lab"])
def test_zero_errors_change_nothing(name):
    """``landmark_error: 0, velocity_error: 0`` is the run without errors, byte for byte (no
    key is added; the goldens of test_regression.py are untouched)."""
    from polyplan.pipeline.stage import json_bytes

    cfg, dec, plan, ctrl = _design(name)
    env = cfg.environment
    base = run_simulations(name, dec, plan, ctrl, cfg.spec, env.scale, env=env)
    zero = run_simulations(name, dec, plan, ctrl, _with(cfg, landmark_error=0.0,
                                                        velocity_error=0), env.scale, env=env)
    assert json_bytes(artifacts.simulation_to_json(base)) == \
        json_bytes(artifacts.simulation_to_json(zero))
    assert artifacts.trajectories_npz(base) == artifacts.trajectories_npz(zero)
    assert "errors" not in artifacts.simulation_to_json(zero)


def test_the_unicycle_under_errors_perturbs_its_look_ahead_point():
    cfg, dec, plan, ctrl = _design("unicycle-lab")
    env = cfg.environment
    spec = _with(cfg, landmark_error=0.01, error_model="constant")
    sim = run_simulations("u", dec, plan, ctrl, spec, env.scale, env=env)
    base = run_simulations("u", dec, plan, ctrl, cfg.spec, env.scale, env=env)
    assert sim.errors is not None
    moved = 0
    for r, r0 in zip(sim.runs, base.runs, strict=True):
        assert r.body is not None and r.trajectory.errors is not None
        moved += not np.allclose(r.z[-1], r0.z[-1])
    assert moved


def test_falsify_under_design_radius_errors_on_fig2():
    cfg, dec, plan, ctrl = _design("fig2")
    for model_name in ("constant", "piecewise"):
        res = falsify(dec, plan, ctrl, 12, np.random.default_rng(3), cfg.environment.scale,
                      errors=model_name)
        assert res.trajectories == 12 and res.errors == model_name
        assert res.guaranteed_crashes == 0, res.counterexamples
        assert res.guaranteed_not_arriving == 0, res.not_arriving_examples


GOOD = (ROOT / "maps" / "fig2.yaml").read_text()


@pytest.mark.parametrize(("line", "expected"), [
    ("landmark_error: -0.5", "simulation.landmark_error: must be 'design' or >= 0, got -0.5"),
    ("velocity_error: -1", "simulation.velocity_error: must be 'design' or >= 0, got -1"),
    ("landmark_error: nominal",
     "simulation.landmark_error: expected 'design' or a number >= 0, got 'nominal'"),
    ("error_model: gaussian",
     "simulation.error_model: must be 'constant' or 'piecewise' (got 'gaussian')"),
    ("error_dwell: 2", "simulation.error_dwell: is only used with error_model 'piecewise'"),
])
def test_bad_error_keys_are_one_line_naming_the_path_exit_2(tmp_path, line, expected):
    text = GOOD.replace("  seed: 0\n", f"  seed: 0\n  {line}\n")
    assert text != GOOD
    path = tmp_path / "m.yaml"
    path.write_text(text)
    r = CliRunner().invoke(main, ["validate", str(path)])
    assert r.exit_code == 2, (r.exit_code, r.output)
    err = r.stderr.strip()
    assert "\n" not in err and expected in err, err


def _paper(name):
    """The map with ``design: paper`` (the goal a vertex of its cells: FORMULATION 4d)."""
    import dataclasses

    cfg = load_map(ROOT / "maps" / f"{name}.yaml")
    syn = cfg.spec.synthesis.model_copy(update={"design": "paper"})
    cfg = dataclasses.replace(cfg, spec=cfg.spec.model_copy(update={"synthesis": syn}))
    dec, plan, ctrl = synthesize_map(cfg)
    return cfg, dec, plan, ctrl


def test_errors_at_the_design_radii_keep_fig2_safe_and_arriving_in_its_goal_ball():
    """fig2's margin design (a goal region, FORMULATION 4e): errors at every cell's design
    radii, constant and piecewise, from 40 random starts: none crashes and every run ends
    in the goal region's certified box."""
    cfg, dec, plan, ctrl = _design("fig2")
    assert dec.goal_cell is not None and ctrl.cells[dec.goal_cell].goal_ball_radius > 0
    for model in ("constant", "piecewise"):
        spec = _with(cfg, landmark_error="design", error_model=model, random_starts=40, seed=2)
        sim = run_simulations("fig2", dec, plan, ctrl, spec, cfg.environment.scale)
        assert not sim.failed, [r.trajectory.message for r in sim.failed][:3]


def test_errors_beyond_the_certificate_are_seen_crossing_a_goal_cells_barrier():
    """fig2's goal cells with the paper's design (the goal as a vertex) have rho* = 0
    (FORMULATION 4d): landmark errors of 0.5 there are beyond their certificate, and the
    simulation shows it (a goal cell's barrier crossed near the goal), where the same starts
    without errors all arrive."""
    cfg, dec, plan, ctrl = _paper("fig2")
    spec = _with(cfg, landmark_error=0.5, random_starts=40, seed=1)
    sim = run_simulations("fig2", dec, plan, ctrl, spec, cfg.environment.scale)
    base = run_simulations("fig2", dec, plan, ctrl, _with(cfg, random_starts=40, seed=1),
                           cfg.environment.scale)
    assert not base.failed
    bad = [r for r in sim.failed if "crosses barrier face" in r.trajectory.message]
    assert bad
    for r in bad:
        cell = r.trajectory.segments[-1].cell
        assert ctrl.cells[cell].spec.mode == "goal" and ctrl.cells[cell].rho_design == 0
