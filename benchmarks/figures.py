"""Figures benchmark: time to draw and render (PNG) every figure of a run, before and after
the scalable figures of issue 13, against the time of the stage that draws it.

    .venv/bin/python benchmarks/figures.py [--quick] [--no-before] [--sizes 21,68]

Maps: the pillar halls of ``benchmarks/synthesize.py`` (a square hall with a jittered grid
of k x k square pillars; k = 21 gives ~1,000 cells, k = 68 ~10,000). Every stage runs
(decompose, plan, synthesize, simulate with 20 random starts, deform with one small shear)
and every figure is drawn from its result. "before" is ``polyplan/plots.py`` as of commit
``BEFORE`` (read with ``git show``; skipped when git is not available or ``--no-before``).
Times are draw + PNG at 130 dpi, the best of ``--repeat`` runs (before: one run). Each
stage is computed once, as ``polyplan run`` does it (its ``counts`` run between stages, so
e.g. the decomposition's adjacency is cached before plan, as in a run; a repeated plan
would find the centroids cached too and look faster than it is). Aim: no figure takes
longer than the computation of its stage.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from synthesize import pillar_hall  # noqa: E402

from polyplan import plots  # noqa: E402
from polyplan.config import MapConfig, MapSpec, load_model  # noqa: E402
from polyplan.pipeline import STAGES, RunContext  # noqa: E402
from polyplan.simulate import cell_loop  # noqa: E402

#: The last commit before the scalable figures.
BEFORE = "f014397"


def old_plots():
    """``polyplan/plots.py`` as of ``BEFORE``, imported as ``polyplan._plots_before``."""
    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{BEFORE}:polyplan/plots.py"],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    spec = importlib.util.spec_from_loader("polyplan._plots_before", loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "polyplan"
    exec(compile(src, f"{BEFORE}:polyplan/plots.py", "exec"), mod.__dict__)  # noqa: S102
    return mod


def hall_config(k: int) -> MapConfig:
    env, goal = pillar_hall(k)
    data = {"environment": {"boundary": env.boundary.tolist()},
            "objective": {"kind": "stabilize", "goal": list(goal)},
            "gains": {"K_h": [1.0], "K_V": [0.02]},
            "simulation": {"random_starts": 20, "seed": 0},
            "deformations": [{"name": "shear", "affine": [[1.0, 0.002], [0.0, 1.0]],
                              "offset": [0, 0]}]}
    return MapConfig(path=Path(f"hall{k}.yaml"), name=f"hall{k}",
                     spec=load_model(MapSpec, f"hall{k}", data=data), environment=env)


def stages(cfg: MapConfig):
    ctx = RunContext(allow_infeasible=True)
    values, seconds = {}, {}
    for name in ("decompose", "plan", "synthesize", "check", "refine", "simulate", "deform"):
        st = STAGES[name]
        t0 = time.perf_counter()
        values[name] = st.compute(st.settings(cfg), {r: values[r] for r in st.requires}, ctx)
        seconds[name] = time.perf_counter() - t0
        st.counts(values[name])  # as pipeline.run does after every stage
    return values, seconds


def figures(mod, cfg: MapConfig, v: dict):
    """(figure name, stage, thunk drawing the figure) for every figure of a run."""
    env, dec, plan, ctrl, sim = (cfg.environment, v["decompose"], v["plan"], v["synthesize"],
                                 v["simulate"])
    loops = [cell_loop(ctrl, c) for c in ctrl.cells]
    shear = v["deform"].results[0]
    last = shear.variants[-1]
    return [
        ("cells", "decompose", lambda: mod.cells_figure(env, dec, cfg.name)),
        ("plan", "plan", lambda: mod.plan_figure(env, dec, plan, cfg.name)),
        ("trajectories", "simulate",
         lambda: mod.trajectories_figure(env, dec, plan, sim, cfg.name)),
        ("vector_field", "simulate", lambda: mod.vector_field_figure(env, dec, ctrl, loops)),
        ("states", "simulate", lambda: mod.states_figure(sim)),
        ("deformation", "deform",
         lambda: mod.deformation_figure(env, dec, plan, sim, last, f"{cfg.name}: shear")),
    ]


def timed(thunk, mod, repeat: int = 1) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        mod.to_png(thunk())
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the ~1,000-cell hall")
    ap.add_argument("--no-before", action="store_true", help="skip the old code path")
    ap.add_argument("--sizes", default="21,68", help="pillar grid sizes k (default 21,68)")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs (after)")
    args = ap.parse_args()
    ks = [int(k) for k in args.sizes.split(",")]
    if args.quick:
        ks = ks[:1]
    old = None if args.no_before else old_plots()
    head = (f"{'figure':<13} {'cells':>6} {'before s':>9} {'after s':>8} {'stage':<10} "
            f"{'stage s':>8} {'after/stage':>11}")
    print(head)
    print("-" * len(head))
    for k in ks:
        cfg = hall_config(k)
        values, seconds = stages(cfg)
        n = len(values["decompose"].cells)
        new = figures(plots, cfg, values)
        before = figures(old, cfg, values) if old is not None else [None] * len(new)
        for (name, stage, thunk), b in zip(new, before, strict=True):
            t_before = f"{timed(b[2], old):>9.2f}" if b is not None else f"{'n/a':>9}"
            t_after = timed(thunk, plots, args.repeat)
            print(f"{name:<13} {n:>6} {t_before} {t_after:>8.2f} {stage:<10} "
                  f"{seconds[stage]:>8.2f} {t_after / seconds[stage]:>11.2f}", flush=True)


if __name__ == "__main__":
    main()
