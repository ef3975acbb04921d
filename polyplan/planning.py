"""High-level plan: one exit face per cell (FORMULATION 2).

The adjacency graph has a node per cell and an edge per shared face, weighted by the
length of the path centroid -> face midpoint -> centroid. Stabilization runs a
multi-source Dijkstra from the goal cells. Patrol finds a simple cycle (>= 3 cells) that
winds once around a named hole in the requested direction, or that visits the cells of
the given waypoints in order; every other cell exits along its shortest path to the cycle.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import atan2, cos, sin

import networkx as nx
import numpy as np
from shapely.geometry import Polygon

from .errors import PlanError
from .geometry.decompose import Decomposition
from .geometry.polygon import Environment, fmt_point
from .tolerances import GEOM_TOL
from .vocab import GOAL, STABILIZE, Mode, ObjectiveKind


@dataclass(frozen=True)
class CellPlan:
    cell: int
    mode: Mode
    exit_face: int | None  # face of this cell to leave through (exit mode)
    next_cell: int | None  # the cell behind the exit face
    goal_vertex: int | None  # index of the goal within this cell's vertex list (goal mode)
    cost: float  # path length to the goal cells / the cycle (0 on them)


@dataclass(frozen=True, repr=False)
class Plan:
    objective: ObjectiveKind
    cells: tuple[CellPlan, ...]
    cycle: tuple[int, ...] | None = None  # patrol: cells in travel order
    direction: str | None = None  # patrol: "ccw" | "cw" (around a hole), None for waypoints
    around: str | None = None  # patrol: hole name

    def __repr__(self) -> str:  # one line: the cells' plans are in .cells
        goal = sum(c.mode == GOAL for c in self.cells)
        cycle = "" if self.cycle is None else f", a cycle of {len(self.cycle)} cells"
        around = "" if self.around is None else f" around {self.around!r}"
        way = "" if self.direction is None else f" ({self.direction})"
        return (f"Plan({self.objective}: {len(self.cells)} cells, {goal} goal cell(s)"
                f"{cycle}{around}{way})")


def adjacency_graph(dec: Decomposition) -> nx.Graph:
    """The cells' graph; an edge's weight is the length of centroid -> face midpoint ->
    centroid, computed for all shared faces at once (elementwise, the same floats as face
    by face) and added in the order of ``dec.adjacency``, which the shortest paths' ties
    follow."""
    g = nx.Graph()
    g.add_nodes_from(range(len(dec.cells)))
    adj = dec.adjacency
    if not adj:
        return g
    cen = dec.centroids
    i, j, fi, fj = (list(col) for col in zip(*adj, strict=True))
    cells = dec.cells
    a = [cells[c][f] for c, f in zip(i, fi, strict=True)]
    b = [cells[c][(f + 1) % len(cells[c])] for c, f in zip(i, fi, strict=True)]
    m = 0.5 * (dec.vertices[a] + dec.vertices[b])
    di, dj = cen[i] - m, cen[j] - m
    w = (np.hypot(di[:, 0], di[:, 1]) + np.hypot(dj[:, 0], dj[:, 1])).tolist()
    g.add_edges_from((u, v, {"weight": wt, "face": {u: f, v: h}})
                     for u, v, f, h, wt in zip(i, j, fi, fj, w, strict=True))
    return g


def _exits_towards(g: nx.Graph, targets: list[int]) -> tuple[dict[int, int], dict[int, float]]:
    """Successor of every cell on a shortest path to the nearest of ``targets``."""
    dist, paths = nx.multi_source_dijkstra(g, set(targets), weight="weight")
    missing = sorted(set(g.nodes) - set(dist))
    if missing:
        raise PlanError(f"cells {missing[:10]} cannot reach the target cells through shared faces",
                        where="plan")
    # paths[c] runs from a target to c: the successor of c is the element before it.
    succ = {c: p[-2] for c, p in paths.items() if len(p) > 1}
    return succ, dist


def plan_stabilize(dec: Decomposition) -> Plan:
    """The goal cells (those with the goal vertex, or the goal region: FORMULATION 4e) and
    every other cell's exit on a shortest path to one."""
    if dec.goal_vertex is None and dec.goal_cell is None:
        raise PlanError("the decomposition has no goal vertex", where="plan")
    g = adjacency_graph(dec)
    if dec.goal_cell is not None:
        goal_cells = [dec.goal_cell]
    else:
        goal_cells = [c for c, cell in enumerate(dec.cells) if dec.goal_vertex in cell]
    succ, dist = _exits_towards(g, goal_cells)
    if dec.goal_cell is not None:  # a cell that touches the goal region exits into it
        for c in g.neighbors(dec.goal_cell):
            succ[c] = dec.goal_cell
    cells = []
    for c, cell in enumerate(dec.cells):
        if c in goal_cells:
            cells.append(CellPlan(c, "goal", None, None, None if dec.goal_vertex is None
                                  else cell.index(dec.goal_vertex), 0.0))
        else:
            n = succ[c]
            cells.append(CellPlan(c, "exit", g.edges[c, n]["face"][c], n, None, float(dist[c])))
    return Plan("stabilize", tuple(cells))


