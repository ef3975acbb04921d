"""Falsification harness (FORMULATION 5, 5b): on random polygons with holes, both
decompositions, both objectives and both orders, an exact simulation from random admissible
starts never crosses a barrier where the certificates promise safety (and, under errors at
the design radii, never fails to reach the certified goal ball). The same harness at
10x the size is benchmarks/falsify.py."""

from pathlib import Path

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from strategies import environment_and_goal, environments

from polyplan.config import load_map
from polyplan.errors import PlanError
from polyplan.falsify import falsify
from polyplan.geometry.decompose import decompose
from polyplan.planning import plan_patrol_around, plan_stabilize
from polyplan.synthesis.design import design

ROOT = Path(__file__).resolve().parents[1]
SPECS = {1: load_map(ROOT / "maps" / "fig2.yaml").spec,
         2: load_map(ROOT / "maps" / "fig2-order2.yaml").spec}


def random_design(data, goal_s, method, objective, order):
    env, goal = environment_and_goal(data, goal_s)
    if objective != "stabilize":
        goal = None
    dec = decompose(env, method, goal=goal)
    if objective == "stabilize":
        plan = plan_stabilize(dec)
    else:
        assume(env.holes)
        try:
            plan = plan_patrol_around(dec, env, env.holes[0].name, "ccw")
        except PlanError:
            assume(False)
    spec = SPECS[order]
    # the map's bounds scaled with the map (positions and speeds scale, rates do not)
    s = env.scale / 100.0
    dyn = spec.dynamics
    dyn = dyn.model_copy(update={"input_bound": dyn.input_bound * s, "velocity_bound":
                                 None if dyn.velocity_bound is None else dyn.velocity_bound * s})
    spec = spec.model_copy(update={"dynamics": dyn})
    return env, dec, plan, design("random", dec, plan, spec), spec


@given(environments(max_holes=2, touching=False), st.floats(0, 1),
       st.sampled_from(["auto", "triangles"]), st.sampled_from(["stabilize", "patrol"]),
       st.sampled_from([1, 2]), st.integers(0, 2**16))
@settings(max_examples=30, deadline=None)
def test_certified_implies_no_barrier_crossing(data, goal_s, method, objective, order, seed):
    env, dec, plan, ctrl, spec = random_design(data, goal_s, method, objective, order)
    res = falsify(dec, plan, ctrl, 8, np.random.default_rng(seed), env.scale,
                  spec.dynamics.velocity_bound)
    assert res.guaranteed_crashes == 0, res.counterexamples
    if res.map_certified:
        assert res.crashes == 0


@given(environments(max_holes=2, touching=False), st.floats(0, 1),
       st.sampled_from(["auto", "triangles"]), st.sampled_from(["stabilize", "patrol"]),
       st.sampled_from(["constant", "piecewise"]), st.integers(0, 2**16))
@settings(max_examples=15, deadline=None)
def test_certified_implies_safe_and_arriving_under_design_radius_errors(data, goal_s, method,
                                                                       objective, errors, seed):
    """Issue 23: under landmark and velocity errors at each cell's design radii (first
    order; order 2 has no radii yet, so its design errors are 0), no crash and no
    stabilization run outside the certified goal ball where the certificates cover it."""
    env, dec, plan, ctrl, spec = random_design(data, goal_s, method, objective, 1)
    res = falsify(dec, plan, ctrl, 8, np.random.default_rng(seed), env.scale, errors=errors)
    assert res.errors == errors
    assert res.guaranteed_crashes == 0, res.counterexamples
    assert res.guaranteed_not_arriving == 0, res.not_arriving_examples


def test_the_harness_on_the_uncertified_second_order_map():
    """fig2-order2 with the paper's design: one handoff fails, so not every cell is
    certified; no crash where the
    certificates promise safety (the crash from the failed handoff's own state is shown in
    tests/test_regression.py)."""
    from polyplan.pipeline import compute

    cfg = load_map(ROOT / "maps" / "uncertified" / "fig2-order2-paper.yaml")
    v = compute(cfg, "synthesize")
    res = falsify(v["decompose"], v["plan"], v["synthesize"], 20, np.random.default_rng(1),
                  cfg.environment.scale, cfg.spec.dynamics.velocity_bound)
    assert res.certified < res.cells and res.trajectories == 20
    assert res.guaranteed_crashes == 0 and res.guaranteed_segments > 0


def test_rows_certified_counts_every_failure_but_the_handoff():
    from polyplan.certify import Certificate

    c = Certificate(0, "exit", [], np.array([-1.0]), None, ["barrier[2] is violated by 1"])
    assert not c.rows_certified and not c.certified
    c = Certificate(0, "exit", [], np.array([-1.0]), None, ["handoff to cell 1 fails"],
                    handoff_failure="handoff to cell 1 fails")
    assert c.rows_certified and not c.certified
    c.failures.append("progress has no strict margin")
    assert not c.rows_certified
