"""The deform stage (pure): reuse the stored gains on deformed maps (FORMULATION 8).

For every deformation of the map (and every step of a sweep, every sample of a jitter),
the cells keep their vertex-id lists, the landmarks move with the vertices, each cell's
H-representation and Lyapunov direction are recomputed, and the certificate of
FORMULATION 5 is evaluated with the *stored* gains (order 2: with the handoff of 5b, and
the handoff design's certified sets recomputed for the deformed cells). Deformations that are not sweeps or
jitter are then simulated. A cell that the deformation breaks (non-convex, flipped,
overlapping) is reported as an invalid deformation with the reason.

Goal cells cannot keep their equilibrium exactly at a moved goal, so they are judged by a
practical criterion and counted separately: their barrier and input rows hold at every
vertex but the goal, the closed loop is Hurwitz, and the equilibrium stays inside the
(deformed) goal cells' union. A variant counts as certified when it has no invalid cell
and every exit cell is certified; how many goal cells meet the practical criterion is
reported beside it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cellspec import cell_spec
from .certify import certify_cell
from .geometry.decompose import Decomposition
from .geometry.deform import Variant, invalid_cells, variants
from .planning import Plan, locate_cell
from .synthesis.design import ControllerCell, Controllers
from .trajectories import Simulation, run_simulations
from .vocab import EXIT, FAMILIES, GOAL, MARGIN, OPTIMAL


@dataclass
class VariantResult:
    label: str
    magnitude: float
    vertices: np.ndarray
    invalid: dict[int, str]
    certified: list[int]  # exit cells certified, and goal cells certified exactly
    total: int
    worst: dict[str, float]  # smallest margin per family over the valid cells
    failures: list[str]  # "cell i: reason"
    simulation: Simulation | None = None
    skipped_starts: int = 0
    exit_cells: int = 0  # how many of the cells are exit cells
    exit_certified: int = 0
    goal_cells: int = 0
    goal_practical: int = 0  # goal cells that meet the practical criterion
    goal_exact: int = 0  # goal cells certified exactly
    #: second order: the practical criterion proves nothing (a deformed goal cell's states
    #: can cross its faces through the moved goal), so goal cells must certify exactly
    strict_goals: bool = False

    @property
    def all_certified(self) -> bool:
        """No invalid cell, and every exit cell certified (goal cells: see goals_ok; with
        ``strict_goals`` every goal cell certified exactly, too)."""
        return not self.invalid and self.exit_certified == self.exit_cells and (
            not self.strict_goals or self.goal_exact == self.goal_cells)

    @property
    def goals_ok(self) -> bool:
        return not self.invalid and self.goal_practical == self.goal_cells


@dataclass
class DeformationResult:
    name: str
    kind: str
    variants: list[VariantResult]
    jitter_curve: list[tuple[float, float]] = field(default_factory=list)  # (radius, fraction)
    goal_curve: list[tuple[float, float]] = field(default_factory=list)  # goal cells' fraction
    paper_curve: list[tuple[float, float]] = field(default_factory=list)  # the paper's design

    @property
    def limit(self) -> float | None:
        """Sweeps: the largest magnitude up to which every step certifies (None: even the
        first step fails)."""
        last = None
        for v in self.variants:
            if not v.all_certified:
                break
            last = v.magnitude
        return last


@dataclass
class DeformReport:
    map: str
    results: list[DeformationResult]


def deformed_controllers(ctrl: Controllers, dec: Decomposition, plan: Plan,
                         vertices: np.ndarray, skip: set[int] | None = None) -> Controllers:
    """The stored gains on the deformed cells (landmarks = the moved vertices). A handoff
    design (order 2) gets its certified sets again, for the deformed geometry: they are
    geometry, not gains, and the certificate then checks them against the stored gains."""
    region = dec.goal_cell  # a goal region's goal moves with its law (FORMULATION 4e)
    goal = None if region is None else moved_goal(ctrl, dec, vertices)
    specs = [cell_spec(p.cell, vertices[list(dec.cells[p.cell])], p.mode, p.exit_face,
                       p.goal_vertex, p.next_cell,
                       goal_point=goal if p.cell == region else None) for p in plan.cells]
    entries = {}
    if any(c.entry_set is not None for c in ctrl.cells):
        from .synthesis.entry import carry_walls, entry_sets, propagation_order

        vel = ctrl.velocity_set
        walls, _ = carry_walls(specs, propagation_order(plan), vel.A, vel.b, ctrl.gains["K_h"],
                               skip=skip)
        entries = entry_sets(specs, walls, vel.A, vel.b, ctrl.gains["K_h"], ctrl.gains["K_vel"])
    cells = [ControllerCell(spec, c.status, c.gains, c.slacks, c.objective,
                            entry_set=entries.get(spec.id))
             for c, spec in zip(ctrl.cells, specs, strict=True)]
    return Controllers(ctrl.map, ctrl.order, ctrl.gains, ctrl.input_set, ctrl.velocity_set,
                       cells, ctrl.solver, ctrl.tiebreak_solver, ctrl.formulation,
                       design=ctrl.design, dynamics=ctrl.dynamics)


def moved_goal(ctrl: Controllers, dec: Decomposition, vertices: np.ndarray) -> np.ndarray:
    """Where a goal region's goal is on the deformed map ``vertices``: the equilibrium of
    its stored law on the moved landmarks, ``Y' k / (1^T k)`` (the law holds ``Y k = (1^T k)
    g``, so ``k / (1^T k)`` are weights of the landmarks that give the goal; an affine map
    takes the goal where it takes them). The goal itself when the law has no rate."""
    c = dec.goal_cell
    g = np.asarray(dec.goal, dtype=float)
    k = np.asarray(ctrl.cells[c].gains.get("k", ()), dtype=float)
    ids = list(dec.cells[c])
    if k.shape != (len(ids),) or not k.sum() > 0:
        return g
    # g plus the landmarks' moves weighted: exactly g when they do not move
    return g + ((vertices[ids] - dec.vertices[ids]).T @ k) / k.sum()


def _goal_region(dctrl: Controllers):
    from shapely.geometry import Polygon
    from shapely.ops import unary_union

    polys = [Polygon(c.spec.vertices) for c in dctrl.cells if c.spec.mode == GOAL]
    return unary_union(polys) if polys else None


def _goal_practical(dctrl: Controllers, cell: ControllerCell, region, tol: float) -> str | None:
    """Why a deformed goal cell fails the practical criterion, or None."""
    from shapely.geometry import Point

    cert = certify_cell(dctrl, cell, practical=True)
    if cert.failures:
        return cert.failures[0]
    eq = cert.equilibrium
    if eq is None or not np.all(np.isfinite(eq)):
        return "the closed loop has no unique equilibrium"
    if region is None or region.distance(Point(eq)) > tol:
        return f"the equilibrium ({eq[0]:.6g}, {eq[1]:.6g}) left the goal cells"
    return None


def _evaluate(v: Variant, dec, plan, ctrl, tol) -> tuple[VariantResult, Controllers]:
    bad = invalid_cells(dec, v.vertices, tol)
    dctrl = deformed_controllers(ctrl, dec, plan, v.vertices, skip=set(bad))
    certified, failures = [], [f"cell {c}: invalid deformation: {r}" for c, r in sorted(bad.items())]
    worst = {}
    exit_ok = goal_ok = goal_exact = 0
    region = _goal_region(dctrl) if not bad else None
    handoffs = {}
    hands_off = dctrl.model.hands_off
    if hands_off:  # 5b: the deformed cells must hand off, too (among the valid cells)
        from .handoff import check_handoffs

        handoffs = check_handoffs(dctrl, skip=set(bad))
    for cell in dctrl.cells:
        cid = cell.spec.id
        if cid in bad:
            continue
        if cell.status != OPTIMAL:
            failures.append(f"cell {cid}: no controller (infeasible at synthesis)")
            continue
        cert = certify_cell(dctrl, cell)
        broken = [h for h in handoffs.get(cid, []) if not h.holds]
        if hands_off and cell.spec.mode == EXIT and cell.spec.next_cell in bad:
            cert.failures.append(f"its handoff is not checked: the next cell "
                                 f"{cell.spec.next_cell} is an invalid deformation")
        if broken:
            cert.handoff_failure = min(broken, key=lambda h: h.value).line()
            cert.failures.append(cert.handoff_failure)
        for f in FAMILIES:
            w = cert.worst(f)
            if w is not None:
                worst[f] = min(worst.get(f, np.inf), w)
        if cert.certified:
            certified.append(cid)
        if cell.spec.mode == EXIT:
            exit_ok += cert.certified
            if not cert.certified:
                failures.append(f"cell {cid}: {cert.failures[0]}")
        elif cert.certified:
            goal_ok += 1
            goal_exact += 1
        elif cell.spec.is_region:  # a goal region is judged exactly (FORMULATION 4e)
            failures.append(f"goal region {cid}: {cert.failures[0]}")
        else:
            why = _goal_practical(dctrl, cell, region, tol)
            if why is None:
                goal_ok += 1
            else:
                failures.append(f"goal cell {cid} (practical criterion): {why}")
    n_goal = sum(c.spec.mode == GOAL for c in dctrl.cells)
    return VariantResult(v.label, v.magnitude, v.vertices, bad, certified, len(dec.cells),
                         worst, failures, exit_cells=len(dctrl.cells) - n_goal,
                         exit_certified=exit_ok, goal_cells=n_goal, goal_practical=goal_ok,
                         goal_exact=goal_exact,
                         strict_goals=hands_off or dec.goal_cell is not None), dctrl


def _paper_design(cfg, dec: Decomposition, plan: Plan) -> Controllers:
    """The same map with the paper's design (FORMULATION 4a, no margins), for comparison."""
    from .synthesis.design import design

    syn = cfg.spec.synthesis.model_copy(update={"design": "paper", "landmark_error": "auto",
                                                "velocity_error": 0.0, "margin_fraction": 0.5})
    return design(cfg.name, dec, plan, cfg.spec.model_copy(update={"synthesis": syn}))