def _plan_with_cycle(dec: Decomposition, g: nx.Graph, cycle: list[int], **kw) -> Plan:
    succ, dist = _exits_towards(g, cycle)
    on_cycle = {c: cycle[(k + 1) % len(cycle)] for k, c in enumerate(cycle)}
    cells = []
    for c in range(len(dec.cells)):
        n = on_cycle.get(c, succ.get(c))
        cells.append(CellPlan(c, "exit", g.edges[c, n]["face"][c], n, None, float(dist[c])))
    return Plan("patrol", tuple(cells), cycle=tuple(cycle), **kw)


# ------------------------------------------------------------------ patrol: winding


def _crossing(p, q, origin, ang: float) -> int:
    """Signed crossing of segment p->q with the ray from ``origin`` at angle ``ang``
    (+1 when it crosses counter-clockwise about ``origin``); half-open rule, so the
    crossings of a closed polyline add up to its winding number about ``origin``."""
    c, s = cos(ang), sin(ang)

    def rot(z):
        x, y = z[0] - origin[0], z[1] - origin[1]
        return (c * x + s * y, -s * x + c * y)

    (px, py), (qx, qy) = rot(p), rot(q)
    cross = px * qy - py * qx
    if py <= 0.0 < qy and cross > 0:
        return 1
    if qy <= 0.0 < py and cross < 0:
        return -1
    return 0


def winding_number(points: np.ndarray, origin) -> int:
    """Winding number of the closed polyline ``points`` about ``origin``."""
    total = 0.0
    n = len(points)
    for k in range(n):
        a = points[k] - origin
        b = points[(k + 1) % n] - origin
        total += atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])
    return int(round(total / (2 * np.pi)))


def cycle_polyline(dec: Decomposition, g: nx.Graph, cycle: list[int]) -> np.ndarray:
    """The closed path centroid -> shared-face midpoint -> centroid ... through a cycle; it
    stays inside the cycle's cells, so its winding about a hole is the cycle's."""
    pts = []
    cen = dec.centroids
    for k, c in enumerate(cycle):
        n = cycle[(k + 1) % len(cycle)]
        pts.append(cen[c])
        pts.append(dec.face_midpoint(c, g.edges[c, n]["face"][c]))
    return np.array(pts)


def _cycle_around(dec: Decomposition, g: nx.Graph, origin) -> list[int] | None:
    """Shortest simple cycle winding once counter-clockwise about ``origin``.

    Lift the graph: a node is (cell, winding so far), and each edge carries the signed
    number of times its centroid-midpoint-centroid path crosses a fixed ray from
    ``origin``. A closed walk winding once is a path (c, 0) -> (c, 1); only cells next to
    a crossing edge need to be tried as starts.
    """
    ang = 0.6180339887  # an arbitrary angle, so that the ray avoids special points
    cen = dec.centroids
    cross = {}
    for u, v, data in g.edges(data=True):
        m = dec.face_midpoint(u, data["face"][u])
        k = _crossing(cen[u], m, origin, ang) + _crossing(m, cen[v], origin, ang)
        cross[(u, v)], cross[(v, u)] = k, -k
    lifted = nx.DiGraph()
    span = range(-2, 3)
    for (u, v), k in cross.items():
        w = g.edges[u, v]["weight"]
        for level in span:
            if level + k in span:
                lifted.add_edge((u, level), (v, level + k), weight=w)
    starts = sorted({u for (u, v), k in cross.items() if k != 0})
    best, best_len = None, float("inf")
    for s in starts:
        try:
            length, path = nx.single_source_dijkstra(lifted, (s, 0), (s, 1), weight="weight")
        except nx.NetworkXNoPath:
            continue
        cells = [c for c, _ in path[:-1]]
        # (relative: the same cycle from another start has the same length but for its
        # round-off, which grows with the map's units; an absolute 1e-12 made the start
        # cell, and so the laps, depend on them)
        if length < best_len * (1.0 - GEOM_TOL) and len(set(cells)) == len(cells) \
                and len(cells) >= 3:
            best, best_len = cells, length
    return best


