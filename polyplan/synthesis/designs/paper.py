"""The paper's design (FORMULATION 4a / 4b): one LP per cell and its tie-break. For a model
with radii (the single integrator) every exit cell also reports its largest error radii
``rho*``, ``delta*`` (4d), and every goal cell how far its equilibrium moves per error."""

from __future__ import annotations

from ...vocab import GOAL, PAPER
from ..margins import Radii, goal_margins
from .base import Design, Margins


class PaperDesign(Design):
    name = PAPER

    def solve(self, setup, cell, local, frame, prepared):
        nominal = setup.nominal(local, frame)
        res = setup.solve(nominal)
        if not setup.model.radii:
            return res, Margins()
        if local.mode == GOAL:
            return res, goal_margins(res)
        radii = Radii(nominal, setup.cache, setup.syn.solver)
        return res, Margins(radii.rho_max(0.0), 0.0, radii.delta_max(0.0), 0.0)


PAPER_DESIGN = PaperDesign()
