"""Small helpers to set up single-cell synthesis problems in tests."""

from __future__ import annotations

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from shapely.geometry import MultiPoint

from polyplan.cellspec import cell_spec
from polyplan.synthesis import BoxSet, ConicCache, first_order, second_order, solve_cell
from polyplan.synthesis.design import ControllerCell, Controllers

CACHE = ConicCache()
W1 = {"beta": 1.0, "S_l": 1.0, "S_b": 1.0, "S_w": 1.0}


def convex_cell(points) -> np.ndarray:
    """CCW vertices of the convex hull, with (near-)collinear vertices dropped."""
    hull = MultiPoint([tuple(p) for p in points]).convex_hull
    if hull.geom_type != "Polygon":
        return None
    ring = np.array(hull.exterior.coords)[:-1]
    if len(ring) < 3:
        return None
    keep = []
    n = len(ring)
    scale = np.ptp(ring, axis=0).max()
    for i in range(n):
        u, v, w = ring[i - 1], ring[i], ring[(i + 1) % n]
        d = w - u
        dist = abs(d[0] * (v[1] - u[1]) - d[1] * (v[0] - u[0])) / np.hypot(*d)
        if dist > 1e-3 * scale:
            keep.append(v)
    ring = np.array(keep)
    if len(ring) < 3:
        return None
    x, y = ring[:, 0], ring[:, 1]
    if np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y) < 0:
        ring = ring[::-1]
    return ring


def spec(vertices, mode="exit", face=0):
    vertices = np.asarray(vertices, dtype=float)
    if mode == "exit":
        return cell_spec(0, vertices, "exit", face, None, 1)
    return cell_spec(0, vertices, "goal", None, face, None)


def problem(cell, order=1, K_h=None, K_V=None, K_vel=(1.0,), u_max=1.0, v_max=1.0,
            weights=W1):
    offset = cell.vertices.mean(axis=0)
    local = cell.translated(offset)
    if order == 1:
        return first_order(local, offset, K_h or [1.0], K_V or [0.02], BoxSet.box(u_max), weights)
    return second_order(local, offset, K_h or [0.06, 0.5], K_V or [0.01, 0.5], list(K_vel),
                        None if u_max is None else BoxSet.box(u_max), BoxSet.box(v_max), weights)


def solve(prob, **kw):
    return solve_cell(prob, CACHE, **kw)


def controllers_for(cell, res, order=1, K_h=None, K_V=None, K_vel=(1.0,), u_max=1.0, v_max=1.0):
    """Wrap one solved cell as a Controllers value (for the certificate)."""
    if order == 1:
        gains = {"K_h": K_h or [1.0], "K_V": K_V or [0.02]}
        cg = {"k": res.block("k")}
        vel = None
    else:
        gains = {"K_h": K_h or [0.06, 0.5], "K_V": K_V or [0.01, 0.5], "K_vel": list(K_vel)}
        cg = {"K1": res.block("K1").reshape(2, -1), "K2": res.block("K2").reshape(2, 2)}
        vel = BoxSet.box(v_max)
    ctrl = Controllers("t", order, gains, None if u_max is None else BoxSet.box(u_max), vel, [])
    cc = ControllerCell(cell, res.status, cg, {}, res.objective)
    ctrl.cells.append(cc)
    return ctrl, cc


@st.composite
def random_cell(draw):
    pts = draw(st.lists(st.tuples(st.floats(-20, 20), st.floats(-20, 20)), min_size=3,
                        max_size=8))
    ring = convex_cell(pts)
    assume(ring is not None)
    d = np.ptp(ring, axis=0)
    assume(d.min() > 1.0)
    mode = draw(st.sampled_from(["exit", "goal"]))
    face = draw(st.integers(0, len(ring) - 1))
    return spec(ring + draw(st.sampled_from([0.0, 100.0])), mode, face)


def bisect_radius(ok, hi: float) -> float:
    """The largest radius for which ``ok`` (feasibility, monotone in the radius) holds, by
    doubling ``hi`` until it fails and then 60 halvings: the tests' independent check of a
    radius LP."""
    lo = 0.0
    while ok(hi):
        hi *= 2
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo
