"""The refine stage (pure): split the cells that are infeasible or not certified, redo the
plan, synthesis and check of the cells that changed, and repeat.

Which cut (``cuts_for``):

* **First order** (exit or goal cell): slabs parallel to the level lines of ``V`` (the
  exit face; for a goal cell, perpendicular to the bisector ``n``), at least two, and
  enough that each slab's depth needs at most ``DEPTH_FRACTION`` of the speed the input box
  gives towards the exit: the CLF asks for speed ``c_V V`` (FORMULATION 4a), at most
  ``u_max (|n_x| + |n_y|)``, so a cell deeper than ``u_max / c_V`` cannot be certified
  whatever its gains. Every slab but the first then exits through a face as wide as the
  cell. (Halving across the longest diagonal instead was tried and certified 10 of 30
  random maps after 4 rounds, against 25 for slabs; ``benchmarks/refine.py``.)
* **Second order**: the cell is halved across its longest diagonal (the cut is
  perpendicular to it, through its middle).

The cells next to a cut that gain a vertex on a face are fanned from it so that the
partition stays strictly convex and conforming (``geometry/split.py``). The new plan is
computed on the whole graph (it is cheap); a cell whose problem (vertices, mode, exit face,
goal) did not change keeps its synthesized controller, so only the touched cells are
solved again. Stops when every cell is certified, after ``max_rounds`` rounds, when the
failing cells are all smaller than ``min_cell_size``, at ``max_cells`` cells, or when the
only failures left are ones no cut can fix: second-order handoffs (FORMULATION 5b: the rows
of the cell hold, the design does not hand over safely) and the margin design's "no room"
when the map itself sets both error radii to 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import ceil

import numpy as np

from .certify import CheckReport, check_controllers
from .geometry.decompose import Decomposition
from .geometry.polygon import diameter
from .geometry.split import Cut, halving_cut, split
from .planning import Plan, make_plan
from .synthesis.design import Controllers, design
from .vocab import OPTIMAL

#: A cell is cut into slabs when its depth needs more than this fraction of the input
#: bound's speed towards the exit (the barriers and the error margins need the rest).
DEPTH_FRACTION = 0.5

#: At most this many slabs per cell and round (a far too fast K_V must not make millions).
MAX_SLABS = 8


@dataclass(frozen=True)
class SplitRecord:
    """One cell of round ``round``'s input split into ``children`` of its output."""

    round: int
    cell: int
    children: tuple[int, ...]
    kind: str  # "cut" (the cell failed) | "conforming" (a neighbour gained a vertex)
    reason: str


@dataclass
class Refinement:
    """The final design after refinement, and how it was reached."""

    decomposition: Decomposition
    plan: Plan
    controllers: Controllers
    check: CheckReport
    enabled: bool
    rounds: int
    cells_before: int
    splits: list[SplitRecord] = field(default_factory=list)
    origin: tuple[int, ...] = ()  # final cell -> the cell of the input decomposition
    how: tuple[str, ...] = ()  # final cell: "kept" | "cut" (it failed) | "conforming"
    unresolved: list[tuple[int, str]] = field(default_factory=list)  # final cell, why
    #: "certified" | "max_rounds" | "min_cell_size" | "no_cut" | "max_cells" | "disabled" |
    #: "not_geometric" (only failures no cut can fix are left: second-order handoffs, zero
    #: radii asked for by the map)
    stopped: str = "certified"
    resolved_cells: int = 0  # cells solved again, over all rounds
    reused_cells: int = 0  # cells whose controller was kept

    @property
    def certified(self) -> bool:
        return not self.check.failed


def _depth_cuts(spec, c_V: float, u_max: float, least: int = 0) -> list[Cut]:
    """Slabs parallel to the level lines of ``V`` (exit face / goal bisector), at least
    ``least`` of them."""
    V = spec.vertices @ spec.n + spec.v0
    depth = float(V.max())
    speed = u_max * float(np.abs(spec.n).sum())
    need = c_V * depth / (DEPTH_FRACTION * speed)
    if need <= 1.0 and least < 2:
        return []
    k = min(max(int(ceil(need)), least), MAX_SLABS)
    n = tuple(float(x) for x in spec.n)
    return [Cut(spec.id, n, float(j * depth / k - spec.v0)) for j in range(1, k)]


