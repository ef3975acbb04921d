"""Exact simulation (FORMULATION 7): against closed forms and scipy's solve_ivp, safety
and arrival on random certified maps, failures of broken designs, patrol convergence."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from strategies import environment_and_goal, environments
from synth_helpers import controllers_for, problem, random_cell, solve

from polyplan import simulate as S
from polyplan.certify import certify_cell, check_controllers
from polyplan.config import load_map
from polyplan.geometry import decompose
from polyplan.planning import plan_stabilize
from polyplan.regression import ROOT, synthesize_map
from polyplan.simulate import Propagator, cell_loop, first_crossing_first_order, first_crossing_linear
from polyplan.synthesis.design import design
from polyplan.trajectories import random_points, run_simulations


def _certified_loop(cell, order):
    res = solve(problem(cell, order))
    assume(res.status == "optimal")
    ctrl, cc = controllers_for(cell, res, order)
    assume(certify_cell(ctrl, cc).certified)
    return cell_loop(ctrl, cc)


def _exit_time(loop, z0, horizon):
    prop = Propagator(loop, z0)
    spec = loop.spec
    if loop.order == 1:
        level = np.zeros(len(spec.b))
        return first_crossing_first_order(prop, spec.A, spec.b, level, horizon)
    Q, _ = S._face_rows(loop, 4)
    return first_crossing_linear(prop, Q, np.zeros(len(Q)), horizon, horizon)


@given(random_cell(), st.sampled_from([1, 2]), st.floats(0.05, 0.95), st.floats(0.05, 0.95))
@settings(max_examples=40)
def test_exact_simulation_agrees_with_solve_ivp(cell, order, s, t):
    assume(cell.mode == "exit")
    loop = _certified_loop(cell, order)
    P = cell.vertices
    x0 = P[0] + s * (P[1] - P[0]) + t * (1 - s) * (P[2] - P[0])  # inside (triangle fan)
    x0 = 0.8 * x0 + 0.2 * P.mean(axis=0)
    z0 = x0 if order == 1 else np.concatenate([x0, [0.0, 0.0]])
    horizon = 1e4
    hit = _exit_time(loop, z0, horizon)
    assert hit is not None, "a certified exit cell is left in finite time"
    t_exact, face = hit
    assert face == cell.exit_face

    def rhs(_, z):
        return loop.M @ z + loop.c

    def exit_event(_, z):
        return cell.b[cell.exit_face] - cell.A[cell.exit_face] @ z[:2]

    exit_event.terminal, exit_event.direction = True, -1
    sol = solve_ivp(rhs, (0, horizon), z0, rtol=1e-10, atol=1e-12, events=exit_event,
                    dense_output=True, method="DOP853")
    assert sol.t_events[0].size == 1
    t_ivp = sol.t_events[0][0]
    # the crossing time is as well defined as the face is crossed transversally: where the
    # trajectory creeps onto it (equilibrium near the face), h ~ 1e-11 spans many seconds
    a = cell.A[cell.exit_face]
    rate = abs(a @ loop.field(Propagator(loop, z0).z(t_exact))[:2] if order == 1
               else a @ Propagator(loop, z0).z(t_exact)[2:])
    slack = 1e-9 * float(np.abs(cell.b).max() + 1.0) / max(rate, 1e-300)
    assert abs(t_exact - t_ivp) <= 1e-7 * t_ivp + slack
    prop = Propagator(loop, z0)
    for tau in np.linspace(0, t_exact, 7):
        np.testing.assert_allclose(prop.z(tau), sol.sol(tau), rtol=1e-7, atol=1e-7 * cell.b.max())


def test_first_order_matches_the_closed_form_inside_one_cell():
    sq = np.array([(0, 0), (10, 0), (10, 10), (0, 10)], dtype=float)
    from synth_helpers import spec

    cell = spec(sq, "goal", 2)
    res = solve(problem(cell, 1))
    ctrl, cc = controllers_for(cell, res, 1)
    loop = cell_loop(ctrl, cc)
    k = cc.gains["k"]
    s = k.sum()
    xstar = sq.T @ k / s
    x0 = np.array([2.0, 3.0])
    prop = Propagator(loop, x0)
    for t in (0.0, 1.0, 10.0, 100.0, 1000.0):
        np.testing.assert_allclose(prop.z(t), xstar + (x0 - xstar) * np.exp(-s * t), atol=1e-10)


def _map_from(data, goal_s):
    env, goal = environment_and_goal(data, goal_s)
    return env, decompose(env, "auto", goal=goal)


@given(environments(max_holes=2, touching=False), st.floats(0, 1), st.integers(0, 2**16))
@settings(max_examples=25)
def test_random_certified_maps_arrive_safely_in_plan_order(data, goal_s, seed):
    env, dec = _map_from(data, goal_s)
    plan = plan_stabilize(dec)
    cfg = load_map(ROOT / "maps" / "fig2.yaml")  # its gains and defaults
    ctrl = design("random", dec, plan, cfg.spec)
    rep = check_controllers(ctrl)
    assume(not ctrl.infeasible and not rep.failed)
    spec = cfg.spec.model_copy(update={"simulation": cfg.spec.simulation.model_copy(
        update={"starts": [], "random_starts": 5, "seed": seed})})
    sim = run_simulations("random", dec, plan, ctrl, spec, env.scale)
    for r in sim.runs:
        assert r.trajectory.status == "arrived", r.trajectory.message
        assert r.metrics.follows_plan
        assert r.metrics.min_barrier >= -1e-7 * env.scale
        assert r.metrics.max_input <= 1.0 + 1e-9


def _fig2():
    cfg = load_map(ROOT / "maps" / "fig2.yaml")
    dec, plan, ctrl = synthesize_map(cfg)
    return cfg, dec, plan, ctrl


def _constant_field(cell, direction, speed=0.5):
    """Landmark gains with 1^T k = 0 and Y k = speed * direction: a constant field."""
    Y = cell.spec.landmarks.T
    A = np.vstack([Y, np.ones(Y.shape[1])])
    rhs = np.concatenate([speed * np.asarray(direction, float), [0.0]])
    return np.linalg.lstsq(A, rhs, rcond=None)[0]


def test_tampered_gains_are_caught_naming_the_barrier():
    cfg, dec, plan, ctrl = _fig2()
    victim = next(c for c in ctrl.cells if c.spec.mode == "exit")
    face = victim.spec.barrier_faces[0]
    victim.gains["k"] = _constant_field(victim, victim.spec.A[face])
    P = victim.spec.vertices
    mid = 0.5 * (P[face] + P[(face + 1) % len(P)])
    start = 0.9 * mid + 0.1 * P.mean(axis=0)  # near that face, so it is the one crossed
    spec = cfg.spec.model_copy(update={"simulation": cfg.spec.simulation.model_copy(
        update={"starts": [tuple(start)], "random_starts": 0})})
    sim = run_simulations("fig2", dec, plan, ctrl, spec, cfg.environment.scale)
    (run,) = sim.runs
    assert run.trajectory.status == "failed"
    msg = run.trajectory.message
    assert f"in cell {victim.spec.id} the trajectory crosses barrier face {face}" in msg
    assert msg.startswith("start (") and "t = " in msg


def test_chattering_back_through_the_entry_face_is_reported():
    cfg, dec, plan, ctrl = _fig2()
    first = next(c for c in ctrl.cells if c.spec.mode == "exit")
    nxt = ctrl.cells[first.spec.next_cell]
    e = first.spec.exit_face
    # the next cell pushes straight back across the face it is entered by
    nxt.gains["k"] = _constant_field(nxt, first.spec.A[e] * -1.0)
    start = first.spec.vertices.mean(axis=0)
    spec = cfg.spec.model_copy(update={"simulation": cfg.spec.simulation.model_copy(
        update={"starts": [tuple(start)], "random_starts": 0})})
    sim = run_simulations("fig2", dec, plan, ctrl, spec, cfg.environment.scale)
    msg = sim.runs[0].trajectory.message
    assert "chattering" in msg and f"in cell {nxt.spec.id}" in msg


def test_zeno_guard(monkeypatch):
    cfg = load_map(ROOT / "maps" / "fig7.yaml")
    dec, plan, ctrl = synthesize_map(cfg)
    monkeypatch.setattr(S, "ZENO_SWITCHES", 3)
    monkeypatch.setattr(S, "ZENO_WINDOW", 1.0)  # any 3 switches count as "too fast"
    sim = run_simulations("fig7", dec, plan, ctrl, cfg.spec, cfg.environment.scale)
    assert all("Zeno behaviour" in r.trajectory.message for r in sim.runs)
    assert all(r.trajectory.status == "failed" for r in sim.runs)


@pytest.mark.parametrize("name", ["fig7", "fig7-order2"])
def test_patrol_converges_to_the_cycle(name):
    cfg = load_map(ROOT / "maps" / f"{name}.yaml")
    dec, plan, ctrl = synthesize_map(cfg)
    sim = run_simulations(name, dec, plan, ctrl, cfg.spec, cfg.environment.scale)
    cyc = list(plan.cycle)
    for r in sim.runs:
        m = r.metrics
        assert r.trajectory.status == "patrolling", r.trajectory.message
        assert m.laps >= cfg.spec.simulation.laps
        first = next(i for i, c in enumerate(m.cells) if c in cyc)
        tail = m.cells[first:]
        k = cyc.index(tail[0])
        assert tail == [cyc[(k + i) % len(cyc)] for i in range(len(tail))]
        d = m.lap_distances
        assert d[-1] <= max(d[0] * 0.5, 1e-6 * cfg.environment.scale), d


def test_random_starts_are_uniform_reproducible_and_inside():
    cfg, dec, _, _ = _fig2()
    a = random_points(dec, 2000, np.random.default_rng(7))
    b = random_points(dec, 2000, np.random.default_rng(7))
    assert np.array_equal(a, b)
    from shapely import contains_xy

    assert contains_xy(cfg.environment.polygon.buffer(1e-9), a[:, 0], a[:, 1]).all()
    # uniform: the fraction in each cell matches its share of the area
    from polyplan.planning import locate_cell

    cells = np.array([locate_cell(dec, p, 1e-9) for p in a])
    share = dec.areas / dec.areas.sum()
    frac = np.bincount(cells, minlength=len(share)) / len(a)
    assert np.all(np.abs(frac - share) < 0.05)


def test_small_root_is_found_without_cancellation():
    from polyplan.simulate import _first_root_quadratic

    for c in (1e-8, -1e-8, 0.0):
        assert _first_root_quadratic(1e-9, -1.0, c) == pytest.approx(1e-9, rel=1e-9)
    assert _first_root_quadratic(1.0, 1.0, 1.0) is None  # increasing and convex: never


@pytest.mark.parametrize("eps", [1e-9, 1e-12, 1e-14])
def test_nearly_constant_velocity_crossing_is_exact(eps):
    """Second order with almost no damping: x(t) = x0 + v0 (1 - e^{-eps t}) / eps."""
    from polyplan.cellspec import cell_spec
    from polyplan.simulate import CellLoop

    sq = np.array([(0, 0), (10, 0), (10, 10), (0, 10)], dtype=float)
    spec = cell_spec(0, sq, "exit", 1, None, 1)
    M = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), -eps * np.eye(2)]])
    box = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=float)
    loop = CellLoop(spec, M, np.zeros(4), 2, box, np.full(4, 2.0))
    z0 = np.array([5.0, 5.0, 1.0, 0.0])
    t, face = _exit_time(loop, z0, 1e3)
    exact = -np.log1p(-eps * 5.0) / eps
    assert face == 1 and t == pytest.approx(exact, rel=1e-9)
    assert Propagator(loop, z0).z(t)[0] == pytest.approx(10.0, abs=1e-8)


def test_certificate_does_not_depend_on_the_origin():
    """An input violation of 2e-5 is caught wherever the cell is."""
    from synth_helpers import spec

    from polyplan.synthesis.design import ControllerCell, Controllers
    from polyplan.synthesis.models import BoxSet

    t = (1 + 2e-5) / 10
    for shift in (0.0, 1e6):
        sq = np.array([(0, 0), (10, 0), (10, 10), (0, 10)], dtype=float) + shift
        cell = spec(sq, "exit", 1)
        k = np.array([-t, t, 0.0, 0.0])  # u = (1 + 2e-5, 0) everywhere
        ctrl = Controllers("t", 1, {"K_h": [1.0], "K_V": [0.02]}, BoxSet.box(1.0), None, [])
        cert = certify_cell(ctrl, ControllerCell(cell, "optimal", {"k": k}, {}, 0.0))
        assert not cert.certified and any("input[0]" in f for f in cert.failures), shift