def plan_patrol_around(dec: Decomposition, env: Environment, hole: str, direction: str) -> Plan:
    h = env.hole(hole)
    if h is None:
        raise PlanError(f"no hole named '{hole}'", where="objective.around")
    g = adjacency_graph(dec)
    rp = Polygon(h.vertices).representative_point()
    origin = (rp.x, rp.y)
    cycle = _cycle_around(dec, g, origin)
    if cycle is None:
        raise PlanError(
            f"no simple cycle of cells winds around hole '{hole}': the hole touches the "
            "boundary or other holes so that no chain of cells sharing faces goes around it",
            where="objective.around")
    if direction == "cw":
        cycle = cycle[::-1]
        # keep the same starting cell as the ccw cycle, for readability
        cycle = cycle[-1:] + cycle[:-1]
    return _plan_with_cycle(dec, g, cycle, direction=direction, around=hole)


# ------------------------------------------------------------------ patrol: waypoints


def locate_cell(dec: Decomposition, point, tol: float) -> int | None:
    """The lowest-id cell containing ``point`` (within ``tol``), or None."""
    p = np.asarray(point, dtype=float)
    for c in range(len(dec.cells)):
        a, b = dec.halfspaces(c)
        if (b - a @ p).min() >= -tol:
            return c
    return None


def plan_patrol_waypoints(dec: Decomposition, waypoints, tol: float) -> Plan:
    g = adjacency_graph(dec)
    stops = []
    for i, w in enumerate(waypoints):
        c = locate_cell(dec, w, tol)
        if c is None:
            raise PlanError(f"point {fmt_point(w)} lies in no cell", where=f"objective.waypoints[{i}]")
        if stops and stops[-1] == c:
            continue  # consecutive waypoints in one cell add nothing
        stops.append(c)
    if len(stops) > 1 and stops[-1] == stops[0]:
        stops.pop()
    if len(stops) < 2:
        raise PlanError("all waypoints lie in one cell; a patrol cycle needs waypoints in at "
                        "least two different cells", where="objective.waypoints")
    if len(set(stops)) != len(stops):
        raise PlanError("the waypoints visit a cell twice (cells "
                        f"{stops}); a simple cycle cannot do that", where="objective.waypoints")
    # Shortest legs one after the other, each avoiding the cells already used.
    cycle: list[int] = []
    used: set[int] = set(stops)
    for k, s in enumerate(stops):
        t = stops[(k + 1) % len(stops)]
        allowed = (set(g.nodes) - used) | {s, t}
        sub = g.subgraph(allowed)
        try:
            leg = nx.dijkstra_path(sub, s, t, weight="weight")
        except nx.NetworkXNoPath:
            raise PlanError(
                f"no simple cycle visits the waypoints' cells {stops} in order: cell {s} "
                f"(waypoint {k}) cannot reach cell {t} without reusing cells of the cycle",
                where="objective.waypoints") from None
        cycle.extend(leg[:-1])
        used.update(leg)
    if len(cycle) < 3:
        raise PlanError(f"the waypoints give a cycle of only {len(cycle)} cells {cycle}; a "
                        "patrol cycle needs at least 3 (add a waypoint that goes around "
                        "something)", where="objective.waypoints")
    return _plan_with_cycle(dec, g, cycle)


def make_plan(dec: Decomposition, env: Environment, objective) -> Plan:
    """The plan stage (pure): decomposition + objective -> one exit per cell."""
    if objective.kind == STABILIZE:
        return plan_stabilize(dec)
    if objective.around is not None:
        return plan_patrol_around(dec, env, objective.around, objective.patrol_direction)
    return plan_patrol_waypoints(dec, objective.waypoints, env.tol)


def follow(plan: Plan, start: int, steps: int | None = None) -> list[int]:
    """The cells visited from ``start`` by following exits, ``steps`` moves (default: one
    more than the number of cells, enough to reach a goal or go round the cycle)."""
    steps = len(plan.cells) + 1 if steps is None else steps
    out = [start]
    for _ in range(steps):
        n = plan.cells[out[-1]].next_cell
        if n is None:
            break
        out.append(n)
    return out


def describe_objective(obj) -> str:
    """The map's objective in words (``stabilize at (x, y)``, ``patrol ccw around 'h'``)."""
    if obj.kind == STABILIZE:
        return f"stabilize at {fmt_point(obj.goal)}"
    if obj.around is not None:
        return f"patrol {obj.patrol_direction} around '{obj.around}'"
    return f"patrol through {len(obj.waypoints)} waypoints"
