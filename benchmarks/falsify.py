"""Falsification benchmark: certified must imply safe, on many random maps.

    .venv/bin/python benchmarks/falsify.py [--maps N] [--starts K] [--seed S] [--scales 1e-6,1,1e6]
                                           [--errors none,constant,piecewise]

Random polygons with holes (a star-shaped outer ring with up to three star-shaped holes),
each designed with both decompositions (auto, triangles), both objectives (stabilize at a
random point, patrol around the first hole) and both orders, with the gains of maps/fig2.yaml
and maps/fig2-order2.yaml (the handoff design; bounds scaled with the map); first order
stabilizes into a goal region (FORMULATION 4e, the margin design's), second order at the goal
as a vertex. From K random admissible
starts per design (order 2: random velocities scaled into the start cell's certified set), the
switched closed loop is simulated exactly (polyplan.falsify). Printed per order: designs, the
fraction of cells and of whole maps certified, trajectories, crashes anywhere, and the
**certified-but-unsafe** count (a crash where the certificates promise safety), which must be 0.
The same maps are drawn at every scale of ``--scales`` (every length and speed bound times
the scale: the same problems in other units, issue 22), one table row per order and scale;
a crash is a crossing by more than 1e-9 of the map's diagonal (the simulator's face
tolerance). The test suite runs the same harness at a tenth of the size
(tests/test_falsify.py).

``--errors`` (issue 23) repeats every design under simulated errors at each cell's design
radii (``rho_design``, ``delta_design``; polyplan.perturb), constant per trajectory or
piecewise constant (redrawn after exponential times of mean time_limit / 50): one table row
per order, scale and error model. The columns add the fraction of cells with
``rho_design > 0``, stabilization runs that neither crash nor arrive ("not arriving") and
the **certified-but-not-arriving** count (covered by the certificates, yet not in the goal
cell's certified ball by the time limit), which must be 0 too.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon

from polyplan.config import load_map
from polyplan.errors import PolyplanError
from polyplan.falsify import falsify
from polyplan.geometry import RingInput, build_environment, decompose, triangulate
from polyplan.planning import plan_patrol_around, plan_stabilize
from polyplan.synthesis.design import design

ROOT = Path(__file__).resolve().parents[1]


def star(rng, center, radius, n):
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = radius * rng.uniform(0.6, 1.0, n)
    return np.column_stack([center[0] + rad * np.cos(ang), center[1] + rad * np.sin(ang)])


def random_environment(rng, unit: float = 1.0):
    scale = rng.choice([1.0, 10.0, 100.0]) * unit
    outer = star(rng, (0.0, 0.0), 10 * scale, rng.integers(5, 12))
    poly = Polygon(outer)
    holes = []
    for _ in range(rng.integers(0, 4)):
        h = star(rng, rng.uniform(-4, 4, 2) * scale, rng.uniform(0.8, 2.0) * scale,
                 rng.integers(3, 7))
        hp = Polygon(h)
        if not hp.is_valid or not poly.buffer(-0.3 * scale).contains(hp):
            continue
        if any(hp.distance(Polygon(o)) < 0.3 * scale for o in holes):
            continue
        holes.append(h)
    return build_environment(RingInput("b", outer),
                             [RingInput(f"h{i}", h, f"h{i}") for i, h in enumerate(holes)])


def designs(rng, specs, unit: float = 1.0):
    try:
        env = random_environment(rng, unit)
    except PolyplanError:  # a degenerate random ring: draw the next map
        return
    verts, tris = triangulate(env)
    goal = verts[list(tris[rng.integers(len(tris))])].mean(axis=0)
    s = env.scale / 100.0
    for method in ("auto", "triangles"):
        for objective in ("stabilize", "patrol"):
            if objective == "patrol" and not env.holes:
                continue
            for order, spec in specs.items():
                # the margin design (order 1) stabilizes into a goal region (FORMULATION 4e),
                # the handoff design (order 2) at the goal as a vertex
                region = spec.goal_region if objective == "stabilize" else None
                try:
                    dec = decompose(env, method, goal=goal if objective == "stabilize" else None,
                                    goal_radius=region)
                    plan = (plan_stabilize(dec) if objective == "stabilize"
                            else plan_patrol_around(dec, env, env.holes[0].name, "ccw"))
                except PolyplanError:
                    continue
                dyn = spec.dynamics
                dyn = dyn.model_copy(update={
                    "input_bound": dyn.input_bound * s,
                    "velocity_bound": None if dyn.velocity_bound is None else dyn.velocity_bound * s})
                sp = spec.model_copy(update={"dynamics": dyn})
                yield order, env, dec, plan, design("bench", dec, plan, sp), sp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=int, default=200, help="random environments (default 200)")
    ap.add_argument("--starts", type=int, default=10, help="starts per design (default 10)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--orders", default="1,2", help="orders to run (default 1,2)")
    ap.add_argument("--scales", default="1e-6,1,1e6",
                    help="the maps' units: every length and speed times each (default 1e-6,1,1e6)")
    ap.add_argument("--errors", default="none",
                    help="error models, comma-separated: none, constant, piecewise "
                         "(default none; each at the design radii)")
    args = ap.parse_args()
    models = [None if e == "none" else e for e in args.errors.split(",")]
    bad = [e for e in models if e not in (None, "constant", "piecewise")]
    if bad:
        ap.error(f"--errors: unknown error model {bad[0]!r} (none, constant, piecewise)")
    specs = {1: load_map(ROOT / "maps" / "fig2.yaml").spec,
             2: load_map(ROOT / "maps" / "fig2-order2.yaml").spec}
    specs = {o: specs[o] for o in map(int, args.orders.split(","))}
    scales = [float(x) for x in args.scales.split(",")]
    rows = {(o, u, e): dict(designs=0, cells=0, certified=0, maps_certified=0, trajectories=0,
                            crashes=0, unsafe=0, seconds=0.0, with_rho=0, not_arriving=0,
                            unarrived=0)
            for o in specs for u in scales for e in models}
    examples = []
    for unit in scales:
        rng = np.random.default_rng(args.seed)  # the same maps and starts at every scale
        for order, env, dec, plan, ctrl, sp in (d for _ in range(args.maps)
                                                for d in designs(rng, specs, unit)):
            for model in models:
                t0 = time.perf_counter()
                res = falsify(dec, plan, ctrl, args.starts, rng, env.scale,
                              sp.dynamics.velocity_bound,
                              time_limit=20.0 * env.scale / (sp.dynamics.velocity_bound
                                                             or sp.dynamics.input_bound),
                              errors=model)
                r = rows[order, unit, model]
                r["designs"] += 1
                r["cells"] += res.cells
                r["certified"] += res.certified
                r["maps_certified"] += res.map_certified
                r["trajectories"] += res.trajectories
                r["crashes"] += res.crashes
                r["unsafe"] += res.guaranteed_crashes
                r["with_rho"] += sum(c.rho_design > 0 for c in ctrl.cells)
                r["not_arriving"] += res.not_arriving
                r["unarrived"] += res.guaranteed_not_arriving
                r["seconds"] += time.perf_counter() - t0
                examples += res.counterexamples
                examples += res.not_arriving_examples
    head = (f"{'order':>5} {'scale':>6} {'design':>7} {'errors':>9} {'designs':>7} "
            f"{'cells certified':>15} {'rho_design>0':>12} {'maps certified':>14} "
            f"{'trajectories':>12} {'crashes':>7} {'certified-but-unsafe':>20} "
            f"{'not arriving':>12} {'certified-but-not-arriving':>26} {'s':>7}")
    print(head)
    print("-" * len(head))
    for (order, unit, model), r in rows.items():
        kind = specs[order].synthesis.design_for(order)
        n = max(r["cells"], 1)
        print(f"{order:>5} {unit:>6g} {kind:>7} {model or 'none':>9} {r['designs']:>7} "
              f"{r['certified'] / n:>14.1%} {r['with_rho'] / n:>11.1%} "
              f"{r['maps_certified'] / max(r['designs'], 1):>14.1%} {r['trajectories']:>12} "
              f"{r['crashes']:>7} {r['unsafe']:>20} {r['not_arriving']:>12} "
              f"{r['unarrived']:>26} {r['seconds']:>7.1f}")
    for e in examples[:5]:
        print("counterexample:", e)


if __name__ == "__main__":
    main()
