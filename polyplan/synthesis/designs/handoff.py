"""The handoff design (FORMULATION 5b, the second-order default): the rows of 4b over each
cell's certified set ``E``, with an ECBF row per wall carried in from the next cell
(``synthesis/entry.py``), so that the states leaving a cell lie in the next cell's set.
Progress first: an exit cell's best ECLF slack ``S_l*`` is found alone, and the design keeps
``S_l <= margin_fraction * S_l*`` (strictly negative: the exit is reached in finite time)
while it minimizes the usual objective. Written for a model that hands off (the double
integrator)."""

from __future__ import annotations

import numpy as np

from ...cellspec import cell_specs
from ...errors import DesignError
from ...frame import snap
from ...models import model_for
from ...vocab import GOAL, HANDOFF, INFEASIBLE, OPTIMAL
from ..entry import carry_walls, entry_sets, propagation_order, vertices
from ..margins import Margins
from ..robust import Polytope
from .base import Design


class HandoffDesign(Design):
    name = HANDOFF

    def shared(self, dec, plan, spec):
        """Every cell's walls (carried from the goal or cycle outwards, to a fixed point)."""
        vel = model_for(spec.dynamics.order).velocity_set(spec.dynamics)
        walls, done = carry_walls(cell_specs(dec, plan), propagation_order(plan), vel.A,
                                  vel.b, spec.gains.K_h)
        if not done:
            raise DesignError("the handoff design's walls did not settle around the patrol "
                              "cycle: the cycle's corners need more room; add cells to it or "
                              "lower dynamics.velocity_bound", where="synthesis")
        return walls

    def prepare(self, setup, specs, shared):
        vel = setup.velocity_set
        return shared, entry_sets(specs, shared, vel.A, vel.b, setup.gains["K_h"],
                                  setup.gains["K_vel"])

    def entry(self, prepared, cell_id):
        return prepared[1].get(cell_id)

    @staticmethod
    def in_frame(entry, walls, frame):
        """The cell's certified set (a ``Polytope``) and its carried walls ``(a, b)`` in its
        frame, rounded to the frame's grid (:mod:`polyplan.frame`)."""
        G, h = (snap(a) for a in entry.in_frame(frame))
        Q = Polytope(G, h, vertices(G, h, float(np.max(np.abs(h)))))
        carried = tuple((snap(w.a), float(snap((w.b - float(w.a @ frame.origin)) * frame.inverse)))
                        for w in walls if w.carried)
        return Q, carried

    def solve(self, setup, cell, local, frame, prepared):
        walls, entries = prepared
        Q, carried = self.in_frame(entries[cell.id], walls[cell.id], frame)

        empty = len(Q.vertices) <= 4  # no interior in (x, v)

        def build(weights):
            if empty:  # nothing to be robust over: the rows over cell x velocity set, to
                # report (the cell is infeasible below)
                return setup.nominal(local, frame, weights=weights)
            return setup.nominal(local, frame, weights=weights, Q=Q, walls=carried)

        if local.mode == GOAL or empty:
            res = setup.solve(build(setup.weights))
        else:
            best = setup.solve(build({"S_l": 1.0}), tiebreak=False)  # its optimum, not gains
            s_star = float(best.block("S_l")[0])
            if best.status != OPTIMAL or not s_star < 0:  # no progress: its gains are the
                res = setup.solve(build({"S_l": 1.0}))  # answer, unique (the tie-break, 4c)
            else:
                prob = build(setup.weights)
                prob.ub[prob.layout.blocks["S_l"]] = setup.syn.margin_fraction * s_star
                res = setup.solve(prob)
        mg = Margins()
        if empty:
            res.status = INFEASIBLE
            mg.violations.append({
                "family": "handoff", "index": None, "amount": 0.0, "vertex": None,
                "hint": "lower dynamics.velocity_bound or split the cell",
                "message": f"cell {cell.id}: its certified set is empty or flat (the walls "
                           "carried from the cells after it leave it no states): lower "
                           "dynamics.velocity_bound or split the cell"})
        return res, mg


HANDOFF_DESIGN = HandoffDesign()
