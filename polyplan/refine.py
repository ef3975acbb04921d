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
solved again.

When it stops (``Refinement.stopped``; :func:`stop_line` words each reason as one line
that names the map key to change, and ``docs/synthesis.md`` explains them):

* ``certified``: every cell is certified;
* ``depth`` (before any round, and before every round): the gains need cells so shallow
  that no refinement within ``max_cells`` can certify the map (:func:`depth_budget`);
* ``stalled``: for ``STALL_ROUNDS`` rounds in a row, neither did the failing cells' area
  fall by ``AREA_PROGRESS`` nor their worst violation per unit of cell size fall: smaller
  cells do not help (:func:`_progress`);
* ``max_rounds``, ``max_cells`` (no round starts with that many cells), ``min_cell_size``
  (every failing cell's longest diagonal is below it), ``no_cut`` (every cut would make a
  degenerate piece);
* ``not_geometric``: the only failures left are ones no cut can fix (:func:`refinable`):
  second-order handoffs (FORMULATION 5b: the rows of the cell hold, the design does not hand
  over safely) and the margin design's "no room" when the map itself sets both error radii
  to 0; :func:`not_refinable_line` says what fixes them instead;
* ``solver``: a round's design raised a solver failure (the previous round's design is
  kept and the failure is the line);
* ``disabled``: ``decomposition.refine`` is off.

No stop depends on the clock: the same map stops at the same round on any machine (a
cached artifact must not depend on how busy the machine was).

**The depth needed** (the rule behind ``depth``). Take a cell, its exit face (goal cell:
the bisector at the goal) and ``V = n.x + v0 >= 0`` with ``V = 0`` on it, and a point
``x`` of the cell. Every row of the LP holds at every state of ``Q`` (4a: the cell; 4b: the
cell x ``W``; 5b: the certified set ``E``), with slacks ``<= 0`` that only make it stricter.

* *First order* (4a, 4d): the CLF row ``n.u(x) + c_V V(x) <= S_l <= 0`` and the input
  rows ``u(x) in U`` give ``c_V V(x) <= -n.u(x) <= h_U(-n)``, where ``h_U(d) = max_{u in U}
  d.u`` (``u_max |n|_1`` for the box).
* *Second order at rest* (4b, 5b): the state ``(x, 0)`` is in ``Q`` (5b: for every position
  of ``E``; ``psi_w(x, 0) = p1 h_w(x) >= 0``). There the ECLF row reads ``n.u + c0 V <= 0``;
  the input rows give ``-n.u <= h_U(-n)``, and the velocity rows ``a_j.u <= c_w (b_j -
  a_j.v)`` at ``v = 0`` put ``u`` in ``c_w W``, so ``-n.u <= c_w h_W(-n)``. Hence
  ``c0 V(x) <= min(h_U(-n), c_w h_W(-n))``.

