"""The synthesize stage (pure): decomposition + plan + map options -> :class:`Controllers`.

Gains are checked for stable transversal dynamics before any LP is built (FORMULATION
6). The first-order default is the margin design of FORMULATION 4d: every exit cell is
solved robustly to the landmark and velocity errors at its design radii (a fraction of the
largest radii ``rho*``/``delta*`` the cell admits, or absolute radii from the map); goal
cells keep the nominal design and report how far their equilibrium moves per unit error.
Each cell is solved in coordinates centred on its centroid (the controllers depend
only on relative displacements, so the gains are the same and the LP is better
conditioned); everything stored is in map coordinates.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from ..cellspec import CellSpec, cell_specs
from ..entry_set import EntrySet
from ..errors import DesignError
from ..geometry.decompose import Decomposition
from ..models import Model, model_for
from ..planning import Plan
from ..poles import check_gains
from ..tolerances import RADIUS_TOL
from ..vocab import GOAL, HANDOFF, INFEASIBLE, OPTIMAL, PAPER, DesignKind, Status
from .entry import Wall, carry_walls, entry_sets, propagation_order, vertices
from .margins import delta_max, rho_max
from .problem import BoxSet
from .robust import Polytope
from .solve import CellResult, ConicCache, solve_cell

#: Every this many cells (by index) the hot-starting solvers start cold, so that the gains
#: of a cell depend only on its block, not on the cells before: a parallel run that gives
#: each worker whole blocks is bit-identical to the serial run (synthesis/parallel.py).
BLOCK = 64


@dataclass
class ControllerCell:
    spec: CellSpec  # map coordinates
    status: Status
    gains: dict[str, np.ndarray]  # keyed by the model's gain_keys: {"k"} or {"K1", "K2"}
    slacks: dict  # {"beta", "S_l", "S_b", "S_w"} (+ "S_h", handoff design; tight values)
    objective: float
    lp_objective: float | None = None
    solve_time: float = 0.0
    solver_time: float = 0.0  # inside the LP solver
    tiebreak_time: float = 0.0  # inside the tie-break QP solver
    violations: list[dict] = field(default_factory=list)
    design: DesignKind = "paper"  # FORMULATION 4d
    rho_max: float | None = None  # largest landmark-error radius of the cell (order 1)
    rho_design: float = 0.0  # the radius the rows are robust to
    delta_max: float | None = None  # largest velocity-error radius at rho_design (order 1)
    delta_design: float = 0.0
    goal_offset_per_error: float | None = None  # goal cells: equilibrium shift per unit error
    goal_offset_per_velocity_error: float | None = None  # ... per unit velocity error
    entry_set: EntrySet | None = None  # order 2, handoff design: the certified set (5b)

    @property
    def key(self) -> tuple:
        """What the cell's LP depends on besides the map's options (ids excluded)."""
        return cell_key(self.spec, self.entry_set)


def cell_key(spec: CellSpec, entry: EntrySet | None = None) -> tuple:
    key = (spec.vertices.tobytes(), spec.landmarks.tobytes(), spec.mode, spec.exit_face,
           spec.goal_vertex)
    if entry is not None:  # the handoff design: the set depends on the cells after this one
        key += (entry.G.tobytes(), entry.h.tobytes())
    return key


@dataclass
class Margins:
    """The radii of one cell (FORMULATION 4d)."""

    rho_max: float | None = None
    rho_design: float = 0.0
    delta_max: float | None = None
    delta_design: float = 0.0
    goal_offset_per_error: float | None = None
    violations: list[dict] = field(default_factory=list)
    goal_offset_per_velocity_error: float | None = None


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
    design: str = "paper"

    @property
    def model(self) -> Model:
        """The robot model of ``order`` (:mod:`polyplan.models`)."""
        return model_for(self.order)

    @property
    def infeasible(self) -> list[ControllerCell]:
        return [c for c in self.cells if c.status != OPTIMAL]


def _identity(it: Iterable, length: int, label: str) -> Iterable:
    return it


def _radius_violation(cell_id: int, key: str, asked: float, best: float, at: str) -> dict:
    what = "landmark-error" if key == "landmark_error" else "velocity-error"
    msg = (f"cell {cell_id}: synthesis.{key} {asked:.4g} exceeds the largest {what} radius this "
           f"cell admits ({best:.4g} {at}): lower synthesis.{key}, use 'auto', or split the cell")
    return {"family": key, "index": None, "amount": asked - best, "vertex": None,
            "hint": f"lower synthesis.{key} or use 'auto'", "message": msg}


def _radii_cell(model: Model, local, offset, gains, input_set, velocity_set, weights, syn,
                design: str, cache: ConicCache) -> tuple[CellResult, Margins]:
    """FORMULATION 4a (``paper``) or 4d (``margin``) for one cell of a model with
    :attr:`~polyplan.models.base.Model.radii` (the single integrator: the radii of
    ``margins.py`` and the goal offsets below are written for its rows, ``u = Y k -
    (1^T k) x``), in local coordinates."""

    def solve(prob):
        return solve_cell(prob, cache, syn.solver, syn.tiebreak_solver, syn.formulation)

    nominal = model.problem(local, offset, gains, input_set, velocity_set, weights)
    if local.mode == GOAL:
        # rho* = 0 exactly: at g the two barriers through g and the CLF force u(g) = 0
        res = solve(nominal)
        k = res.block("k")
        off = float(np.abs(k).sum() / k.sum()) if k.sum() > 0 else None
        voff = float(1.0 / k.sum()) if k.sum() > 0 else None
        return res, Margins(0.0, 0.0, 0.0, 0.0, off, goal_offset_per_velocity_error=voff)
    if design == PAPER:
        return solve(nominal), Margins(rho_max(nominal, 0.0, cache, syn.solver), 0.0,
                                       delta_max(nominal, 0.0, cache, syn.solver), 0.0)
    f, le, ve = syn.margin_fraction, syn.landmark_error, syn.velocity_error
    if ve == "auto":
        rho_d = f * rho_max(nominal, 0.0, cache, syn.solver) if le == "auto" else float(le)
        d_star = delta_max(nominal, rho_d, cache, syn.solver)
        delta_d = f * d_star
        r_star = rho_max(nominal, delta_d, cache, syn.solver)
    else:
        delta_d = float(ve)
        r_star = rho_max(nominal, delta_d, cache, syn.solver)
        rho_d = f * r_star if le == "auto" else float(le)
        d_star = delta_max(nominal, rho_d, cache, syn.solver)
    bad = []
    if le != "auto" and rho_d > r_star * (1 + RADIUS_TOL):
        bad.append(_radius_violation(local.id, "landmark_error", rho_d, r_star,
                                     f"at velocity_error {delta_d:.4g}"))
    elif ve != "auto" and delta_d > d_star * (1 + RADIUS_TOL):
        bad.append(_radius_violation(local.id, "velocity_error", delta_d, d_star,
                                     f"at landmark_error {rho_d:.4g}"))
    # progress gets room beyond the design radius (half-way to rho*), so that it stays
    # strictly positive under every error of the design radii, the worst one included
    res = solve(model.with_errors(nominal, rho_d, delta_d, max(rho_d, 0.5 * (rho_d + r_star))))
    if bad:
        res.status = "infeasible"
    return res, Margins(r_star, rho_d, d_star, delta_d, None, bad)


def _handoff_cell(model: Model, local: CellSpec, offset, entry: EntrySet, walls: list[Wall],
                  gains, input_set, velocity_set, weights, syn, cache: ConicCache) -> CellResult:
    """The handoff design of one cell (FORMULATION 5b), in local coordinates: the rows of
    4b over the cell's certified set, with an ECBF row per carried wall. Progress first:
    an exit cell's best ECLF slack ``S_l*`` is found alone, and the design keeps
    ``S_l <= margin_fraction * S_l*`` (strictly negative, so the exit is reached in finite
    time) while it minimizes the usual objective."""
    o4 = np.concatenate([offset, np.zeros(2)])
    G, h = entry.G, entry.h - entry.G @ o4
    Q = Polytope(G, h, vertices(G, h, float(np.max(np.abs(h)))))
    carried = tuple((w.a, w.b - float(w.a @ offset)) for w in walls if w.carried)

    def build(w):
        return model.problem(local, offset, gains, input_set, velocity_set, w, Q=Q,
                             walls=carried)

    def solve(prob, tiebreak=True):
        return solve_cell(prob, cache, syn.solver, syn.tiebreak_solver, syn.formulation,
                          tiebreak)

    if local.mode == GOAL:
        return solve(build(weights))
    best = solve(build({"S_l": 1.0}), tiebreak=False)  # its optimum is wanted, not its gains
    s_star = float(best.block("S_l")[0])
    if best.status != OPTIMAL or not s_star < 0:
        return best
    prob = build(weights)
    prob.ub[prob.layout.blocks["S_l"]] = syn.margin_fraction * s_star
    return solve(prob)


def _slacks(res: CellResult, handoff: bool) -> dict:
    """The tight slacks as ``controllers.json`` stores them: ``beta`` (None without a
    progress row), ``S_l``, ``S_b`` and ``S_w`` (empty without velocity rows); the handoff
    design adds ``S_h``."""
    blocks = res.problem.layout.blocks
    out = {"beta": float(res.block("beta")[0]) if "beta" in blocks else None,
           "S_l": float(res.block("S_l")[0]), "S_b": res.block("S_b").tolist(),
           "S_w": res.block("S_w").tolist() if "S_w" in blocks else []}
    if handoff:
        out["S_h"] = res.block("S_h").tolist()
    return out


def design_walls(dec: Decomposition, plan: Plan, spec) -> dict[int, list[Wall]] | None:
    """The walls of every cell for the handoff design (None for the other designs; the
    handoff design is for models that hand off, ``config.py`` checks)."""
    if spec.synthesis.design_for(spec.dynamics.order) != HANDOFF:
        return None
    vel = model_for(spec.dynamics.order).velocity_set(spec.dynamics)
    walls, done = carry_walls(cell_specs(dec, plan), propagation_order(plan), vel.A, vel.b,
                              spec.gains.K_h)
    if not done:
        raise DesignError("the handoff design's walls did not settle around the patrol cycle: "
                          "the cycle's corners need more room; add cells to it or lower "
                          "dynamics.velocity_bound", where="synthesis")
    return walls


def design(name: str, dec: Decomposition, plan: Plan, spec,
           progress: Callable[[Iterable, int, str], Iterable] = _identity,
           cache: ConicCache | None = None, cells: range | None = None,
           reuse: Mapping[tuple, ControllerCell] | None = None,
           walls: dict[int, list[Wall]] | None = None) -> Controllers:
    """Synthesize every cell's controller (FORMULATION 4, 4d) with the map's options
    (``cells``: only those indices, a range starting at a multiple of :data:`BLOCK`).

    ``reuse`` maps :func:`cell_key` to controllers solved before with the same options
    (refinement): a cell found there is copied, not solved (the same LP; its gains can
    differ from a fresh solve's by round-off, since the solvers warm-start)."""
    dyn, syn = spec.dynamics, spec.synthesis
    model = model_for(dyn.order)
    gains = model.design_gains(spec.gains)
    check_gains(gains)
    kind = syn.design_for(dyn.order)
    input_set = None if dyn.input_bound is None else BoxSet.box(dyn.input_bound)
    velocity_set = model.velocity_set(dyn)
    weights = syn.weights.model_dump()
    cache = cache or ConicCache()
    t0, inside0 = time.perf_counter(), cache.inside_seconds()
    specs = cell_specs(dec, plan)
    entries: dict[int, EntrySet] = {}
    if kind == HANDOFF:
        walls = walls if walls is not None else design_walls(dec, plan, spec)
        entries = entry_sets(specs, walls, velocity_set.A, velocity_set.b, gains["K_h"],
                             gains["K_vel"])
    index = range(len(specs)) if cells is None else cells
    cells = []
    reused = 0
    with cache.quiet():  # the chatty solvers, silenced once for the loop
        for i in progress(index, len(index), "synthesize"):
            if i % BLOCK == 0:
                cache.cold_start()
            cell = specs[i]
            entry = entries.get(cell.id)
            old = None if reuse is None else reuse.get(cell_key(cell, entry))
            if old is not None:
                cells.append(replace(old, spec=cell))
                reused += 1
                continue
            offset = dec.centroids[cell.id]
            local = cell.translated(offset)
            t_cell, s_cell = time.perf_counter(), cache.seconds
            if model.radii:  # the paper and margin designs, with the radii (4d)
                res, mg = _radii_cell(model, local, offset, gains, input_set, velocity_set, weights,
                                      syn, kind, cache)
            elif entry is not None:  # the handoff design (5b)
                res, mg = _handoff_cell(model, local, offset, entry, walls[cell.id], gains,
                                        input_set, velocity_set, weights, syn, cache), Margins()
                if len(res.problem.sets[0].Q.vertices) <= 4:  # no interior in (x, v)
                    res.status = INFEASIBLE
                    mg.violations.append({
                        "family": "handoff", "index": None, "amount": 0.0, "vertex": None,
                        "hint": "lower dynamics.velocity_bound or split the cell",
                        "message": f"cell {cell.id}: its certified set is empty or flat (the "
                                   "walls carried from the cells after it leave it no states): "
                                   "lower dynamics.velocity_bound or split the cell"})
            else:  # the paper design
                prob = model.problem(local, offset, gains, input_set, velocity_set, weights)
                res = solve_cell(prob, cache, syn.solver, syn.tiebreak_solver, syn.formulation)
                mg = Margins()
            cg = model.stored_gains(res.block)
            slacks = _slacks(res, entry is not None)
            violations = mg.violations + [
                {"family": v.family, "index": v.index, "amount": v.amount, "vertex": v.vertex,
                 "hint": v.hint, "message": v.line(cell.id)} for v in res.violations]
            # every LP of the cell (radii, design, elastic) counts as solver time
            solver_time = cache.seconds - s_cell - res.tiebreak_time
            cells.append(ControllerCell(
                cell, res.status, cg, slacks, res.objective, res.lp_objective,
                time.perf_counter() - t_cell, solver_time, res.tiebreak_time, violations, kind,
                mg.rho_max, mg.rho_design, mg.delta_max, mg.delta_design, mg.goal_offset_per_error,
                mg.goal_offset_per_velocity_error, entry))
    wall = time.perf_counter() - t0
    stats = {"wall_time_s": wall, "solver_time_s": sum(c.solver_time for c in cells),
             "tiebreak_time_s": sum(c.tiebreak_time for c in cells),
             "in_solver_s": cache.inside_seconds() - inside0,
             "solver_builds": cache.builds, "solver_calls": cache.calls,
             "solved_cells": len(cells) - reused, "reused_cells": reused}
    return Controllers(name, dyn.order, gains, input_set, velocity_set, cells, syn.solver,
                       syn.tiebreak_solver, syn.formulation, stats, kind)
