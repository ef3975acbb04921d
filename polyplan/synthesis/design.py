"""The synthesize stage (pure): decomposition + plan + map options -> :class:`Controllers`.

Gains are checked for stable transversal dynamics before any LP is built (FORMULATION
6). The map's design (``synthesis.design``, or its model's default) solves each cell: one
file each in ``synthesis/designs/`` (the paper design, the margin design of 4d, the first-
order default, and the handoff design of 5b, the second-order default); this module loops
over the cells, starts the hot-starting solvers cold every :data:`BLOCK` cells, reuses
refinement's unchanged cells and stores the results. Each cell is solved in its
nondimensional frame (:mod:`polyplan.frame`: centred on its centroid, lengths in units of
its diameter; the controllers depend only on relative displacements, so the gains are the
same in every frame, and the solvers and their tolerances see numbers of order one whatever
the map's units and position); everything stored is in map units.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from ..cellspec import CellSpec, cell_specs
from ..entry_set import EntrySet
from ..frame import Frame
from ..geometry.decompose import Decomposition
from ..models import Model, model_for
from ..planning import Plan
from ..poles import check_gains
from ..vocab import OPTIMAL, DesignKind, Status
from .designs import Setup, design_named
from .designs.base import Solved
from .entry import Wall
from .problem import BoxSet
from .solve import CellResult, ConicCache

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
    def goal_ball_radius(self) -> float | None:
        """A goal region's certified arrival radius (FORMULATION 4e; the inf-norm ball about
        the goal): under errors of the design radii the state settles within
        ``goal_offset_per_error * rho_design + goal_offset_per_velocity_error *
        delta_design`` of the law's equilibrium ``Y k / (1^T k)``, which is the goal up to
        round-off: that offset is added. None for other cells."""
        if self.spec.goal_point is None or self.goal_offset_per_error is None:
            return None
        k = np.asarray(self.gains.get("k", ()), dtype=float)
        off = 0.0  # the equilibrium's own offset from the goal (round-off of Y k = (1^T k) g)
        if k.shape == (len(self.spec.landmarks),) and k.sum() > 0:
            off = float(np.max(np.abs(self.spec.landmarks.T @ k / k.sum() - self.spec.goal_point)))
        return (self.goal_offset_per_error * self.rho_design
                + (self.goal_offset_per_velocity_error or 0.0) * self.delta_design + off)

    @property
    def key(self) -> tuple:
        """What the cell's LP depends on besides the map's options (ids excluded)."""
        return cell_key(self.spec, self.entry_set)


def cell_key(spec: CellSpec, entry: EntrySet | None = None) -> tuple:
    key = (spec.vertices.tobytes(), spec.landmarks.tobytes(), spec.mode, spec.exit_face,
           spec.goal_vertex)
    if spec.goal_point is not None:  # a goal region (FORMULATION 4e)
        key += (spec.goal_point.tobytes(),)
    if entry is not None:  # the handoff design: the set depends on the cells after this one
        key += (entry.G.tobytes(), entry.h.tobytes())
    return key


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
    #: the robot model's ``dynamics`` beyond ``order`` and the boxes (``Model.stored_dynamics``:
    #: the unicycle's model name, look-ahead and limits); None for the integrator chains
    dynamics: dict | None = None

    def __repr__(self) -> str:
        ok = sum(c.status == OPTIMAL for c in self.cells)
        return (f"Controllers({self.map!r}: order {self.order}, {self.design} design, "
                f"{len(self.cells)} cells, {ok} optimal)")

    @property
    def model(self) -> Model:
        """The robot model (:mod:`polyplan.models`): the named one, or the chain of ``order``."""
        return model_for(self.dynamics["model"] if self.dynamics else self.order)

    @property
    def infeasible(self) -> list[ControllerCell]:
        return [c for c in self.cells if c.status != OPTIMAL]


def _identity(it: Iterable, length: int, label: str) -> Iterable:
    return it


def _slacks(res: CellResult, handoff: bool, unit: float = 1.0) -> dict:
    """The tight slacks as ``controllers.json`` stores them, in map units (``unit``: the
    cell frame's): ``beta`` (None without a progress row), ``S_l``, ``S_b`` and ``S_w``
    (empty without velocity rows); the handoff design adds ``S_h``."""
    blocks = res.problem.layout.blocks

    def block(name: str) -> np.ndarray:
        return res.block(name) * unit

    out = {"beta": float(block("beta")[0]) if "beta" in blocks else None,
           "S_l": float(block("S_l")[0]), "S_b": block("S_b").tolist(),
           "S_w": block("S_w").tolist() if "S_w" in blocks else []}
    if handoff:
        out["S_h"] = block("S_h").tolist()
    return out


def _to_map(q: float | None, frame: Frame, power: int) -> float | None:
    return None if q is None else frame.size_to_map(q, power)


def design_walls(dec: Decomposition, plan: Plan, spec):
    """What the map's design computes once for the whole map before any cell (the handoff
    design's walls), or None; a parallel run computes it once for all its workers."""
    robot = spec.dynamics.robot
    return design_named(spec.synthesis.design_for(robot.key), robot).shared(dec, plan, spec)


def _solve_block(how, setup: Setup, prepared, dec: Decomposition, specs: list[CellSpec],
                 start: int, reuse: Mapping[tuple, ControllerCell] | None) -> dict[int, Solved]:
    """The design's cells of the block that starts at position ``start`` of ``specs`` that it
    solves together (:meth:`Design.solve_block`), by position in ``specs``; refinement's
    reused cells are not among them."""
    block = range(start, min(start + BLOCK, len(specs)))
    items, where = [], []
    for pos in block:
        cell = specs[pos]
        if reuse is not None and cell_key(cell, how.entry(prepared, cell.id)) in reuse:
            continue
        frame = setup.frame(dec, cell)
        items.append((cell, cell.in_frame(frame, rounded=True), frame))
        where.append(pos)
    return {where[k]: v for k, v in how.solve_block(setup, items, prepared).items()}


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
    model = dyn.robot
    gains = model.design_gains(spec.gains)
    check_gains(gains)
    kind = syn.design_for(model.key)
    input_set = None if dyn.input_bound is None else BoxSet.box(dyn.input_bound)
    velocity_set = model.velocity_set(dyn)
    weights = syn.weights.model_dump()
    cache = cache or ConicCache()
    t0, inside0 = time.perf_counter(), cache.inside_seconds()
    index = range(len(plan.cells)) if cells is None else cells
    specs = cell_specs(dec, plan, index)  # of the cells solved here only (a worker's block)
    how = design_named(kind, model)
    setup = Setup(model, gains, input_set, velocity_set, weights, syn, cache,
                  model.characteristic_speed(dyn.input_bound,
                                             getattr(dyn, "velocity_bound", None)))
    shared = walls if walls is not None else how.shared(dec, plan, spec)
    prepared = how.prepare(setup, specs, shared)
    cells = []
    reused = 0
    batched: dict[int, Solved] = {}  # by position in specs: the block's cells solved together
    with cache.quiet():  # the chatty solvers, silenced once for the loop
        for pos, (i, cell) in enumerate(progress(zip(index, specs, strict=True), len(index),
                                                 "synthesize")):
            if i % BLOCK == 0:
                cache.cold_start()
                batched = _solve_block(how, setup, prepared, dec, specs, pos, reuse)
            entry = how.entry(prepared, cell.id)
            old = None if reuse is None else reuse.get(cell_key(cell, entry))
            if old is not None:
                cells.append(replace(old, spec=cell))
                reused += 1
                continue
            done = batched.pop(pos, None)
            if done is not None and done.error is not None:
                raise done.error
            if done is not None:
                res, mg, solve_time, solver_time = (done.result, done.margins, done.solve_time,
                                                    done.solver_time)
            else:
                frame = setup.frame(dec, cell)
                local = cell.in_frame(frame, rounded=True)
                t_cell, s_cell = time.perf_counter(), cache.seconds
                res, mg = how.solve(setup, cell, local, frame, prepared)
                solve_time = time.perf_counter() - t_cell
                # every LP of the cell (radii, design, elastic) counts as solver time
                solver_time = cache.seconds - s_cell - res.tiebreak_time
            # the cell was solved in its frame: gains, slacks (a row's unit: a length per
            # time^order), objectives and radii back to map units
            fr = res.problem.frame
            u = 1.0 / fr.factor(model.order)
            cg = model.gains_to_map(model.stored_gains(res.block), fr)
            slacks = _slacks(res, entry is not None, u)
            violations = mg.violations + [
                {"family": v.family, "index": v.index, "amount": v.amount, "vertex": v.vertex,
                 "hint": v.hint, "message": v.line(cell.id)} for v in res.violations]
            cells.append(ControllerCell(
                cell, res.status, cg, slacks, res.objective * u,
                None if res.lp_objective is None else res.lp_objective * u,
                solve_time, solver_time, res.tiebreak_time, violations, kind,
                _to_map(mg.rho_max, fr, 0), fr.size_to_map(mg.rho_design),
                _to_map(mg.delta_max, fr, model.order), fr.size_to_map(mg.delta_design, model.order),
                mg.goal_offset_per_error,  # a ratio; per velocity error: a time
                None if mg.goal_offset_per_velocity_error is None
                else mg.goal_offset_per_velocity_error * fr.time, entry))
    wall = time.perf_counter() - t0
    stats = {"wall_time_s": wall, "solver_time_s": sum(c.solver_time for c in cells),
             "tiebreak_time_s": sum(c.tiebreak_time for c in cells),
             "in_solver_s": cache.inside_seconds() - inside0,
             "solver_builds": cache.builds, "solver_calls": cache.calls,
             "solved_cells": len(cells) - reused, "reused_cells": reused}
    return Controllers(name, dyn.order, gains, input_set, velocity_set, cells, syn.solver,
                       syn.tiebreak_solver, syn.formulation, stats, kind,
                       model.stored_dynamics(dyn))
