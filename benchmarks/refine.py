"""Refinement benchmark: on random polygons with holes (the falsification benchmark's
generator) and gains for which cells deeper than ``u_max / (2 K_V)`` exist, how many maps
certify after refinement, in how many rounds, with how many cells, and whether an exact
simulation of the refined design ever crashes where it is certified.

    .venv/bin/python benchmarks/refine.py [--maps 40] [--depth 8] [--rounds 4] [--seed 0]

``--depth d`` sets ``K_V = d u_max / scale``: a cell as deep as ``1/d`` of the map needs
the whole input bound for the CLF alone.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from falsify import random_environment  # noqa: E402

from polyplan.certify import check_controllers  # noqa: E402
from polyplan.config import StabilizeObjective, load_map  # noqa: E402
from polyplan.errors import PolyplanError  # noqa: E402
from polyplan.falsify import falsify  # noqa: E402
from polyplan.geometry import decompose, triangulate  # noqa: E402
from polyplan.planning import plan_stabilize  # noqa: E402
from polyplan.refine import refine  # noqa: E402
from polyplan.synthesis.design import design  # noqa: E402


def too_deep_spec(spec, scale: float, depth: float):
    """``spec`` with ``|u_i| <= scale / 100`` and ``K_V = depth u_max / scale``: a cell as deep
    as ``1/depth`` of the map needs the whole input bound for its CLF alone."""
    u_max = scale / 100.0
    return spec.model_copy(update={
        "dynamics": spec.dynamics.model_copy(update={"input_bound": u_max}),
        "gains": spec.gains.model_copy(update={"K_V": (depth * u_max / scale,)})})


def one(rng, depth: float, rounds: int):
    try:
        env = random_environment(rng)
    except PolyplanError:
        return None
    verts, tris = triangulate(env)
    goal = verts[list(tris[int(rng.integers(len(tris)))])].mean(axis=0)
    spec = too_deep_spec(load_map(ROOT / "maps" / "fig2.yaml").spec, env.scale, depth)
    dec = decompose(env, "auto", goal=goal, min_angle=5.0)
    plan = plan_stabilize(dec)
    ctrl = design("random", dec, plan, spec)
    rep = check_controllers(ctrl)
    t0 = time.perf_counter()
    ref = refine("random", env, StabilizeObjective(goal=tuple(goal)), spec, dec,
                 plan, ctrl, rep, max_rounds=rounds, min_cell_size=1e-3 * env.scale)
    seconds = time.perf_counter() - t0
    fz = falsify(ref.decomposition, ref.plan, ref.controllers, 8, rng, env.scale)
    return {"before": len(dec.cells), "failed_before": len(rep.failed),
            "after": len(ref.decomposition.cells), "failed_after": len(ref.check.failed),
            "rounds": ref.rounds, "seconds": seconds, "crashes": fz.crashes,
            "guaranteed_crashes": fz.guaranteed_crashes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=int, default=40)
    ap.add_argument("--depth", type=float, default=8.0)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    rows = [r for r in (one(rng, a.depth, a.rounds) for _ in range(a.maps)) if r is not None]
    need = [r for r in rows if r["failed_before"]]
    ok = [r for r in need if not r["failed_after"]]
    print("| maps | needing refinement | certified after | rounds (mean, max) | cells before "
          "-> after (sum) | refine s (sum) | crashes | certified-but-unsafe |")
    print("|---:|---:|---:|---|---|---:|---:|---:|")
    rr = [r["rounds"] for r in need] or [0]
    print(f"| {len(rows)} | {len(need)} | {len(ok)} | {np.mean(rr):.2f}, {max(rr)} | "
          f"{sum(r['before'] for r in rows)} -> {sum(r['after'] for r in rows)} | "
          f"{sum(r['seconds'] for r in rows):.1f} | {sum(r['crashes'] for r in rows)} | "
          f"{sum(r['guaranteed_crashes'] for r in rows)} |")


if __name__ == "__main__":
    main()
