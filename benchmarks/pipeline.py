"""End-to-end benchmark: ``polyplan run MAP --until check`` through the CLI on generated
maps of about 1,000, 6,000, 10,000 and 30,000 cells, figures on, per stage.

    .venv/bin/python benchmarks/pipeline.py [--quick] [--sizes 21,54,68,118] [--jobs N]

Maps: the pillar halls of ``benchmarks/synthesize.py`` written as map files (a square hall
with a jittered grid of k x k square pillars; k = 21, 54, 68, 118 give about 1,000, 6,300,
10,000 and 30,000 cells), default settings (the margin design), ``--allow-infeasible``
(the halls' thinnest cells are infeasible at these gains: 1-4 per 1,000) so that the check
stage runs. Each run is a fresh process with a fresh output folder (nothing cached).

Columns: cells; wall s of the whole command (start-up, validation, every stage, figures,
writing); each stage's own time from its manifest (figures and files excluded); in-solver
s: the time inside the LP and QP solvers, by their own clocks (CasADi's ``t_wall_solver``,
summed over the workers with --jobs > 1);
synthesize / solvers; other s: wall minus the stages (imports, reading and validating the
map, figures, JSON, hashing); peak RSS of the command's main process (MB; the synthesis
workers are separate processes of about the same size). The second table: ``polyplan
decompose`` through the CLI against shapely's constrained triangulation of the same
polygon (aim: within 4x). Aim: the ~6,000-cell map under 8 s wall.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from synthesize import pillar_hall  # noqa: E402

STAGES = ["decompose", "plan", "synthesize", "check"]


def write_hall(k: int, folder: Path) -> tuple[Path, object]:
    env, goal = pillar_hall(k)
    data = {"name": f"hall{k}",
            "environment": {"boundary": env.boundary.tolist(),
                            "holes": [{"name": f"p{i}", "vertices": h.vertices.tolist()}
                                      for i, h in enumerate(env.holes)]},
            "objective": {"kind": "stabilize", "goal": list(goal)},
            "gains": {"K_h": [1.0], "K_V": [0.02]}}
    path = folder / f"hall{k}.yaml"
    path.write_text(yaml.safe_dump(data, default_flow_style=None, width=200))
    return path, env


def cli(args: list[str]) -> tuple[float, int, int]:
    """(wall s, exit code, peak RSS of the process in MB) of ``polyplan ARGS``."""
    exe = Path(sys.executable).parent / "polyplan"
    t0 = time.perf_counter()
    p = subprocess.Popen([str(exe), *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode not in (0, 1):
        sys.exit(f"polyplan {' '.join(args)} failed: {p.stderr.read().decode()[-400:]}")
    return wall, p.returncode, usage.ru_maxrss // 1024


def triangulation_seconds(env, repeat: int = 3) -> float:
    import shapely
    from shapely.geometry import Polygon

    poly = Polygon(env.boundary, [h.vertices for h in env.holes])
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        shapely.constrained_delaunay_triangles(poly)
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the ~1,000-cell hall")
    ap.add_argument("--sizes", default="21,54,68,118", help="pillar grid sizes k")
    ap.add_argument("--jobs", type=int, default=None, help="--jobs of the runs (default: all)")
    args = ap.parse_args()
    ks = [int(k) for k in args.sizes.split(",")]
    if args.quick:
        ks = ks[:1]
    jobs = ["--jobs", str(args.jobs)] if args.jobs else []
    head = (f"{'cells':>6} {'wall s':>7} " + " ".join(f"{s + ' s':>12}" for s in STAGES)
            + f" {'in-solver s':>11} {'synth/solver':>12} {'other s':>7} {'peak RSS MB':>11}")
    print(head)
    print("-" * len(head))
    decomp_rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for k in ks:
            path, env = write_hall(k, tmp)
            out = tmp / f"out{k}"
            wall, code, rss = cli(["run", str(path), "--until", "check", "--allow-infeasible",
                                   "--out", str(out), "-q", *jobs])
            folder = out / f"hall{k}"
            secs = {s: json.loads((folder / s / "manifest.json").read_text())["wall_time_s"]
                    for s in STAGES}
            ctrl = json.loads((folder / "synthesize" / "controllers.json").read_text())
            n = len(ctrl["cells"])
            solver = ctrl["stats"]["in_solver_s"]
            other = wall - sum(secs.values())
            print(f"{n:>6} {wall:>7.2f} " + " ".join(f"{secs[s]:>12.2f}" for s in STAGES)
                  + f" {solver:>11.2f} {secs['synthesize'] / solver:>12.2f} {other:>7.2f}"
                  f" {rss:>11}", flush=True)
            d_wall, _, _ = cli(["decompose", str(path), "--out", str(tmp / f"dec{k}"), "-q"])
            decomp_rows.append((n, d_wall, secs["decompose"], triangulation_seconds(env)))
    print()
    head = (f"{'cells':>6} {'decompose CLI s':>15} {'stage s':>8} {'triangulation s':>15} "
            f"{'CLI / triangulation':>19}")
    print(head)
    print("-" * len(head))
    for n, d_wall, stage, tri in decomp_rows:
        print(f"{n:>6} {d_wall:>15.2f} {stage:>8.2f} {tri:>15.3f} {d_wall / tri:>19.1f}")


if __name__ == "__main__":
    main()
