"""The margin design (FORMULATION 4d, the first-order default): every exit cell's rows are
robust to landmark errors of radius ``rho_design`` and velocity errors of radius
``delta_design``, a fraction (``margin_fraction``) of the largest radii the cell admits, or
absolute radii from the map; progress gets room half-way to ``rho*``. Goal cells keep the
nominal design and report how far their equilibrium moves per error. Written for a model
with radii (the single integrator: ``margins.py`` and ``Model.with_errors``)."""

from __future__ import annotations

from ...tolerances import RADIUS_TOL
from ...vocab import GOAL, MARGIN
from ..margins import Margins, Radii, goal_margins
from .base import Design


def _radius_violation(cell_id: int, key: str, asked: float, best: float, at: str) -> dict:
    what = "landmark-error" if key == "landmark_error" else "velocity-error"
    msg = (f"cell {cell_id}: synthesis.{key} {asked:.4g} exceeds the largest {what} radius this "
           f"cell admits ({best:.4g} {at}): lower synthesis.{key}, use 'auto', or split the cell")
    return {"family": key, "index": None, "amount": asked - best, "vertex": None,
            "hint": f"lower synthesis.{key} or use 'auto'", "message": msg}


class MarginDesign(Design):
    name = MARGIN

    def solve(self, setup, cell, local, offset, prepared):
        nominal = setup.nominal(local, offset)
        if local.mode == GOAL:
            return (res := setup.solve(nominal)), goal_margins(res)
        syn = setup.syn
        radii = Radii(nominal, setup.cache, syn.solver)
        f, le, ve = syn.margin_fraction, syn.landmark_error, syn.velocity_error
        if ve == "auto":
            rho_d = f * radii.rho_max(0.0) if le == "auto" else float(le)
            d_star = radii.delta_max(rho_d)
            delta_d = f * d_star
            r_star = radii.rho_max(delta_d)
        else:
            delta_d = float(ve)
            r_star = radii.rho_max(delta_d)
            rho_d = f * r_star if le == "auto" else float(le)
            d_star = radii.delta_max(rho_d)
        bad = []
        if le != "auto" and rho_d > r_star * (1 + RADIUS_TOL):
            bad.append(_radius_violation(local.id, "landmark_error", rho_d, r_star,
                                         f"at velocity_error {delta_d:.4g}"))
        elif ve != "auto" and delta_d > d_star * (1 + RADIUS_TOL):
            bad.append(_radius_violation(local.id, "velocity_error", delta_d, d_star,
                                         f"at landmark_error {rho_d:.4g}"))
        # progress gets room beyond the design radius (half-way to rho*), so that it stays
        # strictly positive under every error of the design radii, the worst one included
        res = setup.solve(setup.model.with_errors(nominal, rho_d, delta_d,
                                                  max(rho_d, 0.5 * (rho_d + r_star))))
        if bad:
            res.status = "infeasible"
        return res, Margins(r_star, rho_d, d_star, delta_d, None, bad)


MARGIN_DESIGN = MarginDesign()
