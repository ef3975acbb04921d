"""The margin design (FORMULATION 4d, the first-order default): every exit cell's rows are
robust to landmark errors of radius ``rho_design`` and velocity errors of radius
``delta_design``, a fraction (``margin_fraction``) of the largest radii the cell admits, or
absolute radii from the map; progress gets room half-way to ``rho*``. Goal cells keep the
nominal design and report how far their equilibrium moves per error. Written for a model
with radii (the single integrator: ``margins.py`` and ``Model.with_errors``)."""

from __future__ import annotations

import time

import numpy as np

from ...errors import DesignError
from ...frame import Frame
from ...tolerances import RADIUS_TOL
from ...vocab import EXIT, GOAL, MARGIN, OPTIMAL
from .. import batch
from ..batch import structure
from ..margins import Margins, Radii, goal_margins
from ..solve import tiebroken
from .base import Design, Solved


def _radius_violation(cell_id: int, key: str, asked: float, best: float, at: str) -> dict:
    """``asked`` and ``best`` in map units."""
    what = "landmark-error" if key == "landmark_error" else "velocity-error"
    msg = (f"cell {cell_id}: synthesis.{key} {asked:.4g} exceeds the largest {what} radius this "
           f"cell admits ({best:.4g} {at}): lower synthesis.{key}, use 'auto', or split the cell")
    return {"family": key, "index": None, "amount": asked - best, "vertex": None,
            "hint": f"lower synthesis.{key} or use 'auto'", "message": msg}


def _radii(radii: Radii, syn, cell_id: int, frame: Frame | None = None,
           power: int = 1) -> tuple[float, float, float, float, list[dict]]:
    """``(rho*, rho_design, delta*, delta_design, violations)`` of one cell from the map's
    ``synthesis`` options (a fraction of the largest radii, or absolute radii, given in map
    units): the radii in the cell's ``frame`` (``radii``' problem is in it), the violations'
    numbers in map units. ``power``: the model's order (``delta`` is a length per time to
    that power: a velocity error for order 1, an acceleration error for order 2)."""
    fr = frame or Frame(np.zeros(2))
    f, le, ve = syn.margin_fraction, syn.landmark_error, syn.velocity_error
    if ve == "auto":
        rho_d = f * radii.rho_max(0.0) if le == "auto" else fr.size(float(le))
        d_star = radii.delta_max(rho_d)
        delta_d = f * d_star
        r_star = radii.rho_max(delta_d)
    else:
        delta_d = fr.size(float(ve), power)
        r_star = radii.rho_max(delta_d)
        rho_d = f * r_star if le == "auto" else fr.size(float(le))
        d_star = radii.delta_max(rho_d)
    bad = []
    rho_m, delta_m = fr.size_to_map(rho_d), fr.size_to_map(delta_d, power)
    if le != "auto" and rho_d > r_star * (1 + RADIUS_TOL):
        bad.append(_radius_violation(cell_id, "landmark_error", rho_m, fr.size_to_map(r_star),
                                     f"at velocity_error {delta_m:.4g}"))
    elif ve != "auto" and delta_d > d_star * (1 + RADIUS_TOL):
        bad.append(_radius_violation(cell_id, "velocity_error", delta_m,
                                     fr.size_to_map(d_star, power), f"at landmark_error {rho_m:.4g}"))
    return r_star, rho_d, d_star, delta_d, bad


def _progress_rho(rho_d: float, r_star: float) -> float:
    """Progress gets room beyond the design radius (half-way to rho*), so that it stays
    strictly positive under every error of the design radii, the worst one included."""
    return max(rho_d, 0.5 * (rho_d + r_star))


