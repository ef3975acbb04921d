"""Synthesis benchmark: wall time per cell against the time inside the solvers, and the
same LPs solved through cvxpy, for generated maps of about 10, 100, 1,000 and 10,000 cells.

    .venv/bin/python benchmarks/synthesize.py [--quick] [--order 1|2] [--design D] [--cvxpy-sample N]

Maps: a rectangular hall with a jittered grid of square pillars (first order, the default
gains of maps/fig2.yaml). Columns: cells; wall ms per cell (whole synthesize stage:
building the LP, HiGHS, tie-break, tight slacks); ms per cell inside HiGHS (the LP) and
inside the tie-break QP solver; wall / (HiGHS + QP); cvxpy: the same dual LPs (without
tie-break) solved with cvxpy + HiGHS on a sample of cells, wall ms per cell and ms inside
its solver. Aim: <= 1 ms per first-order cell and within 2x of the time inside the solvers.
First order runs both designs (FORMULATION 4d): ``paper`` (one LP and the tie-break) and
``margin`` (the radius LPs rho* and delta*, the robust LP and its tie-break); the margin
design's aim is the paper design's cost plus at most 50 %. "HiGHS ms" counts every LP.
"""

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


def pillar_hall(k: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    side = 10.0 * (k + 1)
    outer = np.array([(0, 0), (side, 0), (side, side), (0, side)], dtype=float)
    holes = []
    for i in range(k):
        for j in range(k):
            x, y = 10 * (i + 1) - 1.5 + rng.uniform(-2, 2), 10 * (j + 1) - 1.5 + rng.uniform(-2, 2)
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
    ap.add_argument("--design", choices=["margin", "paper", "both"], default="both",
                    help="first order: which design(s) to time (order 2: paper)")
    args = ap.parse_args()
    ks = [2, 7, 21, 68]  # about 10, 100, 1,000 and 10,000 cells
    if args.quick:
        ks = ks[:2]
    designs = ["paper"] if args.order == 2 else (
        ["paper", "margin"] if args.design == "both" else [args.design])
    head = (f"{'design':>6} {'cells':>6} {'wall ms/cell':>12} {'HiGHS ms':>9} {'QP ms':>7} "
            f"{'wall/solvers':>12} {'builds':>6} {'cvxpy ms/cell':>13} {'cvxpy solver ms':>15}")
    print(f"order {args.order}")
    print(head)
    print("-" * len(head))
    for k in ks:
        env, goal = pillar_hall(k)
        dec = decompose(env, "auto", goal)
        plan = plan_stabilize(dec)
        for d in designs:
            sp = spec(args.order, d)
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
            print(f"{d:>6} {n:>6} {1e3 * wall / n:>12.3f} {1e3 * lp:>9.3f} {1e3 * qp:>7.3f} "
                  f"{wall / n / (lp + qp):>12.2f} {ctrl.stats['solver_builds']:>6} {cv_txt}{bad}")


if __name__ == "__main__":
    main()
