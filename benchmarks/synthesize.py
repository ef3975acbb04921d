"""Synthesis benchmark: wall time per cell against the time inside the solvers, and the
same LPs solved through cvxpy, for generated maps of about 10, 100, 1,000 and 10,000 cells.

    .venv/bin/python benchmarks/synthesize.py [--quick] [--order 1|2] [--design D]
        [--sizes 2,7,21,68] [--cvxpy-sample N]

Maps: a rectangular hall with a jittered grid of square pillars (first order: the default
gains of maps/fig2.yaml; second order: K_h 0.06, 0.5, K_V 0.01, 0.5, bounds 1). Serial (one
process). Columns: cells; wall ms per cell (the whole synthesize stage: building the LPs,
the solvers, the tie-break, tight slacks; the handoff design's sets included); ms per cell
in the LP solver calls and in the tie-break QP calls (perf_counter around each call,
CasADi's call included); in-solver ms: the solvers' own clocks (CasADi's t_wall_solver,
every LP and QP); wall / in-solver (the issue's aim: at most 1.5); cvxpy: the same dual LPs
(without tie-break) solved with cvxpy + HiGHS on a sample of cells, wall ms per cell and ms
inside its solver. First order runs ``paper`` (one LP and the tie-break) and ``margin``
(the radius LPs rho* and delta*, the robust LP and its tie-break; FORMULATION 4d; with its
goal region of 4e, so its map has a few cells more around the goal); second
order ``paper`` (4b) and ``handoff`` (5b: its certified sets, the best ECLF slack, the LP
and the tie-break)."""

from __future__ import annotations

import argparse
import time

import numpy as np

from polyplan.config import MapSpec, load_model
from polyplan.geometry import RingInput, build_environment, decompose
from polyplan.planning import plan_stabilize
from polyplan.synthesis.design import design
from polyplan.synthesis.models import BoxSet, first_order, second_order
from polyplan.synthesis.robust import dual_program


def pillar_hall(k: int, seed: int = 0, jitter: float = 2.0):
    """A square hall with a jittered k x k grid of square pillars, and a goal near a corner."""
    rng = np.random.default_rng(seed)
    side = 10.0 * (k + 1)
    outer = np.array([(0, 0), (side, 0), (side, side), (0, side)], dtype=float)
    holes = []
    for i in range(k):
        for j in range(k):
            x = 10 * (i + 1) - 1.5 + rng.uniform(-jitter, jitter)
            y = 10 * (j + 1) - 1.5 + rng.uniform(-jitter, jitter)
            holes.append(np.array([(x, y), (x + 3, y), (x + 3, y + 3), (x, y + 3)]))
    env = build_environment(RingInput("b", outer),
                            [RingInput(f"h{i}", h, f"p{i}") for i, h in enumerate(holes)])
    return env, (side - 4.0, side - 4.0)


def spec(order: int, design: str | None = None) -> MapSpec:
    data = {"environment": {"boundary": [[0, 0], [1, 0], [1, 1]]},
            "objective": {"kind": "stabilize", "goal": [0.5, 0.2]}}
    if order == 1:
        data["gains"] = {"K_h": [1.0], "K_V": [0.02]}
    else:
        data["dynamics"] = {"order": 2, "input_bound": 1.0, "velocity_bound": 1.0}
        data["gains"] = {"K_h": [0.06, 0.5], "K_V": [0.01, 0.5], "K_vel": [1.0]}
    if design is not None:
        data["synthesis"] = {"design": design}
    return load_model(MapSpec, "benchmark", data=data)