def _curve(out: list[VariantResult], ok) -> list[tuple[float, float]]:
    radii = sorted({v.magnitude for v in out})
    return [(r, sum(ok(v) for v in out if v.magnitude == r)
             / sum(1 for v in out if v.magnitude == r)) for r in radii]


#: A jitter of fewer samples than this is evaluated serially whatever ``jobs`` says.
PARALLEL_MIN_SAMPLES = 8

_WORK: tuple | None = None  # (dec, plan, ctrl, tol, variants) in a worker process


def _init_worker(dec, plan, ctrl, tol, vs) -> None:
    global _WORK
    _WORK = (dec, plan, ctrl, tol, vs)


def _evaluate_block(idx: range) -> list[VariantResult]:
    dec, plan, ctrl, tol, vs = _WORK
    return [_evaluate(vs[i], dec, plan, ctrl, tol)[0] for i in idx]


def _cluster_block(work: tuple, idx: range) -> list[VariantResult]:
    """A Dask worker's samples (``work``: sent once to every worker)."""
    dec, plan, ctrl, tol, vs = work
    return [_evaluate(vs[i], dec, plan, ctrl, tol)[0] for i in idx]


def _evaluate_samples(vs: list[Variant], dec, plan, ctrl, tol, jobs: int,
                      scheduler: str | None = None) -> list[VariantResult]:
    """A jitter's samples (their results only: they are not simulated), on ``jobs``
    processes, or the workers of the Dask scheduler at ``scheduler``, when there are enough
    of them; the same results in the same order whatever runs them (each sample is a
    function of its own vertices)."""
    if len(vs) < PARALLEL_MIN_SAMPLES or (jobs <= 1 and scheduler is None):
        return [_evaluate(v, dec, plan, ctrl, tol)[0] for v in vs]
    from .executor import TASKS_PER_WORKER, run_tasks, split

    if scheduler is not None:
        from .cluster import map_tasks

        done, _ = map_tasks(_cluster_block, (dec, plan, ctrl, tol, vs),
                            lambda threads: split(len(vs), threads * TASKS_PER_WORKER),
                            scheduler, label="deform")
        return [r for block in done for r in block]

    blocks = split(len(vs), jobs * TASKS_PER_WORKER)
    done = run_tasks(_evaluate_block, blocks, jobs, _init_worker, (dec, plan, ctrl, tol, vs),
                     label="deform", who="a deform worker")
    return [r for block in done for r in block]


