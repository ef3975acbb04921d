"""Occupancy-grid benchmark: 2,000 x 2,000-pixel grids (a 100 m floor at 5 cm) -> the
free space's polygons, against the contour call itself.

    .venv/bin/python benchmarks/occupancy.py [--quick]

Each grid is a warehouse floor (walls, 360 shelves, an unknown margin) drawn with
rasterio's ``rasterize``: axis-aligned; the same building turned by 30 degrees in the grid
(every wall a staircase of pixels, the hard case for the simplification); and the
axis-aligned one with 0.5% noise pixels (20,000 specks); the turned one again with a
tolerance of two pixels (which straightens the staircases). The stages are those of
``polyplan/occupancy.py``: classify (map_server's thresholds), the contour call
(``rasterio.features.shapes``), shapely polygons, small holes dropped, the goal's
component, the conservative simplification. Aims: grid -> polygons (everything after
reading the image) under 2 s, and under 3x the contour call.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from affine import Affine
from rasterio import features
from shapely import affinity
from shapely.geometry import Point, box

from polyplan import occupancy as occ

RES = 0.05
N = 2000


def floor_plan(turn_deg: float):
    """Walls and shelves of a 90 m x 90 m building centred in the 100 m grid."""
    c = N * RES / 2
    floor = box(c - 45, c - 45, c + 45, c + 45)
    walls = floor.buffer(0.3, join_style="mitre").difference(floor)
    shelves = [box(x, y, x + 3.0, y + 1.0)
               for x in np.arange(c - 42, c + 40, 4.1) for y in np.arange(c - 42, c + 40, 4.6)]
    shapes = [walls, *shelves]
    if turn_deg:
        floor = affinity.rotate(floor, turn_deg, origin=(c, c))
        shapes = [affinity.rotate(s, turn_deg, origin=(c, c)) for s in shapes]
    return floor, shapes, (c - 43.5, c - 43.5)


def grid(turn_deg: float, noise: float, seed: int = 0) -> tuple[occ.Grid, tuple]:
    floor, shapes, goal = floor_plan(turn_deg)
    t = Affine(RES, 0, 0, 0, -RES, N * RES)
    grey = np.full((N, N), 205, dtype=np.uint8)  # unknown
    grey[features.rasterize([floor], out_shape=(N, N), transform=t) > 0] = 254
    grey[features.rasterize(shapes, out_shape=(N, N), transform=t) > 0] = 0
    if noise:
        rng = np.random.default_rng(seed)
        k = int(noise * N * N)
        r, col = rng.integers(0, N, k), rng.integers(0, N, k)
        grey[r, col] = np.where(grey[r, col] == 254, 0, grey[r, col])
    if turn_deg:
        goal = tuple(affinity.rotate(Point(goal), turn_deg, origin=(N * RES / 2,) * 2).coords[0])
    labels = occ.classify(grey, None, 255, mode="trinary", negate=False, occupied_thresh=0.65,
                          free_thresh=0.196)
    return occ.Grid(labels, RES, (0.0, 0.0, 0.0), "bench", grey), goal, grey


def run(turn_deg: float, noise: float, repeat: int, simplify_px: float = 1.0) -> dict:
    best: dict[str, float] = {}
    out = {}
    g, goal, grey = grid(turn_deg, noise)
    for _ in range(repeat):
        t = {}
        t0 = time.perf_counter()
        labels = occ.classify(grey, None, 255, mode="trinary", negate=False,
                              occupied_thresh=0.65, free_thresh=0.196)
        t["classify"] = time.perf_counter() - t0
        gg = occ.Grid(labels, RES, (0.0, 0.0, 0.0), "bench", grey)
        free = labels == occ.FREE
        t0 = time.perf_counter()
        shapes = list(features.shapes(free.view(np.uint8), mask=free, connectivity=4,
                                      transform=gg.transform))
        t["contours"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = occ.free_space(gg, simplify=simplify_px * RES, min_obstacle_area=4 * RES * RES,
                             keep=goal,
                             min_area=25 * RES * RES)
        t["free_space"] = time.perf_counter() - t0  # polygonize (the contour call again) + rest
        for k, v in t.items():
            best[k] = min(best.get(k, math.inf), v)
        out = {"shapes": len(shapes), "holes_in": sum(len(s[0]["coordinates"]) - 1 for s in shapes),
               "vertices_in": sum(len(r) for s in shapes for r in s[0]["coordinates"]),
               "holes_out": len(res.polygon.interiors),
               "vertices_out": len(res.polygon.exterior.coords)
               + sum(len(r.coords) for r in res.polygon.interiors)}
    total = best["classify"] + best["free_space"]
    return {**out, **best, "total": total, "ratio": total / best["contours"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one repetition")
    args = ap.parse_args(argv)
    repeat = 1 if args.quick else 3
    cases = [("warehouse, axis-aligned", 0.0, 0.0, 1.0),
             ("warehouse turned 30 deg", 30.0, 0.0, 1.0),
             ("turned 30 deg, simplify 2 px", 30.0, 0.0, 2.0),
             ("axis-aligned + 0.5% noise", 0.0, 0.005, 1.0)]
    print(f"grid {N} x {N} pixels at {RES} m ({N * RES:g} m); best of {repeat}; times in s")
    print()
    print("| grid | free polygons | holes in | vertices in | holes kept | vertices out "
          "| classify | contour call | grid -> polygons | / contour call | aims met |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    ok = True
    for name, turn, noise, simplify_px in cases:
        r = run(turn, noise, repeat, simplify_px)
        met = r["total"] < 2.0 and r["ratio"] < 3.0
        ok &= met
        print(f"| {name} | {r['shapes']} | {r['holes_in']} | {r['vertices_in']} | "
              f"{r['holes_out']} | {r['vertices_out']} | {r['classify']:.3f} | "
              f"{r['contours']:.3f} | {r['total']:.3f} | {r['ratio']:.2f}x | "
              f"{'yes' if met else 'NO'} |")
    print()
    print("grid -> polygons: classify + small obstacles dropped + polygonize (the contour call "
          "and shapely polygons) + the goal's component + simplification (default: one pixel, "
          "which keeps the exact pixel edges when it removes under 10% of the vertices); "
          "aims: < 2 s, < 3x the contour call")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
