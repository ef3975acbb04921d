"""The margin design for a model that hands off (FORMULATION 4f, the double integrator;
opt-in, ``synthesis: {design: margin}``): the handoff design's certified sets and carried
walls (5b), unchanged, and every u-row of an exit cell (ECLF, ECBF of the faces, carried
walls, velocity and input rows) robust to landmark errors of radius ``rho_design`` and
acceleration errors of radius ``delta_design`` over the cell's certified set: the exact
worst case ``rho sum_j ||K1_j^T w||_1 + delta ||w||_1`` (the model's ``with_errors``). The
radii: a fraction (``margin_fraction``) of the cell's largest radii
(``synthesis/margins_order2.py``: ``rho*`` by Charnes-Cooper on a bound, a certified lower
bound), or absolute radii from the map; the ECLF gets room half-way to ``rho*`` so that
progress stays strict under the design errors; progress first as in the handoff design,
under the same robust rows. Goal cells keep the handoff design's nominal rows with
``rho_design = 0``: at the goal vertex the rows force ``rho* = delta* = 0`` (4f)."""

from __future__ import annotations

from ...vocab import GOAL, MARGIN, OPTIMAL
from ..margins import Margins
from ..margins_order2 import Radii2
from .handoff import HandoffDesign
from .margin import _progress_rho, _radii


class HandoffMarginDesign(HandoffDesign):
    name = MARGIN

    def solve(self, setup, cell, local, frame, prepared):
        walls, entries = prepared
        Q, carried = self.in_frame(entries[cell.id], walls[cell.id], frame)
        if len(Q.vertices) <= 4 or local.mode == GOAL:  # the handoff design's answer
            res, mg = super().solve(setup, cell, local, frame, prepared)
            if local.mode == GOAL:
                mg = Margins(0.0, 0.0, 0.0, 0.0, None, mg.violations)
            return res, mg
        model = setup.model
        from ...models.double_integrator import landmark_columns

        nominal = setup.nominal(local, frame, Q=Q, walls=carried)
        radii = Radii2(nominal, setup.cache, model.with_errors, landmark_columns)
        r_star, rho_d, d_star, delta_d, bad = _radii(radii, setup.syn, local.id, nominal.frame,
                                                     model.order)
        if bad and bad[0]["family"] == "landmark_error" and radii.feasible(rho_d, delta_d):
            # the map's absolute radius lies above the Charnes-Cooper bound but the exact
            # rows admit it: it is the cell's certified radius (progress keeps the
            # progress-first margin only)
            r_star, bad = rho_d, []
        rho_p = _progress_rho(rho_d, r_star)

        def build(weights):
            return model.with_errors(setup.nominal(local, frame, weights=weights, Q=Q,
                                                   walls=carried), rho_d, delta_d, rho_p)

        best = setup.solve(build({"S_l": 1.0}), tiebreak=False)
        s_star = float(best.block("S_l")[0]) if best.theta is not None else 0.0
        if best.status != OPTIMAL or not s_star < 0:
            res = setup.solve(build({"S_l": 1.0}))
        else:
            prob = build(setup.weights)
            prob.ub[prob.layout.blocks["S_l"]] = setup.syn.margin_fraction * s_star
            res = setup.solve(prob)
        if bad:
            res.status = "infeasible"
        return res, Margins(r_star, rho_d, d_star, delta_d, None, bad)


HANDOFF_MARGIN_DESIGN = HandoffMarginDesign()
