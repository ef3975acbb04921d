"""Clean and validate the environment; H-representation of a convex cell (FORMULATION 1).

Cleaning removes what carries no geometry (repeated closing point, duplicate vertices,
vertices on a straight run) and makes touching rings share their touch point exactly.
It never repairs: a self-intersection, a hole outside the boundary or two overlapping
holes is a :class:`GeometryError` that says why and where.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from ..errors import GeometryError
from ..tolerances import AREA_TOL, geom_tol


@dataclass(frozen=True)
class RingInput:
    """One ring as the user wrote it, with the place it came from (for error messages)."""

    where: str
    vertices: np.ndarray  # (k, 2)
    name: str | None = None  # hole name; None for the outer boundary


@dataclass(frozen=True)
class Hole:
    name: str
    vertices: np.ndarray  # (k, 2), clockwise (shapely's convention for interiors)
    where: str


@dataclass(frozen=True)
class Environment:
    """The cleaned, valid free space: outer ring CCW, holes CW, no duplicate or collinear
    vertices except touch points shared by two rings."""

    boundary: np.ndarray  # (k, 2), counter-clockwise
    holes: tuple[Hole, ...]
    scale: float  # diagonal of the boundary's bounding box
    boundary_where: str = "environment.boundary"
    #: with ``robot.radius``: the free space as drawn in the map, before it was shrunk
    original: Polygon | None = None
    radius: float = 0.0  # robot.radius (the unicycle: robot.radius + dynamics.lookahead)
    #: what the free space was shrunk by, for messages and the decompose summary
    eroded_by: str = "robot.radius"
    #: what reading the map dropped or changed, one line each (occupancy grids, the
    #: robot's radius): ``validate`` and ``run`` print them, the decompose summary lists them
    notes: tuple[str, ...] = ()
    #: an occupancy map's grid image, drawn under the cells (``polyplan.occupancy.Backdrop``)
    backdrop: Any = None

    @property
    def tol(self) -> float:
        return geom_tol(self.scale)

    @cached_property
    def polygon(self) -> Polygon:
        return free_space_polygon(self.boundary, [h.vertices for h in self.holes])

    @property
    def area(self) -> float:
        return float(self.polygon.area)

    def hole(self, name: str) -> Hole | None:
        return next((h for h in self.holes if h.name == name), None)

    def locate(self, point) -> str | None:
        """``None`` if ``point`` is in the (closed) free space, else a reason that names it."""
        p = Point(point)
        if self.polygon.distance(p) <= self.tol:
            return None
        if self.original is not None and self.original.distance(p) <= self.tol:
            walls = shapely.union_all([self.original.exterior, *self.original.interiors])
            if self.original.contains(p) and walls.distance(p) >= self.radius:
                return (f"point {fmt_point(point)} keeps {self.eroded_by} from every wall, but the "
                        "free space shrunk by the radius falls apart and it is not in the part "
                        "that is kept (the one with the goal, or the largest)")
            return (f"point {fmt_point(point)} is closer than {self.eroded_by} to a wall or an "
                    "obstacle (outside the free space of the robot's controlled point)"
                    if self.eroded_by != "robot.radius" else
                    f"point {fmt_point(point)} is closer than robot.radius to a wall or an "
                    "obstacle (outside the free space of the robot's centre)")
        for h in self.holes:
            if Polygon(h.vertices).contains(p):
                return f"point {fmt_point(point)} is inside hole '{h.name}'"
        return f"point {fmt_point(point)} is outside the free space"

    @property
    def n_vertices(self) -> int:
        return len(self.boundary) + sum(len(h.vertices) for h in self.holes)


def fmt_num(x: float) -> str:
    return f"{float(x):.10g}"


def fmt_point(p) -> str:
    """``(x, y)`` with 10 significant digits; a coordinate below 1e-12 of the other one's
    size is round-off of a zero (a point computed in a cell's frame and moved back) and
    prints as 0."""
    x, y = float(p[0]), float(p[1])
    big = max(abs(x), abs(y))
    if abs(x) < 1e-12 * big:
        x = 0.0
    if abs(y) < 1e-12 * big:
        y = 0.0
    return f"({fmt_num(x)}, {fmt_num(y)})"


def map_scale(points: np.ndarray) -> float:
    span = np.ptp(np.asarray(points, dtype=float), axis=0)
    return float(np.hypot(*span)) or 1.0


# --------------------------------------------------------------------------- cleaning


def _drop_duplicates(ring: np.ndarray, tol: float) -> np.ndarray:
    """Drop the closing point and consecutive points closer than ``tol``."""
    keep = [ring[0]]
    for p in ring[1:]:
        if np.hypot(*(p - keep[-1])) > tol:
            keep.append(p)
    while len(keep) > 1 and np.hypot(*(keep[-1] - keep[0])) <= tol:
        keep.pop()
    return np.array(keep, dtype=float).reshape(-1, 2)


def snap_across(rings: list[np.ndarray], tol: float) -> list[np.ndarray]:
    """Make points of different rings that are within ``tol`` of each other identical."""
    pts = np.concatenate(rings)
    # the pairs within tol (shapely's tree: scipy.spatial would cost 0.4 s to import)
    geoms = shapely.points(pts)
    i, j = shapely.STRtree(geoms).query(geoms, predicate="dwithin", distance=tol)
    pairs = np.column_stack([i[i < j], j[i < j]])
    if len(pairs) == 0:
        return rings
    parent = np.arange(len(pts))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in pairs:
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    snapped = pts[[find(i) for i in range(len(pts))]]
    out, start = [], 0
    for r in rings:
        out.append(snapped[start : start + len(r)])
        start += len(r)
    return out


def _node_rings(rings: list[np.ndarray], tol: float) -> list[np.ndarray]:
    """Insert into each ring the vertices of *other* rings that lie inside one of its edges,
    so that rings which touch at a point share that point as a vertex."""
    if not rings or not sum(len(r) for r in rings):
        return rings
    # the ring of each point and of the edge from it, the edge's number in its ring
    all_pts, ring_of, _, nxt = ring_neighbours(rings)
    starts = np.concatenate([[0], np.cumsum([len(r) for r in rings])[:-1]]).astype(np.int64)
    edge_of = np.arange(len(all_pts)) - starts[ring_of]
    seg_arr = np.stack([all_pts, all_pts[nxt]], axis=1)
    tree = shapely.STRtree(shapely.linestrings(seg_arr))
    p_idx, s_idx = tree.query(shapely.points(all_pts), predicate="dwithin", distance=tol)
    # every point is within tol of its own ring's two edges: only the others can be a
    # touch (in query order, as the loop over all pairs met them)
    other = ring_of[p_idx] != ring_of[s_idx]
    inserts: dict[tuple[int, int], list[np.ndarray]] = {}
    for pi, si in zip(p_idx[other].tolist(), s_idx[other].tolist(), strict=True):
        p = all_pts[pi]
        a, b = seg_arr[si]
        if np.hypot(*(p - a)) <= tol or np.hypot(*(p - b)) <= tol:
            continue
        inserts.setdefault((int(ring_of[si]), int(edge_of[si])), []).append(p)
    if not inserts:
        return rings
    out = []
    for r_id, r in enumerate(rings):
        new = []
        for e in range(len(r)):
            new.append(r[e])
            extra = inserts.get((r_id, e))
            if extra:
                a = r[e]
                d = r[(e + 1) % len(r)] - a
                extra = sorted({tuple(p) for p in extra}, key=lambda p: np.dot(np.subtract(p, a), d))
                new.extend(np.array(extra))
        out.append(np.array(new))
    return out


def _drop_collinear(ring: np.ndarray, tol: float, keep: set[tuple[float, float]]) -> np.ndarray:
    """Remove vertices lying on the straight segment between their neighbours (not spikes,
    which are an error for validation to report, and not touch points in ``keep``)."""
    pts = [tuple(p) for p in ring]
    changed = True
    while changed and len(pts) > 3:
        changed = False
        i = 0
        while i < len(pts) and len(pts) > 3:
            u, v, w = (np.array(pts[(i - 1) % len(pts)]), np.array(pts[i]),
                       np.array(pts[(i + 1) % len(pts)]))
            if pts[i] not in keep and is_collinear_run(u, v, w, tol):
                pts.pop(i)
                changed = True
            else:
                i += 1
    return np.array(pts, dtype=float)


def ring_neighbours(rings: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All rings' points in one array, with each point's ring and the positions of its
    predecessor and successor in its ring (cyclic): the per-vertex tests of all rings at
    once, with no numpy call per ring."""
    sizes = np.array([len(r) for r in rings], dtype=np.int64)
    pts = np.concatenate(rings).reshape(-1, 2).astype(float, copy=False)
    ring_of = np.repeat(np.arange(len(rings)), sizes)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    pos = np.arange(len(pts))
    nxt, prv = pos + 1, pos - 1
    nonempty = sizes > 0
    first, last = starts[nonempty], (starts + sizes - 1)[nonempty]
    nxt[last], prv[first] = first, last
    return pts, ring_of, prv, nxt


def _drop_all_duplicates(rings: list[np.ndarray], tol: float) -> list[np.ndarray]:
    """:func:`_drop_duplicates` of every ring. Most rings have no closing point and no
    repeated one: the distances it tests (to the next point, and last to first) are computed
    for all rings at once, and only the rings where one is within ``tol`` are walked."""
    if not rings:
        return []
    pts, ring_of, _, nxt = ring_neighbours(rings)
    step = np.hypot(*(pts[nxt] - pts).T)
    walk = np.zeros(len(rings), dtype=bool)
    walk[ring_of[~(step > tol)]] = True  # (a NaN is walked too)
    return [_drop_duplicates(r, tol) if walk[i] or len(r) < 2
            else np.array(r, dtype=float).reshape(-1, 2) for i, r in enumerate(rings)]


def _drop_all_collinear(rings: list[np.ndarray], tol: float) -> list[np.ndarray]:
    """:func:`_drop_collinear` of every ring, the touch points kept. The distance test of
    :func:`is_collinear_run` is computed for every vertex of every ring at once (the same
    arithmetic); only the rings with a vertex that passes it are walked."""
    if not rings:
        return []
    pts, ring_of, prv, nxt = ring_neighbours(rings)
    u, w = pts[prv], pts[nxt]
    d = w - u
    length = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.abs(d[:, 0] * (pts[:, 1] - u[:, 1]) - d[:, 1] * (pts[:, 0] - u[:, 0])) / length
    walk = np.zeros(len(rings), dtype=bool)
    walk[ring_of[~(length <= tol) & ~(dist > tol)]] = True  # (a NaN is walked too)
    if not walk.any():
        return [np.array(r, dtype=float) for r in rings]
    # Touch points (a vertex shared by two rings) must survive collinear-vertex removal.
    count: dict[tuple[float, float], set[int]] = {}
    for r_id, ring in enumerate(rings):
        for p in map(tuple, ring.tolist()):  # the floats of tuple(p), as dict keys
            count.setdefault(p, set()).add(r_id)
    shared = {p for p, ids in count.items() if len(ids) > 1}
    return [_drop_collinear(r, tol, shared) if walk[i] else np.array(r, dtype=float)
            for i, r in enumerate(rings)]


def is_collinear_run(u: np.ndarray, v: np.ndarray, w: np.ndarray, tol: float) -> bool:
    """``v`` lies on the segment from ``u`` to ``w`` (within ``tol``), going forward."""
    d = w - u
    length = np.hypot(*d)
    if length <= tol:
        return False
    dist = abs(d[0] * (v[1] - u[1]) - d[1] * (v[0] - u[0])) / length
    return dist <= tol and np.dot(v - u, d) > 0 and np.dot(w - v, d) > 0


def signed_area(ring: np.ndarray) -> float:
    """The shoelace area (positive counter-clockwise), about the ring's first vertex: far
    from the origin the products about the origin cancel (a 10-unit square at 1e9 had area
    0)."""
    r = np.asarray(ring, dtype=float)
    r = r - r[0]
    x, y = r[:, 0], r[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


# ------------------------------------------------------------------------- validation

_REASON = re.compile(r"^(?P<what>[^\[]+)\[(?P<x>\S+) (?P<y>\S+)\]")


def _reason(geom) -> tuple[str, tuple[float, float] | None]:
    text = shapely.is_valid_reason(geom)
    m = _REASON.match(text)
    if not m:
        return text, None
    return m.group("what").strip(), (float(m.group("x")), float(m.group("y")))


def _all_collinear(ring: np.ndarray, tol: float) -> bool:
    rel = ring - ring[0]
    far = rel[np.argmax(np.hypot(*rel.T))]
    length = np.hypot(*far)
    if length <= tol:
        return True
    return bool(np.max(np.abs(far[0] * rel[:, 1] - far[1] * rel[:, 0])) / length <= tol)


def _check_ring(r: RingInput, ring: np.ndarray, tol: float) -> None:
    if len(ring) < 3:
        raise GeometryError(
            f"needs at least 3 distinct, non-collinear vertices, got {len(ring)} "
            "after removing duplicate and collinear ones", where=r.where)
    if _all_collinear(ring, tol):
        raise GeometryError("all vertices are collinear: the ring encloses no area", where=r.where)
    poly = Polygon(ring)
    if poly.is_valid:
        return
    what, at = _reason(poly)
    if "self-intersection" in what.lower() or "self intersection" in what.lower():
        where_txt = f" at {fmt_point(at)}" if at else ""
        raise GeometryError(f"the ring intersects itself{where_txt}", where=r.where)
    raise GeometryError(f"invalid ring: {what}" + (f" at {fmt_point(at)}" if at else ""),
                        where=r.where)


def _linearrings(rings: list[np.ndarray]) -> np.ndarray:
    """``[LinearRing(r) for r in rings]`` in one call (the same coordinates)."""
    if not rings:
        return np.empty(0, dtype=object)
    coords = np.concatenate(rings)
    index = np.repeat(np.arange(len(rings)), [len(r) for r in rings])
    return shapely.linearrings(coords, indices=index)


def free_space_polygon(boundary: np.ndarray, holes: list[np.ndarray]) -> Polygon:
    """``Polygon(boundary, holes)``, the holes' rings made in one call (the same polygon,
    without a ring object built per hole: 30 ms on 3,000 holes)."""
    if not holes:
        return Polygon(boundary)
    return shapely.polygons(shapely.linearrings(boundary), holes=_linearrings(holes))


def _polygons(rings: list[np.ndarray]) -> np.ndarray:
    """``[Polygon(r) for r in rings]`` in one call (the same coordinates, so the same
    polygons)."""
    return shapely.polygons(_linearrings(rings))


def _by_size(rings: list[np.ndarray]) -> dict[int, list[int]]:
    groups: dict[int, list[int]] = {}
    for i, r in enumerate(rings):
        groups.setdefault(len(r), []).append(i)
    return groups


def signed_areas(P: np.ndarray) -> np.ndarray:
    """:func:`signed_area` of ``G`` polygons of ``n`` vertices each, ``P`` of shape
    ``(G, n, 2)``, at once: the same products about the first vertex, each sum a ``matmul``
    of a row by a column, which numpy computes with the dot product ``signed_area`` uses,
    so the same floats (a test compares them on random polygons of 3 to 200 vertices)."""
    r = np.asarray(P, dtype=float)
    r = r - r[:, :1]
    x, y = r[..., 0], r[..., 1]
    xy = (x[:, None, :] @ np.roll(y, -1, axis=1)[:, :, None])[:, 0, 0]
    yx = (np.roll(x, -1, axis=1)[:, None, :] @ y[:, :, None])[:, 0, 0]
    return 0.5 * (xy - yx)


def ring_areas(rings: list[np.ndarray]) -> list[float]:
    """:func:`signed_area` of every ring (:func:`signed_areas`, rings of a size at once)."""
    out = [0.0] * len(rings)
    for ids in _by_size(rings).values():
        for i, a in zip(ids, signed_areas(np.stack([rings[i] for i in ids])).tolist(),
                        strict=True):
            out[i] = a
    return out


def _rings_pass(rings: list[np.ndarray], tol: float) -> bool:
    """Would :func:`_check_ring` pass every ring? Its tests for all rings at once (the
    same arithmetic, rings with as many vertices together, and GEOS's validity of the
    same polygons): when one fails, the rings are checked one by one for the message."""
    if any(len(r) < 3 for r in rings):
        return False
    for ids in _by_size(rings).values():
        rel = np.stack([rings[i] for i in ids])
        rel = rel - rel[:, :1]  # (G, n, 2)
        far = rel[np.arange(len(ids)), np.argmax(np.hypot(rel[..., 0], rel[..., 1]), axis=1)]
        length = np.hypot(far[:, 0], far[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            spread = np.max(np.abs(far[:, :1] * rel[..., 1] - far[:, 1:] * rel[..., 0]),
                            axis=1) / length
        if bool(((length <= tol) | (spread <= tol)).any()):  # _all_collinear
            return False
    return bool(shapely.is_valid(_polygons(rings)).all())


def _shared_span(a: Polygon, b: Polygon, tol: float) -> str | None:
    """``"from (x, y) to (x, y)"`` where the two boundaries share a segment, else None."""
    inter = a.boundary.intersection(b.boundary)
    for g in getattr(inter, "geoms", [inter]):
        if isinstance(g, LineString) and g.length > tol:
            return f"from {fmt_point(g.coords[0])} to {fmt_point(g.coords[-1])}"
    return None


def _hole_label(h: RingInput) -> str:
    return f"'{h.name}'"


def build_environment(boundary: RingInput, holes: list[RingInput]) -> Environment:
    """Clean and validate the rings; raise :class:`GeometryError` naming the first problem."""
    for r in [boundary, *holes]:
        if len(r.vertices) < 3:
            raise GeometryError(f"needs at least 3 vertices, got {len(r.vertices)}", where=r.where)
    scale = map_scale(boundary.vertices)
    tol = geom_tol(scale)
    inputs = [boundary, *holes]
    rings = _drop_all_duplicates([np.asarray(r.vertices, dtype=float) for r in inputs], tol)
    for r, ring in zip(inputs, rings, strict=True):
        if len(ring) < 3:
            raise GeometryError(f"needs at least 3 distinct vertices, got {len(ring)}", where=r.where)
    rings = snap_across(rings, tol)
    rings = _drop_all_duplicates(rings, tol)
    rings = _node_rings(rings, tol)
    rings = _drop_all_collinear(rings, tol)
    if not _rings_pass(rings, tol):  # then one of them fails: say which, and why
        for r, ring in zip(inputs, rings, strict=True):
            _check_ring(r, ring, tol)
    # Orientation: boundary CCW, holes CW.
    rings = [ring if (area > 0) == (i == 0) else ring[::-1].copy()
             for i, (ring, area) in enumerate(zip(rings, ring_areas(rings), strict=True))]

    outer = Polygon(rings[0])
    hole_polys = list(_polygons(rings[1:]))
    area_eps = AREA_TOL * outer.area
    shapely.prepare(outer)
    # most holes lie properly inside: only the others need the detailed (slower) checks
    proper = shapely.contains_properly(outer, np.array(hole_polys, dtype=object)) if holes else []
    for h, hp, ok in zip(holes, hole_polys, proper, strict=True):
        if ok:
            continue
        if not outer.intersects(hp) or outer.intersection(hp).area <= area_eps:
            raise GeometryError(
                f"hole {_hole_label(h)} lies outside the boundary "
                f"(vertex {fmt_point(hp.exterior.coords[0])})", where=h.where)
        outside = hp.difference(outer)
        if outside.area > area_eps:
            at = outside.representative_point()
            raise GeometryError(
                f"hole {_hole_label(h)} crosses the boundary: part of it lies outside, "
                f"e.g. at {fmt_point((at.x, at.y))}", where=h.where)
        span = _shared_span(outer, hp, tol)
        if span is not None:
            raise GeometryError(
                f"hole {_hole_label(h)} runs along the boundary {span}; carve it into the "
                "boundary instead (holes may touch the boundary only at points)", where=h.where)
    if hole_polys:
        tree = shapely.STRtree(hole_polys)
        left, right = tree.query(hole_polys, predicate="intersects")
        for i, j in sorted({(min(a, b), max(a, b)) for a, b in zip(left, right, strict=True)
                            if a != b}):
            a, b = hole_polys[i], hole_polys[j]
            inter = a.intersection(b)
            hi, hj = holes[i], holes[j]
            if inter.area > area_eps:
                if a.covers(b) or b.covers(a):
                    inner, outer_h = (hj, hi) if a.covers(b) else (hi, hj)
                    raise GeometryError(
                        f"hole {_hole_label(inner)} lies inside hole {_hole_label(outer_h)}",
                        where=inner.where)
                at = inter.representative_point()
                raise GeometryError(
                    f"hole {_hole_label(hj)} overlaps hole {_hole_label(hi)} "
                    f"(overlap area {fmt_num(inter.area)} around {fmt_point((at.x, at.y))})",
                    where=hj.where)
            span = _shared_span(a, b, tol)
            if span is not None:
                raise GeometryError(
                    f"hole {_hole_label(hj)} shares an edge with hole {_hole_label(hi)} {span}; "
                    "merge them into one hole (holes may touch each other only at points)",
                    where=hj.where)
    for ring in rings:  # an Environment is a value: its arrays cannot be edited in place
        ring.flags.writeable = False
    env = Environment(
        boundary=rings[0],
        holes=tuple(Hole(name=h.name or f"hole{i}", vertices=r, where=h.where)
                    for i, (h, r) in enumerate(zip(holes, rings[1:], strict=True))),
        scale=scale,
        boundary_where=boundary.where,
    )
    poly = env.polygon
    if not poly.is_valid:
        what, at = _reason(poly)
        at_txt = f" at {fmt_point(at)}" if at else ""
        if "disconnected" in what.lower():
            raise GeometryError(
                f"the holes cut the free space into separate pieces (they touch the boundary "
                f"or each other in a closed chain{at_txt}); the free space must be connected",
                where="environment")
        raise GeometryError(f"invalid free space: {what}{at_txt}", where="environment")
    return env


# ----------------------------------------------------------------- H-representation


def interior_angles(vertices: np.ndarray) -> np.ndarray:
    """The interior angle (radians) at every vertex of a polygon."""
    P = np.asarray(vertices, dtype=float)
    a = np.roll(P, 1, axis=0) - P
    b = np.roll(P, -1, axis=0) - P
    cos = np.einsum("ij,ij->i", a, b) / np.maximum(np.hypot(*a.T) * np.hypot(*b.T), 1e-300)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def diameter(vertices: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The longest distance between two vertices, and the two vertices."""
    P = np.asarray(vertices, dtype=float)
    best = (-1.0, P[0], P[0])
    for i in range(len(P)):
        d = np.hypot(*(P - P[i]).T)
        j = int(np.argmax(d))
        if d[j] > best[0]:
            best = (float(d[j]), P[i], P[j])
    return best


def halfspaces(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """H-representation ``A x <= b`` of a CCW convex polygon (FORMULATION 1).

    Row ``i`` is the outward unit normal of face ``i`` (the edge ``p_i -> p_{i+1}``) and
    ``b_i = a_i . p_i``.
    """
    p = np.asarray(vertices, dtype=float)
    d = np.roll(p, -1, axis=0) - p
    normals = np.column_stack([d[:, 1], -d[:, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, np.einsum("ij,ij->i", normals, p)