def cvxpy_times(dec, plan, sp, sample: int):
    """Solve the same dual LPs with cvxpy (HiGHS), on ``sample`` cells."""
    try:
        import cvxpy as cp
    except ImportError:
        return None
    from polyplan.cellspec import cell_specs

    specs = cell_specs(dec, plan)[:sample]
    box = BoxSet.box(1.0)
    w = sp.synthesis.weights.model_dump()
    wall = inside = 0.0
    for cell in specs:
        off = dec.centroids[cell.id]
        local = cell.translated(off)
        if sp.dynamics.order == 1:
            prob = first_order(local, off, sp.gains.K_h, sp.gains.K_V, box, w)
        else:
            prob = second_order(local, off, sp.gains.K_h, sp.gains.K_V, sp.gains.K_vel, box, box, w)
        t0 = time.perf_counter()
        lp = dual_program(prob.sets, prob.lb, prob.ub, prob.cost)
        x = cp.Variable(lp.A.shape[1])
        eq = lp.lba == lp.uba
        cons = [lp.A[eq] @ x == lp.uba[eq], lp.A[~eq] @ x <= lp.uba[~eq]]
        fin_lo, fin_hi = np.isfinite(lp.lbx), np.isfinite(lp.ubx)
        cons += [x[fin_lo] >= lp.lbx[fin_lo], x[fin_hi] <= lp.ubx[fin_hi]]
        pr = cp.Problem(cp.Minimize(lp.cost @ x), cons)
        pr.solve(solver=cp.HIGHS)
        wall += time.perf_counter() - t0
        inside += pr.solver_stats.solve_time or 0.0
    return wall / len(specs), inside / len(specs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the ~10 and ~100 cell maps")
    ap.add_argument("--order", type=int, default=1, choices=[1, 2])
    ap.add_argument("--cvxpy-sample", type=int, default=200)
    ap.add_argument("--design", choices=["margin", "paper", "handoff", "both"], default="both",
                    help="which design(s) to time (both: paper and margin for order 1, paper "
                         "and handoff for order 2)")
    ap.add_argument("--sizes", default=None, help="pillar grid sizes k (default 2,7,21,68)")
    args = ap.parse_args()
    ks = [2, 7, 21, 68]  # about 10, 100, 1,000 and 10,000 cells
    if args.sizes:
        ks = [int(k) for k in args.sizes.split(",")]
    if args.quick:
        ks = ks[:2]
    both = ["paper", "margin"] if args.order == 1 else ["paper", "handoff"]
    designs = both if args.design == "both" else [args.design]
    head = (f"{'design':>7} {'cells':>6} {'wall ms/cell':>12} {'LP calls ms':>11} "
            f"{'QP calls ms':>11} {'in-solver ms':>12} {'wall/in-solver':>14} {'builds':>6} "
            f"{'cvxpy ms/cell':>13} {'cvxpy solver ms':>15}")
    print(f"order {args.order}")
    print(head)
    print("-" * len(head))
    for k in ks:
        env, goal = pillar_hall(k)
        vertex_goal = decompose(env, "auto", goal)
        for d in designs:
            sp = spec(args.order, d)
            # the margin design's goal region (FORMULATION 4e): its own decomposition
            dec = vertex_goal if sp.goal_region is None else \
                decompose(env, "auto", goal, goal_radius=sp.goal_region)
            plan = plan_stabilize(dec)
            t0 = time.perf_counter()
            ctrl = design("bench", dec, plan, sp)
            wall = time.perf_counter() - t0
            n = len(ctrl.cells)
            lp = sum(c.solver_time for c in ctrl.cells) / n
            qp = sum(c.tiebreak_time for c in ctrl.cells) / n
            cv = cvxpy_times(dec, plan, sp, min(args.cvxpy_sample, n)) if d == "paper" else None
            cv_txt = ("not installed" if d == "paper" else "—") if cv is None else \
                f"{1e3 * cv[0]:>13.2f} {1e3 * cv[1]:>15.3f}"
            bad = f"  ({len(ctrl.infeasible)} infeasible)" if ctrl.infeasible else ""
            inside = ctrl.stats["in_solver_s"] / n
            print(f"{d:>7} {n:>6} {1e3 * wall / n:>12.3f} {1e3 * lp:>11.3f} {1e3 * qp:>11.3f} "
                  f"{1e3 * inside:>12.3f} {wall / n / inside:>14.2f} "
                  f"{ctrl.stats['solver_builds']:>6} {cv_txt}{bad}", flush=True)


if __name__ == "__main__":
    main()
