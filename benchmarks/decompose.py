"""Decomposition benchmark: cell count against the lower bound, and time against the
triangulation alone, for generated polygons up to ~10,000 vertices and 1,000 holes.

    .venv/bin/python benchmarks/decompose.py [--quick]

Lower bound for a convex partition by diagonals: max(1, ceil(r/2) + 1 - h), r reflex
vertices of the free space, h holes. Aims: cells <= 1.5x that bound, decomposition time
<= 3x the triangulation time.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import shapely

from polyplan.geometry import RingInput, build_environment, decompose
from polyplan.geometry.decompose import cell_count_lower_bound, reflex_vertices


def generate(n_outer: int, n_holes: int, hole_vertices: int, seed: int = 0):
    """A star-shaped outer ring with ``n_outer`` vertices (about half of them reflex) and
    ``n_holes`` random star-shaped holes on a jittered grid, none touching."""
    rng = np.random.default_rng(seed)
    ang = np.sort((np.arange(n_outer) + rng.uniform(0, 0.4, n_outer)) * 2 * math.pi / n_outer)
    rad = 1000.0 * np.where(np.arange(n_outer) % 2 == 0, 1.0, rng.uniform(0.93, 0.97, n_outer))
    outer = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    holes = []
    if n_holes:
        side = math.ceil(math.sqrt(n_holes * 4 / math.pi)) + 1
        pitch = 1300.0 / side
        centers = [(x, y) for x in np.arange(-650, 650, pitch) for y in np.arange(-650, 650, pitch)
                   if math.hypot(x + pitch / 2, y + pitch / 2) < 850]
        rng.shuffle(centers)
        for cx, cy in centers[:n_holes]:
            k = hole_vertices
            a = np.sort((np.arange(k) + rng.uniform(0, 0.4, k)) * 2 * math.pi / k)
            r = pitch * 0.3 * rng.uniform(0.5, 1.0, k)
            c = (cx + pitch / 2, cy + pitch / 2)
            holes.append(np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)]))
    return outer, holes


def best_of(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the two smallest sizes")
    args = ap.parse_args()
    sizes = [(100, 0, 0), (200, 10, 8), (1000, 100, 8), (3000, 300, 10), (5000, 1000, 5)]
    if args.quick:
        sizes = sizes[:2]
    head = (f"{'vertices':>8} {'holes':>5} {'reflex':>6} {'cells':>6} {'bound':>6} "
            f"{'cells/bound':>11} {'clean s':>8} {'triang s':>8} {'decomp s':>8} "
            f"{'decomp/tri':>10}")
    print(head)
    print("-" * len(head))
    for n_outer, n_holes, hv in sizes:
        outer, holes = generate(n_outer, n_holes, hv)
        rings = [RingInput("environment.boundary", outer)] + [
            RingInput(f"environment.holes[{i}]", h, f"h{i}") for i, h in enumerate(holes)]
        repeat = 3 if n_outer <= 1000 else 1
        t_clean, env = best_of(lambda r=rings: build_environment(r[0], r[1:]), repeat)
        poly = env.polygon
        t_tri, _ = best_of(lambda p=poly: shapely.constrained_delaunay_triangles(p), repeat)
        t_dec, dec = best_of(lambda e=env: decompose(e, "auto"), repeat)
        bound = cell_count_lower_bound(env)
        print(f"{env.n_vertices:>8} {len(env.holes):>5} {reflex_vertices(env):>6} "
              f"{len(dec.cells):>6} {bound:>6} {len(dec.cells) / bound:>11.2f} {t_clean:>8.3f} "
              f"{t_tri:>8.3f} {t_dec:>8.3f} {t_dec / t_tri:>10.2f}")


if __name__ == "__main__":
    main()