def cuts_for(cell, ctrl: Controllers) -> tuple[list[Cut], str]:
    """The cuts for a failing cell and what they address."""
    spec = cell.spec
    if ctrl.model.input_is_velocity and ctrl.input_set is not None:
        u_max = float(np.min(ctrl.input_set.b / np.abs(ctrl.input_set.A).sum(axis=1)))
        cuts = _depth_cuts(spec, float(ctrl.gains["K_V"][0]), u_max, least=2)
        if cuts:
            return cuts, f"{len(cuts) + 1} slabs parallel to the level lines of V"
    return [halving_cut(spec.id, spec.vertices)], "halved across its longest diagonal"


def _first_failure(rep: CheckReport, ctrl: Controllers, c: int) -> str:
    cell = ctrl.cells[c]
    if cell.status != OPTIMAL:
        return (cell.violations[0]["message"] if cell.violations
                else f"cell {c}: the LP is infeasible")
    cert = rep.certificates[c]
    return f"cell {c}: {cert.failures[0]}" if cert.failures else f"cell {c}: not certified"


def refine(name: str, env, objective, spec, dec: Decomposition, plan: Plan,
           ctrl: Controllers, rep: CheckReport, *, enabled: bool = True, max_rounds: int = 8,
           min_cell_size: float = 0.0, max_cells: int = 100_000,
           progress=None) -> Refinement:
    """Refine until every cell is certified or a limit is reached (see the module doc)."""
    before = len(dec.cells)
    origin = tuple(range(before))
    how = ("kept",) * before
    out = Refinement(dec, plan, ctrl, rep, enabled, 0, before, origin=origin, how=how,
                     stopped="disabled" if not enabled else "certified")
    if not enabled:
        out.unresolved = [(c.cell, _first_failure(rep, ctrl, c.cell)) for c in rep.failed]
        return out
    kwargs = {} if progress is None else {"progress": progress}
    syn = spec.synthesis
    no_room_by_choice = syn.landmark_error == 0 and syn.velocity_error == 0
    for rnd in range(1, max_rounds + 1):
        # failures no cut can fix are left alone: a cell whose rows hold and only its
        # handoff fails (second order, FORMULATION 5b: the design, not the geometry), and
        # the margin design's "no room" when the map asks for zero radii itself
        failing = [c.cell for c in rep.failed
                   if (ctrl.cells[c.cell].status != OPTIMAL or not c.rows_certified
                       or c.handoff_failure is None)
                   and not (no_room_by_choice and c.failures
                            and all("no room for errors" in f for f in c.failures))]
        if not rep.failed:
            break
        if not failing:
            out.stopped = "not_geometric"
            break
        if len(dec.cells) >= max_cells:
            out.stopped = "max_cells"
            break
        cuts, why = [], {}
        for c in failing:
            size = diameter(ctrl.cells[c].spec.vertices)[0]
            if size < min_cell_size:
                continue
            cs, what = cuts_for(ctrl.cells[c], ctrl)
            cuts.extend(cs)
            why[c] = f"{_first_failure(rep, ctrl, c)}; {what}"
        if not cuts:
            out.stopped = "min_cell_size"
            break
        res = split(dec, cuts, env.tol)
        if not res.cut_cells:
            out.stopped = "no_cut"  # every cut would have made a degenerate piece
            break
        children: dict[int, list[int]] = {}
        for new, parent in enumerate(res.parents):
            children.setdefault(parent, []).append(new)
        for parent in sorted(res.cut_cells | res.repaired_cells):
            kind = "cut" if parent in res.cut_cells else "conforming"
            reason = why.get(parent, "a neighbour's cut put a vertex on its face")
            out.splits.append(SplitRecord(rnd, parent, tuple(children[parent]), kind, reason))
        origin = tuple(origin[p] for p in res.parents)
        how = tuple("cut" if p in res.cut_cells else
                    "conforming" if p in res.repaired_cells and how[p] == "kept" else how[p]
                    for p in res.parents)
        dec = res.decomposition
        plan = make_plan(dec, env, objective)
        reuse = {c.key: c for c in ctrl.cells if c.status == OPTIMAL}
        ctrl = design(name, dec, plan, spec, reuse=reuse, **kwargs)
        out.resolved_cells += ctrl.stats.get("solved_cells", len(ctrl.cells))
        out.reused_cells += ctrl.stats.get("reused_cells", 0)
        rep = check_controllers(ctrl)
        out.rounds = rnd
    else:
        if rep.failed:
            out.stopped = "max_rounds"
    out.decomposition, out.plan, out.controllers, out.check = dec, plan, ctrl, rep
    out.origin, out.how = origin, how
    out.unresolved = [(c.cell, _first_failure(rep, ctrl, c.cell)) for c in rep.failed]
    if not rep.failed:
        out.stopped = "certified"
    return out