So a certified cell is at most ``D(n) = speed(n) / c`` deep, with ``c = K_V[0]``, and at
most ``D = max_n D(n)`` in its own direction: it lies in a strip ``D`` wide, so its area is
at most ``D`` times its diameter. Refinement only subdivides (every final cell lies in one
cell it started from), so cell ``c`` becomes at least ``area(c) / (D diam(c))`` cells.
A round starts only below ``max_cells`` cells, and makes at most ``3`` new cells per cut (the
cut and one fan chord at each of its two ends) with at most ``MAX_SLABS - 1`` cuts per cell,
so it ends with at most ``GROWTH = 1 + 3 (MAX_SLABS - 1)`` times its cells. If the cells
needed exceed ``GROWTH * max_cells``, no refinement can certify the map: it stops before
the round. (For the handoff design the bound is on the positions of the certified sets;
carried walls may exclude positions near corners of a cell from ``E``, so there it assumes
that a cell's certified set holds its cell at rest, which is what 5b aims for.) The rule is
necessary, not sufficient: it never stops a refinement that could succeed within its
budget, and a map it lets through may still fail (then ``stalled`` or the other limits stop
it).

In second order the same rows give more, at any state ``(x, v)`` of ``Q``: ``c0 V + c1 n.v
<= h_U(-n)`` and ``c0 V + (c1 - c_w) n.v <= c_w h_W(-n)`` (the velocity rows put ``u`` in
``c_w (W - v)``). Written out for the box at ``V = 0`` moving away from the exit at full
speed (``n.v = v_max |n|_1``): ``c1 v_max <= u_max`` and ``c1 <= 2 c_w``. No cell size
helps when they fail, but the state is in ``E`` only where the walls let the robot move
so fast away from the exit (in a corridor, along the walls), so they are not a stop of
their own: the ``stalled`` line names them when they fail.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import ceil

import numpy as np

from .certify import CheckReport, check_controllers
from .errors import DesignError
from .geometry.decompose import Decomposition
from .geometry.polygon import diameter
from .geometry.split import Cut, halving_cut, split
from .planning import Plan, make_plan
from .synthesis.design import Controllers, design
from .vocab import OPTIMAL, PAPER, Stopped

#: A cell is cut into slabs when its depth needs more than this fraction of the input
#: bound's speed towards the exit (the barriers and the error margins need the rest).
DEPTH_FRACTION = 0.5

#: At most this many slabs per cell and round (a far too fast K_V must not make millions).
MAX_SLABS = 8

#: At most this many times its cells after one round: every cut adds its own piece and at
#: most one fan chord at each end, and a cell gets at most ``MAX_SLABS - 1`` cuts.
GROWTH = 1 + 3 * (MAX_SLABS - 1)

#: A round makes progress if the failing cells' area falls by this fraction, or if their
#: worst violation per unit of cell size falls (by ``VIOLATION_PROGRESS``).
AREA_PROGRESS = 0.05
VIOLATION_PROGRESS = 0.01

#: Refinement stops (``stalled``) after this many rounds in a row without progress.
STALL_ROUNDS = 2


@dataclass(frozen=True)
class SplitRecord:
    """One cell of round ``round``'s input split into ``children`` of its output."""

    round: int
    cell: int
    children: tuple[int, ...]
    kind: str  # "cut" (the cell failed) | "conforming" (a neighbour gained a vertex)
    reason: str


@dataclass(repr=False)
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
    #: why it stopped (``vocab.Stopped``; the module doc lists them)
    stopped: Stopped = "certified"
    resolved_cells: int = 0  # cells solved again, over all rounds
    reused_cells: int = 0  # cells whose controller was kept
    #: the stop as one line for the user, naming the map key to change ("" if certified)
    stop_reason: str = ""

    @property
    def certified(self) -> bool:
        return not self.check.failed

    def __repr__(self) -> str:  # one line: the stage values are its attributes
        what = ("certified" if self.certified else
                f"{len(self.check.failed)} cell(s) not certified, stopped: {self.stopped}")
        return (f"Refinement({self.rounds} round(s), {self.cells_before} -> "
                f"{len(self.decomposition.cells)} cells, {len(self.splits)} split(s), {what})")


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


def _support(vertices: np.ndarray | None, d: np.ndarray) -> float:
    """``max d.z`` over the polytope with these vertices (inf without a polytope)."""
    return np.inf if vertices is None else float(np.max(vertices @ d))


def rest_speed(ctrl: Controllers, n) -> tuple[float, str]:
    """The largest speed towards the exit (``-n.u``) that the input and velocity rows allow
    at rest, and which map keys bound it (the module doc: ``min(h_U(-n), c_w h_W(-n))``)."""
    n = np.asarray(n, dtype=float)
    best = (np.inf, "")
    if ctrl.input_set is not None:
        best = (_support(ctrl.input_set.vertices, -n), ctrl.model.input_bound_keys)
    if not ctrl.model.input_is_velocity and ctrl.velocity_set is not None \
            and "K_vel" in ctrl.gains:
        v = float(ctrl.gains["K_vel"][0]) * _support(ctrl.velocity_set.vertices, -n)
        if v < best[0]:
            best = (v, "gains.K_vel or dynamics.velocity_bound")
    return best


def _area(P: np.ndarray) -> float:
    r = P - P[0]
    return 0.5 * abs(float(np.dot(r[:, 0], np.roll(r[:, 1], -1))
                           - np.dot(r[:, 1], np.roll(r[:, 0], -1))))


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def depth_budget(ctrl: Controllers, max_cells: int) -> str | None:
    """The ``depth`` stop (module doc): None if a refinement within ``max_cells`` might
    certify the map, else the line that says why not, with the numbers."""
    c = float(ctrl.gains["K_V"][0])
    # the largest speed at rest in any direction: the vertices' largest norm
    inputs = ctrl.model.input_bound_keys  # dynamics.input_bound (the unicycle: its limits)
    radius = {inputs: None, "gains.K_vel or dynamics.velocity_bound": None}
    if ctrl.input_set is not None:
        radius[inputs] = float(np.max(np.hypot(*ctrl.input_set.vertices.T)))
    if not ctrl.model.input_is_velocity and ctrl.velocity_set is not None \
            and "K_vel" in ctrl.gains:
        radius["gains.K_vel or dynamics.velocity_bound"] = float(ctrl.gains["K_vel"][0]) * float(
            np.max(np.hypot(*ctrl.velocity_set.vertices.T)))
    known = {k: v for k, v in radius.items() if v is not None}
    if not known or c <= 0:
        return None
    key = min(known, key=known.get)
    D = known[key] / c
    need, worst, worst_need = 0.0, None, 0.0
    for cell in ctrl.cells:
        P = cell.spec.vertices
        k = max(1.0, _area(P) / (D * diameter(P)[0]))
        need += k
        if k > worst_need:
            worst, worst_need = cell.spec.id, k
    reach = GROWTH * max_cells
    if need <= reach:
        return None
    what = "the input bound" if key == inputs else "K_vel times the velocity bound"
    return (f"refinement cannot certify the map: gains.K_V {_fmt(c)} needs every cell at most "
            f"{_fmt(D)} deep (at rest the CLF needs speed K_V V towards the exit, at most "
            f"{what} {_fmt(known[key])}), so at least {need:.3g} cells (cell {worst} alone "
            f"{worst_need:.3g}), more than a refinement within decomposition.max_cells "
            f"{max_cells} can make (a round multiplies its cells by at most {GROWTH}); "
            f"lower gains.K_V or raise {key}")


def _violation_hint(ctrl: Controllers) -> str:
    """Second order, box sets: the conditions at ``V = 0`` moving away from the exit at full
    speed (module doc) that fail, or ""."""
    if ctrl.model.input_is_velocity or ctrl.velocity_set is None or "K_vel" not in ctrl.gains:
        return ""
    c1 = float(ctrl.gains["K_V"][1])
    c_w = float(ctrl.gains["K_vel"][0])
    v_max = float(np.max(np.abs(ctrl.velocity_set.vertices)))
    bad = []
    if ctrl.input_set is not None:
        u_max = float(np.max(np.abs(ctrl.input_set.vertices)))
        if c1 * v_max > u_max:
            bad.append(f"gains.K_V[1] x dynamics.velocity_bound <= dynamics.input_bound "
                       f"({_fmt(c1 * v_max)} > {_fmt(u_max)})")
    if c1 > 2 * c_w:
        bad.append(f"gains.K_V[1] <= 2 gains.K_vel ({_fmt(c1)} > {_fmt(2 * c_w)})")
    if not bad:
        return ""
    return ("; where the robot may move away from the exit at full speed (along walls) the "
            "second-order CLF needs " + " and ".join(bad) + " whatever the cell's size")


@dataclass(frozen=True)
class _Progress:
    """What the stall rule compares between rounds: the failing cells' share of the map's
    area, and the worst violation amount per unit of diameter of the infeasible ones
    (None: no infeasible cell)."""

    area: float
    violation: float | None
    depth: float  # the failing cells' largest depth (V at their deepest vertex)
    deepest: int | None  # that cell


def _progress(ctrl: Controllers, failing: list[int]) -> _Progress:
    total = sum(_area(c.spec.vertices) for c in ctrl.cells) or 1.0
    area, worst, depth, deepest = 0.0, None, 0.0, None
    for i in failing:
        cell = ctrl.cells[i]
        P = cell.spec.vertices
        area += _area(P)
        d = float(np.max(P @ cell.spec.n + cell.spec.v0))
        if deepest is None or d > depth:
            depth, deepest = d, i
        amounts = [float(v["amount"]) for v in cell.violations if "amount" in v]
        if cell.status != OPTIMAL and amounts:
            r = max(amounts) / max(diameter(P)[0], 1e-300)
            worst = r if worst is None else max(worst, r)
    return _Progress(area / total, worst, depth, deepest)


def _advanced(before: _Progress, after: _Progress) -> bool:
    if after.area <= (1.0 - AREA_PROGRESS) * before.area:
        return True
    if before.violation is None or after.violation is None:
        return after.violation is None and before.violation is not None
    return after.violation < (1.0 - VIOLATION_PROGRESS) * before.violation


def _stall_line(ctrl: Controllers, rnd: int, first: _Progress, last: _Progress) -> str:
    cell = ctrl.cells[last.deepest if last.deepest is not None else 0]
    speed, key = rest_speed(ctrl, cell.spec.n)
    D = speed / float(ctrl.gains["K_V"][0])
    viol = ("" if first.violation is None or last.violation is None else
            f", their worst violation per unit of size {_fmt(first.violation)} -> "
            f"{_fmt(last.violation)}")
    deep = (f"; cells must be at most {_fmt(D)} deep at rest (speed {_fmt(speed)} / K_V[0]) "
            f"and the deepest failing one, cell {cell.spec.id}, is {_fmt(last.depth)}"
            if np.isfinite(D) else "")
    return (f"refinement stalled after round {rnd}: for {STALL_ROUNDS} rounds the failing cells "
            f"kept {100 * first.area:.0f}% -> {100 * last.area:.0f}% of the map's area{viol}: "
            f"smaller cells have not helped{deep}{_violation_hint(ctrl)}; lower gains.K_V"
            f"{' or raise ' + key if key else ''}")


def stop_line(ref: Refinement, *, max_rounds: int | None = None,
              min_cell_size: float | None = None, max_cells: int | None = None) -> str:
    """Why refinement stopped, as one line that names the map key to change (the line
    stored with the refinement when there is one)."""
    if ref.stop_reason or ref.stopped == "certified":
        return ref.stop_reason
    k = len(ref.check.failed)
    n = len(ref.decomposition.cells)
    def val(x):
        return "" if x is None else f" {_fmt(x) if isinstance(x, float) else x}"
    lines = {
        "max_rounds": f"refinement stopped after decomposition.max_rounds{val(max_rounds)} "
                      f"round(s) with {k} cell(s) failing; raise decomposition.max_rounds",
        "max_cells": f"refinement stopped at {n} cells, decomposition.max_cells"
                     f"{val(max_cells)}; raise decomposition.max_cells, or lower gains.K_V "
                     f"so that larger cells certify",
        "min_cell_size": f"refinement stopped: the {k} failing cell(s) are all smaller than "
                         f"decomposition.min_cell_size{val(min_cell_size)} (longest diagonal); "
                         f"lower decomposition.min_cell_size, or change the gains (gains.K_V, "
                         f"gains.K_h)",
        "no_cut": f"refinement stopped: every cut of the {k} failing cell(s) would make a "
                  f"degenerate piece; change the gains (gains.K_V, gains.K_h), not the cells",
        "disabled": "decomposition.refine is off; set it to true to split the failing cells",
    }
    if ref.stopped == "not_geometric":
        return not_refinable_line(ref.controllers.design, ref.check)
    return lines.get(ref.stopped, "refinement stopped")


def _no_room(cert) -> bool:
    return bool(cert.failures) and all("no room for errors" in f for f in cert.failures)


def refinable(cert, status: str, no_room_by_choice: bool) -> bool:
    """Whether refinement addresses this failed certificate by splitting its cell: an
    infeasible cell or one whose own rows fail. Not: a cell whose rows hold and only its
    handoff fails (second order, FORMULATION 5b: the design, not the geometry), nor the
    margin design's "no room" when the map asks for zero error radii itself, nor the goal
    region (FORMULATION 4e: a cut would destroy it; its radius or the gains fix it)."""
    if cert.region:
        return False
    if status == OPTIMAL and cert.rows_certified and cert.handoff_failure is not None:
        return False
    return not (no_room_by_choice and _no_room(cert))


def not_refinable_line(design: str, rep: CheckReport) -> str:
    """What fixes the failures that no cut can (the ``not_geometric`` stop), naming the
    map keys: one line (``design``: the cells' design, ``vocab.DesignKind``)."""
    failed = list(rep.failed)
    handoff = [c for c, st in zip(rep.certificates, rep.statuses, strict=True)
               if not c.certified and st == OPTIMAL and c.rows_certified
               and c.handoff_failure is not None]
    parts = []
    if handoff:
        cells = ", ".join(str(c.cell) for c in handoff[:5]) + (", ..." if len(handoff) > 5 else "")
        if design == PAPER:
            parts.append(f"cell(s) {cells} meet every row but hand the robot to the next cell "
                         "too fast near a corner (synthesis.design: paper certifies each cell, "
                         "not what it hands over): set synthesis.design: handoff (the "
                         "default), whose certified sets limit the speed near corners, or "
                         "lower dynamics.velocity_bound")
        else:
            parts.append(f"cell(s) {cells} hand the robot to the next cell outside its "
                         "certified set: lower dynamics.velocity_bound or gains.K_V")
    if any(_no_room(c) for c in failed):
        parts.append("exit cells have no room for landmark errors because the map sets "
                     "synthesis.landmark_error and synthesis.velocity_error to 0: set "
                     "synthesis.landmark_error (auto by default), or synthesis.design: paper "
                     "for a design without error margins")
    if not parts:
        parts.append("change the gains (gains.K_V, gains.K_h)")
    return "refinement cannot fix this, smaller cells do not change it: " + "; ".join(parts)


def refine_hint(design: str, rep: CheckReport | None, *, enabled: bool,
                ctrl: Controllers | None = None, max_cells: int = 100_000,
                no_room_by_choice: bool = False) -> str:
    """For a stage that fails before refinement ran (synthesize: its ``ctrl``; check: its
    ``rep``): whether ``polyplan refine`` would split the failing cells, or what fixes them
    instead (the ``depth`` rule's line when no refinement within ``max_cells`` can; the
    design or the keys when no cut can)."""
    if rep is not None:
        if not any(refinable(c, st, no_room_by_choice)
                   for c, st in zip(rep.certificates, rep.statuses, strict=True)
                   if not c.certified):
            return not_refinable_line(design, rep)
    hopeless = None if ctrl is None else depth_budget(ctrl, max_cells)
    if hopeless is not None:
        return hopeless
    if not enabled:
        return ("set decomposition.refine: true and `polyplan refine` (or `polyplan run`) "
                "splits the failing cells and solves them again")
    return ("`polyplan refine` (or `polyplan run`, whose refine stage does it) splits the "
            "failing cells and solves them again")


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
        out.stop_reason = stop_line(out) if rep.failed else ""
        return out
    kwargs = {} if progress is None else {"progress": progress}
    syn = spec.synthesis
    no_room_by_choice = syn.landmark_error == 0 and syn.velocity_error == 0
    history: list[_Progress] = []
    stalled = 0
    for rnd in range(1, max_rounds + 1):
        # failures no cut can fix are left alone: a cell whose rows hold and only its
        # handoff fails (second order, FORMULATION 5b: the design, not the geometry), and
        # the margin design's "no room" when the map asks for zero radii itself
        # and the goal region (FORMULATION 4e), which a cut would destroy
        failing = [c.cell for c in rep.failed
                   if refinable(c, ctrl.cells[c.cell].status, no_room_by_choice)
                   and not ctrl.cells[c.cell].spec.is_region]
        if not rep.failed:
            break
        if not failing:
            out.stopped = "not_geometric"
            break
        hopeless = depth_budget(ctrl, max_cells)
        if hopeless is not None:
            out.stopped, out.stop_reason = "depth", hopeless
            break
        history.append(_progress(ctrl, failing))
        if len(history) > 1:
            stalled = 0 if _advanced(history[-2], history[-1]) else stalled + 1
            if stalled >= STALL_ROUNDS:
                out.stopped = "stalled"
                out.stop_reason = _stall_line(ctrl, rnd - 1, history[-1 - STALL_ROUNDS],
                                              history[-1])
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
        if dec.goal_cell is not None and dec.goal_cell in res.repaired_cells:
            out.stopped = "no_cut"  # a cut would put a vertex on the goal region's face
            break
        if not res.cut_cells:
            out.stopped = "no_cut"  # every cut would have made a degenerate piece
            break
        new_dec = res.decomposition
        new_plan = make_plan(new_dec, env, objective)
        reuse = {c.key: c for c in ctrl.cells if c.status == OPTIMAL}
        try:
            new_ctrl = design(name, new_dec, new_plan, spec, reuse=reuse, **kwargs)
        except DesignError as err:  # a solver failure in this round: keep the last round's
            out.stopped = "solver"
            out.stop_reason = (f"refinement stopped in round {rnd} ({len(new_dec.cells)} "
                               f"cells; the design of round {rnd - 1} is kept): {err}")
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
        dec, plan, ctrl = new_dec, new_plan, new_ctrl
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
        out.stopped, out.stop_reason = "certified", ""
    elif not out.stop_reason:
        out.stop_reason = stop_line(out, max_rounds=max_rounds, min_cell_size=min_cell_size,
                                    max_cells=max_cells)
    return out
