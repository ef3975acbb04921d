"""Simulation benchmark: exact switched simulation against scipy's solve_ivp with events,
on the same maps, starts and controllers.

    .venv/bin/python benchmarks/simulate.py [--starts N]

Columns: map; trajectories; cell crossings; exact ms per trajectory and per crossing;
solve_ivp (DOP853, rtol 1e-10, an event per face, switching cells at the exit face) ms
per trajectory and per crossing; speed-up; the largest difference of crossing times
between the two (relative to the crossing time).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from polyplan.config import load_map
from polyplan.planning import locate_cell
from polyplan.regression import synthesize_map
from polyplan.simulate import cell_loop, simulate
from polyplan.trajectories import random_points

ROOT = Path(__file__).resolve().parents[1]


def ivp_run(loops, c0, z0, goal, tol, t_max):
    """Switched simulation with solve_ivp: returns the exit crossing times."""
    t, z, cell = 0.0, np.asarray(z0, float), c0
    times = []
    for _ in range(1000):
        loop = loops[cell]
        spec = loop.spec
        events = []
        for i in range(len(spec.b)):
            def ev(_, zz, a=spec.A[i], b=spec.b[i]):
                return b - a @ zz[:2]
            ev.terminal, ev.direction = True, -1
            events.append(ev)
        if spec.mode == "goal":
            def arrive(_, zz):
                return np.hypot(*(zz[:2] - goal)) - tol
            arrive.terminal, arrive.direction = True, -1
            events.append(arrive)
        sol = solve_ivp(lambda _, zz, L=loop: L.M @ zz + L.c, (t, t_max), z, method="DOP853",
                        rtol=1e-10, atol=1e-12, events=events)
        hits = [(te[0], i) for i, te in enumerate(sol.t_events) if len(te)]
        if not hits:
            return times
        te, i = min(hits)
        z = sol.y_events[i][0]
        if spec.mode == "goal" or i != spec.exit_face:
            return times
        times.append(te)
        t, cell = te, spec.next_cell
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=20)
    args = ap.parse_args()
    head = (f"{'map':<14} {'traj':>5} {'cross':>6} {'exact ms/traj':>13} {'exact us/cross':>14} "
            f"{'ivp ms/traj':>11} {'ivp us/cross':>12} {'speed-up':>8} {'max rel dt':>10}")
    print(head)
    print("-" * len(head))
    for name in ("fig2", "office", "fig2-order2"):
        cfg = load_map(ROOT / "maps" / f"{name}.yaml")
        dec, plan, ctrl = synthesize_map(cfg)
        loops = [cell_loop(ctrl, c) for c in ctrl.cells]
        goal = dec.vertices[dec.goal_vertex]
        scale = cfg.environment.scale
        tol = 1e-3 * scale
        t_max = 50.0 * scale
        starts = random_points(dec, args.starts, np.random.default_rng(0))
        zs = [s if ctrl.order == 1 else np.concatenate([s, [0.0, 0.0]]) for s in starts]
        cells0 = [locate_cell(dec, s, 1e-9 * scale) for s in starts]
        t0 = time.perf_counter()
        exact = [simulate(loops, c, z, goal=goal, arrival_tol=tol, time_limit=t_max, scale=scale)
                 for c, z in zip(cells0, zs, strict=True)]
        t_exact = time.perf_counter() - t0
        t0 = time.perf_counter()
        ivp = [ivp_run(loops, c, z, goal, tol, t_max) for c, z in zip(cells0, zs, strict=True)]
        t_ivp = time.perf_counter() - t0
        n_cross = sum(len([s for s in tr.segments if s.end == "exit"]) for tr in exact)
        worst = 0.0
        for tr, times in zip(exact, ivp, strict=True):
            ex = [s.t1 for s in tr.segments if s.end == "exit"]
            for a, b in zip(ex, times, strict=False):
                worst = max(worst, abs(a - b) / max(abs(b), 1e-300))
        n = len(exact)
        nc = max(n_cross, 1)
        print(f"{name:<14} {n:>5} {n_cross:>6} {1e3 * t_exact / n:>13.3f} "
              f"{1e6 * t_exact / nc:>14.1f} {1e3 * t_ivp / n:>11.2f} {1e6 * t_ivp / nc:>12.1f} "
              f"{t_ivp / t_exact:>8.1f} {worst:>10.2e}")


if __name__ == "__main__":
    main()
