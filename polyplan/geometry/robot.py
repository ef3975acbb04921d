"""The robot's size (``robot: {radius: r}``): the free space of its centre.

A disc of radius ``r`` is safe wherever its centre keeps ``r`` from every wall and
obstacle, so the map is replaced by the free space shrunk by ``r`` (shapely
``buffer(-r)``) with *mitred* joins: the obstacles and walls grow by ``r`` and their
corners stay corners, so the result is again a polygon with straight edges. A mitred
corner lies farther from the obstacle than the disc's rounded one (and a bevel, where the
mitre would be very long, is farther than ``r`` too), so the shrunk map is inside the exact
one: safe for the centre means at least ``r`` from everything original.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Point, Polygon

from ..errors import GeometryError
from .polygon import Environment, RingInput, build_environment, fmt_num, fmt_point


def _parts(geom) -> list[Polygon]:
    if isinstance(geom, Polygon):
        return [] if geom.is_empty else [geom]
    if isinstance(geom, MultiPolygon):
        return [g for g in geom.geoms if not g.is_empty]
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]


def inflate(env: Environment, radius: float, keep=None,
            notes: list[str] | None = None,
            what: str = "robot.radius") -> tuple[Environment, Polygon]:
    """The free space of a robot of ``radius``, and the original free space (for figures).

    ``keep``: a point (the goal) whose part is kept when the shrunk space falls apart; by
    default the largest part. The part is chosen *after* the shrinking, so a gap narrower
    than the robot never joins it to another one. Holes keep their names; holes that grew
    into each other take their names joined with ``-`` (``a-b``); a hole that grew into the
    wall is gone. ``notes``: a line saying what was dropped is appended to it."""
    original = env.polygon
    shrunk = original.buffer(-radius, join_style="mitre", mitre_limit=5.0)
    parts = _parts(shrunk)
    where = "robot.radius"
    if not parts:
        raise GeometryError(f"a robot of radius {fmt_num(radius)} does not fit anywhere in "
                            "the free space" + ("" if what == where else f" ({what})"),
                            where=where)
    if len(parts) > 1:
        if keep is not None:
            p = Point(keep)
            inside = [g for g in parts if g.distance(p) <= env.tol]
            if not inside:
                raise GeometryError(
                    f"objective.goal {fmt_point(keep)} is closer than the robot radius "
                    f"{fmt_num(radius)} to a wall or an obstacle"
                    + ("" if what == where else f" ({what})"), where=where)
            part = inside[0]
        else:
            part = max(parts, key=lambda g: g.area)
    else:
        part = parts[0]
    if notes is not None:
        dropped = [g for g in parts if g is not part]
        notes.append(f"{what} {fmt_num(radius)}: the free space of the robot's controlled "
                     f"point has area {part.area:.6g}; {len(dropped)} part(s) of area "
                     f"{sum(g.area for g in dropped):.6g} cut off by gaps narrower than the "
                     "robot dropped")
    part = shapely.set_precision(part, 0.0)
    boundary = RingInput(f"{where} (the boundary shrunk by {fmt_num(radius)})",
                         np.asarray(part.exterior.coords)[:-1])
    holes = []
    used: dict[str, int] = {}
    for ring in part.interiors:
        poly = Polygon(ring)
        names = [h.name for h in env.holes if poly.contains(Polygon(h.vertices).representative_point())]
        name = "-".join(names)[:100] if names else f"grown{len(holes)}"
        used[name] = used.get(name, 0) + 1
        if used[name] > 1:
            name = f"{name[:90]}-{used[name]}"
        holes.append(RingInput(f"{where} (hole {name} grown by {fmt_num(radius)})",
                               np.asarray(ring.coords)[:-1], name))
    return build_environment(boundary, holes), original


def clearance(original: Polygon, points: np.ndarray) -> float:
    """The smallest distance from ``points`` to the original walls and obstacles."""
    rings = shapely.union_all([original.exterior, *original.interiors])
    return float(shapely.distance(rings, shapely.points(np.asarray(points, dtype=float))).min())