def run_deformations(cfg, dec: Decomposition, plan: Plan, ctrl: Controllers,
                     progress=lambda it, n, label: it, jobs: int = 1,
                     scheduler: str | None = None) -> DeformReport:
    """Every deformation of the map; jitter of a margin design is also evaluated with the
    paper's design on the same samples (the two curves side by side). A jitter's samples
    run on ``jobs`` processes, or the workers of the Dask scheduler at ``scheduler`` (the
    results do not depend on it)."""
    env = cfg.environment
    tol = env.tol
    results = []
    paper = None
    for i, d in enumerate(progress(cfg.spec.deformations, len(cfg.spec.deformations), "deform")):
        where = f"deformations[{i}] ({d.name})"
        vs = variants(d, env, dec, where)
        curve, goal_curve, paper_curve = [], [], []
        if d.kind == "jitter":  # Monte Carlo: many samples, none simulated
            out = _evaluate_samples(vs, dec, plan, ctrl, tol, jobs, scheduler)
            curve = _curve(out, lambda v: v.all_certified)
            goal_curve = [] if dec.goal_cell is not None else _curve(out, lambda v: v.goals_ok)
            if ctrl.design == MARGIN:  # (a first-order design: config.py)
                paper = paper or _paper_design(cfg, dec, plan)
                paper_curve = _curve(_evaluate_samples(vs, dec, plan, paper, tol, jobs, scheduler),
                                     lambda v: v.all_certified)
        else:
            out = []
            for v in vs:
                res, dctrl = _evaluate(v, dec, plan, ctrl, tol)
                if (d.steps == 1 or v is vs[-1]) and not res.invalid:
                    res.simulation, res.skipped_starts = _simulate(cfg, dec, plan, dctrl, v)
                out.append(res)
        results.append(DeformationResult(d.name, d.kind, out, curve, goal_curve, paper_curve))
    return DeformReport(cfg.name, results)


def _simulate(cfg, dec: Decomposition, plan: Plan, dctrl: Controllers, v: Variant):
    ddec = Decomposition(v.vertices, dec.cells, dec.method, dec.goal_vertex,
                         goal_point=None if dec.goal_point is None else
                         tuple(float(x) for x in dctrl.cells[dec.goal_cell].spec.goal_point),
                         goal_radius=dec.goal_radius)
    starts = [np.asarray(s, dtype=float) for s in cfg.spec.simulation.starts]
    if v.affine is not None:
        A, b = v.affine
        starts = [A @ s + b for s in starts]
    tol = cfg.environment.tol
    kept = [tuple(s) for s in starts if locate_cell(ddec, s, tol) is not None]
    sim_spec = cfg.spec.simulation.model_copy(update={"starts": kept})
    spec = cfg.spec.model_copy(update={"simulation": sim_spec})
    scale = float(np.hypot(*np.ptp(v.vertices, axis=0)))
    return run_simulations(cfg.name, ddec, plan, dctrl, spec, scale), len(starts) - len(kept)
