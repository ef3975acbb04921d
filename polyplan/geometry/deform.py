"""Deformation specs -> moved vertex tables, and validity of the deformed cells
(FORMULATION 8). The cells keep their vertex-id lists; only the coordinates move.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import cos, radians, sin

import numpy as np
import shapely
from shapely.geometry import Polygon

from ..errors import GeometryError
from .decompose import Decomposition
from .polygon import Environment, fmt_point, signed_area


@dataclass(frozen=True)
class Variant:
    """One concrete deformation: a label, the new vertex table, and an affine map of the
    plane when the deformation is one (to carry start points along), else None."""

    label: str
    vertices: np.ndarray
    affine: tuple[np.ndarray, np.ndarray] | None = None  # x -> A x + b
    magnitude: float = 1.0  # fraction of the full deformation (sweeps), or jitter radius


def _find(vertices: np.ndarray, p, tol: float, where: str) -> int:
    d = np.hypot(*(vertices - np.asarray(p, dtype=float)).T)
    i = int(np.argmin(d))
    if d[i] > tol:
        raise GeometryError(f"no vertex at {fmt_point(p)} (nearest: {fmt_point(vertices[i])}, "
                            f"{d[i]:.3g} away)", where=where)
    return i


def _hole_transform(env: Environment, spec) -> tuple[np.ndarray, np.ndarray]:
    ring = env.hole(spec.hole).vertices
    c = np.array(Polygon(ring).centroid.coords[0])
    if spec.scale is not None:
        A = spec.scale * np.eye(2)
    elif spec.rotate_deg is not None:
        t = radians(spec.rotate_deg)
        A = np.array([[cos(t), -sin(t)], [sin(t), cos(t)]])
    else:
        return np.eye(2), np.asarray(spec.translate, dtype=float)
    return A, c - A @ c


def _carry_anchors(dec: Decomposition, moved: np.ndarray, fixed: set[int]) -> np.ndarray:
    """Vertices made on an edge (wall points, split points) follow that edge: a moved wall
    or hole carries them along (in creation order, so an anchor on an anchored vertex
    follows it too). Vertices the deformation names itself (``fixed``) stay where it put
    them."""
    for a in dec.anchors:
        if a.vertex not in fixed:
            moved[a.vertex] = (1.0 - a.t) * moved[a.a] + a.t * moved[a.b]
    return moved


def variants(spec, env: Environment, dec: Decomposition, where: str) -> list[Variant]:
    """The concrete vertex tables of one deformation spec (a sweep gives ``steps`` of
    them, jitter ``samples`` per radius)."""
    V = dec.vertices
    tol = 1e-6 * env.scale
    kind = spec.kind
    out = []
    if kind == "jitter":
        rng = np.random.default_rng(spec.seed)
        for frac in (0.25, 0.5, 0.75, 1.0):
            r = spec.jitter * frac
            for k in range(spec.samples):
                ang = rng.uniform(0, 2 * np.pi, len(V))
                rad = r * np.sqrt(rng.uniform(0, 1, len(V)))  # uniform in the disc
                moved = V + np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
                out.append(Variant(f"{spec.name}[r={r:.4g}, #{k}]", moved, None, r))
        return out
    for step in range(1, spec.steps + 1):
        t = step / spec.steps
        label = spec.name if spec.steps == 1 else f"{spec.name}[{t:.3g}]"
        if kind == "move":
            moved = V.copy()
            named = set()
            for j, mv in enumerate(spec.move):
                i = _find(V, mv.from_, tol, f"{where}.move[{j}].from")
                moved[i] = V[i] + t * (np.asarray(mv.to) - V[i])
                named.add(i)
            out.append(Variant(label, _carry_anchors(dec, moved, named), None, t))
            continue
        if kind == "hole":
            A, b = _hole_transform(env, spec)
            A = np.eye(2) + t * (A - np.eye(2))
            b = t * b
            ring = env.hole(spec.hole).vertices
            ids = [_find(V, p, tol, f"{where}.hole") for p in ring]
            moved = V.copy()
            moved[ids] = V[ids] @ A.T + b
            out.append(Variant(label, _carry_anchors(dec, moved, set(ids)), None, t))
            continue
        if kind == "stretch":
            A, b = np.diag(spec.stretch).astype(float), np.zeros(2)
        else:
            A = np.array(spec.affine, dtype=float)
            b = np.zeros(2) if spec.offset is None else np.asarray(spec.offset, dtype=float)
        A = np.eye(2) + t * (A - np.eye(2))
        b = t * b
        out.append(Variant(label, V @ A.T + b, (A, b), t))
    return out


def convex_overlap_area(P: np.ndarray, Q: np.ndarray) -> float:
    """Area of the intersection of two convex CCW polygons, by clipping ``P`` with each
    half-plane of ``Q`` (exact up to round-off; GEOS's overlay has been seen to return a
    wrong area for convex polygons that share a vertex and a collinear edge)."""
    poly = [np.asarray(p, dtype=float) for p in P]
    n = len(Q)
    for k in range(n):
        a, b = Q[k], Q[(k + 1) % n]
        d = b - a

        def side(p, a=a, d=d):
            return d[0] * (p[1] - a[1]) - d[1] * (p[0] - a[0])  # > 0: inside (left)

        out = []
        for i in range(len(poly)):
            p, q = poly[i], poly[(i + 1) % len(poly)]
            sp, sq = side(p), side(q)
            if sp >= 0:
                out.append(p)
            if (sp >= 0) != (sq >= 0):
                out.append(p + (q - p) * (sp / (sp - sq)))
        poly = out
        if len(poly) < 3:
            return 0.0
    return max(signed_area(np.array(poly)), 0.0)


def invalid_cells(dec: Decomposition, vertices: np.ndarray, tol: float) -> dict[int, str]:
    """Cells that the deformation broke, with the reason: flipped orientation, lost strict
    convexity, or overlapping another cell."""
    bad: dict[int, str] = {}
    polys = []
    for c, cell in enumerate(dec.cells):
        P = vertices[list(cell)]
        polys.append(Polygon(P))
        if signed_area(P) <= 0:
            bad[c] = "its orientation flipped (a vertex was pushed through a face)"
            continue
        n = len(P)
        for k in range(n):
            u, v, w = P[k - 1], P[k], P[(k + 1) % n]
            d = w - u
            turn = -(d[0] * (v[1] - u[1]) - d[1] * (v[0] - u[0])) / max(np.hypot(*d), 1e-300)
            if turn <= tol:
                bad[c] = f"it is no longer strictly convex at {fmt_point(v)}"
                break
    valid = [i for i in range(len(polys)) if i not in bad and polys[i].is_valid]
    if valid:
        arr = np.array([polys[i] for i in valid], dtype=object)
        left, right = shapely.STRtree(arr).query(arr)  # bounding boxes; the area is exact
        for a, b in zip(left, right, strict=True):
            i, j = valid[a], valid[b]
            if i < j and convex_overlap_area(vertices[list(dec.cells[i])],
                                             vertices[list(dec.cells[j])]) \
                    > 1e-9 * polys[i].area:
                bad.setdefault(i, f"it overlaps cell {j}")
                bad.setdefault(j, f"it overlaps cell {i}")
    return bad
