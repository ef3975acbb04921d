"""The synthesize stage (pure): decomposition + plan + map options -> :class:`Controllers`.

Gains are checked for stable transversal dynamics before any LP is built (FORMULATION
6). Each cell is solved in coordinates centred on its centroid (the controllers depend
only on relative displacements, so the gains are the same and the LP is better
conditioned); everything stored is in map coordinates.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from ..cellspec import CellSpec, cell_specs
from ..certify import check_gains
from ..geometry.decompose import Decomposition
from ..planning import Plan
from .models import BoxSet, first_order, second_order
from .solve import ConicCache, solve_cell


@dataclass
class ControllerCell:
    spec: CellSpec  # map coordinates
    status: str  # "optimal" | "infeasible"
    gains: dict[str, np.ndarray]  # order 1: {"k"}; order 2: {"K1", "K2"}
    slacks: dict  # {"beta", "S_l", "S_b", "S_w"} (tight values)
    objective: float
    lp_objective: float | None = None
    solve_time: float = 0.0
    solver_time: float = 0.0  # inside the LP solver
    tiebreak_time: float = 0.0  # inside the tie-break QP solver
    violations: list[dict] = field(default_factory=list)


@dataclass
class Controllers:
    map: str
    order: int
    gains: dict[str, list[float]]  # K_h, K_V (, K_vel)
    input_set: BoxSet | None
    velocity_set: BoxSet | None
    cells: list[ControllerCell]
    solver: str = "highs"
    tiebreak_solver: str = "qpoases"
    formulation: str = "dual"
    stats: dict = field(default_factory=dict)

    @property
    def infeasible(self) -> list[ControllerCell]:
        return [c for c in self.cells if c.status != "optimal"]


def _identity(it: Iterable, length: int, label: str) -> Iterable:
    return it


def design(name: str, dec: Decomposition, plan: Plan, spec,
           progress: Callable[[Iterable, int, str], Iterable] = _identity,
           cache: ConicCache | None = None) -> Controllers:
    """Synthesize every cell's controller (FORMULATION 4) with the map's options."""
    dyn, g, syn = spec.dynamics, spec.gains, spec.synthesis
    gains = {"K_h": list(g.K_h), "K_V": list(g.K_V)}
    if dyn.order == 2:
        gains["K_vel"] = list(g.K_vel)
    check_gains(gains)
    input_set = None if dyn.input_bound is None else BoxSet.box(dyn.input_bound)
    velocity_set = BoxSet.box(dyn.velocity_bound) if dyn.order == 2 else None
    weights = syn.weights.model_dump()
    cache = cache or ConicCache()
    t0 = time.perf_counter()
    cells = []
    specs = cell_specs(dec, plan)
    for cell in progress(specs, len(specs), "synthesize"):
        offset = dec.centroids[cell.id]
        local = cell.translated(offset)
        if dyn.order == 1:
            prob = first_order(local, offset, gains["K_h"], gains["K_V"], input_set, weights)
        else:
            prob = second_order(local, offset, gains["K_h"], gains["K_V"], gains["K_vel"],
                                input_set, velocity_set, weights)
        res = solve_cell(prob, cache, syn.solver, syn.tiebreak_solver, syn.formulation)
        if dyn.order == 1:
            cg = {"k": res.block("k")}
            slacks = {"beta": float(res.block("beta")[0]), "S_l": float(res.block("S_l")[0]),
                      "S_b": res.block("S_b").tolist(), "S_w": []}
        else:
            cg = {"K1": res.block("K1").reshape(2, -1), "K2": res.block("K2").reshape(2, 2)}
            slacks = {"beta": None, "S_l": float(res.block("S_l")[0]),
                      "S_b": res.block("S_b").tolist(), "S_w": res.block("S_w").tolist()}
        cells.append(ControllerCell(
            cell, res.status, cg, slacks, res.objective, res.lp_objective, res.solve_time,
            res.solver_time, res.tiebreak_time,
            [{"family": v.family, "index": v.index, "amount": v.amount, "vertex": v.vertex,
              "hint": v.hint, "message": v.line(cell.id)} for v in res.violations]))
    wall = time.perf_counter() - t0
    stats = {"wall_time_s": wall, "solver_time_s": sum(c.solver_time for c in cells),
             "tiebreak_time_s": sum(c.tiebreak_time for c in cells),
             "solver_builds": cache.builds, "solver_calls": cache.calls}
    return Controllers(name, dyn.order, gains, input_set, velocity_set, cells, syn.solver,
                       syn.tiebreak_solver, syn.formulation, stats)