class MarginDesign(Design):
    name = MARGIN

    def solve(self, setup, cell, local, frame, prepared):
        nominal = setup.nominal(local, frame)
        if local.mode == GOAL and not local.is_region:
            return (res := setup.solve(nominal)), goal_margins(res)
        radii = Radii(nominal, setup.cache, setup.syn.solver)
        r_star, rho_d, d_star, delta_d, bad = _radii(radii, setup.syn, local.id, nominal.frame)
        res = setup.solve(setup.model.with_errors(nominal, rho_d, delta_d,
                                                  _progress_rho(rho_d, r_star)))
        if bad:
            res.status = "infeasible"
        margins = Margins(r_star, rho_d, d_star, delta_d, None, bad)
        if local.is_region and res.theta is not None:  # 4e: how far the state may settle
            offsets = goal_margins(res)
            margins.goal_offset_per_error = offsets.goal_offset_per_error
            margins.goal_offset_per_velocity_error = offsets.goal_offset_per_velocity_error
        return res, margins

    def solve_block(self, setup, items, prepared):
        """The first-order exit cells of the block, the cells of each structure together
        (``batch.py`` builds their rows, radius rows, dual LPs and tie-break forms at once);
        the radius LPs, the LP and the tie-break of each are then solved as :meth:`solve`
        solves them, with the same calls to every solver in the same order. Cells whose
        LP the solver does not solve at once (infeasible, or its tolerance) and cells with
        no room (design radii 0) are solved by :meth:`solve`'s path (the one-cell
        builders, the elastic relaxation)."""
        syn = setup.syn
        if not setup.model.batched_rows or syn.formulation != "dual" or setup.input_set is None:
            return {}
        groups: dict[tuple, list[int]] = {}
        for pos, (_, local, _) in enumerate(items):
            if local.mode == EXIT:
                groups.setdefault(structure(local), []).append(pos)
        out = {}
        for positions in groups.values():
            out.update(self._solve_group(setup, items, positions))
        return out

    def _solve_group(self, setup, items, positions):
        syn, cache = setup.syn, setup.cache
        t0 = time.perf_counter()
        nom = batch.nominal([items[p][1] for p in positions], [items[p][2] for p in positions],
                            setup.gains["K_h"], setup.gains["K_V"], setup.input_set,
                            setup.weights)
        B = len(positions)
        radii, walls, secs = [], np.zeros(B), np.zeros(B)
        failed: dict[int, DesignError] = {}
        for j in range(B):
            tj, sj = time.perf_counter(), cache.seconds
            r = Radii(nom.problem(j), cache, syn.solver, rows=nom.rows(j))
            try:
                radii.append(_radii(r, syn, nom.cells[j].id, nom.frames[j]))
            except DesignError as err:  # raised when the loop reaches the cell
                failed[j] = err
                radii.append((0.0, 0.0, 0.0, 0.0, []))
            walls[j], secs[j] = time.perf_counter() - tj, cache.seconds - sj
        r_star, rho_d, d_star, delta_d = (np.array([r[i] for r in radii]) for i in range(4))
        progress = np.maximum(rho_d, 0.5 * (rho_d + r_star))
        roomy = np.flatnonzero(((progress > 0) | (delta_d > 0))
                               & ~np.isin(np.arange(B), list(failed)))  # with a norm term
        rob = None if not len(roomy) else batch.robust(nom, roomy, rho_d[roomy], delta_d[roomy],
                                                       progress[roomy])
        where = {int(j): q for q, j in enumerate(roomy)}
        share = (time.perf_counter() - t0 - walls.sum()) / B  # building, per cell
        out = {}
        for j, pos in enumerate(positions):
            if j in failed:
                out[pos] = Solved(None, None, error=failed[j])
                continue
            tj, sj = time.perf_counter(), cache.seconds
            q = where.get(j)
            try:
                res = self._solve_one(setup, nom, rob, q, j, rho_d, delta_d, progress, tj)
            except DesignError as err:
                out[pos] = Solved(None, None, error=err)
                continue
            bad = radii[j][4]
            if bad:
                res.status = "infeasible"
            wall = time.perf_counter() - tj
            res.solve_time = walls[j] + wall + share
            lp_secs = cache.seconds - sj - res.tiebreak_time
            out[pos] = Solved(res, Margins(float(r_star[j]), float(rho_d[j]), float(d_star[j]),
                                           float(delta_d[j]), None, bad),
                              res.solve_time, float(secs[j] + lp_secs))
        return out

    @staticmethod
    def _solve_one(setup, nom, rob, q, j, rho_d, delta_d, progress, t0):
        """Cell ``j`` of the group (``q``: its index among the robust ones, or None): its LP
        and tie-break on the batch's arrays, or the one-cell path (no room, or an LP the
        solver does not solve at once: infeasible, or its tolerance)."""
        syn, cache = setup.syn, setup.cache
        if q is not None:
            lp = rob.dual_program(q)
            first = cache.solve(syn.solver, lp)
            if first.ok:
                return tiebroken(rob.problem(q), cache, syn.tiebreak_solver, OPTIMAL, first,
                                 float(lp.cost @ first.x), rob.vertex_program(q), t0,
                                 first.solver_time)
        return setup.solve(setup.model.with_errors(
            setup.nominal(nom.cells[j], nom.frames[j]), float(rho_d[j]), float(delta_d[j]),
            float(progress[j])))


MARGIN_DESIGN = MarginDesign()
