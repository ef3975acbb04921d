"""The synthesize stage: the robust LP of every cell (CasADi conic, HiGHS), ties broken."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import DesignError
from ..pipeline.stage import (
    RunContext,
    Stage,
    figure,
    json_bytes,
    plots,
    read_json,
    summaries,
    wording,
)
from ..vocab import GOAL, MARGIN, OPTIMAL

if TYPE_CHECKING:
    from ..config import DynamicsSpec, FiguresSpec, GainsSpec, MapConfig, SynthesisSpec
    from ..geometry.polygon import Environment
    from ..synthesis.design import Controllers


@dataclass(frozen=True)
class Settings:
    """Passed as the ``spec`` of :func:`~polyplan.synthesis.design.design` (which reads
    ``dynamics``, ``gains`` and ``synthesis``)."""

    name: str
    environment: Environment  # the figures' map
    dynamics: DynamicsSpec
    gains: GainsSpec
    synthesis: SynthesisSpec
    figures: FiguresSpec
    # decomposition.refine and .max_cells: what the failure line says refinement would do
    refine: bool = wording(True)
    max_cells: int = wording(100_000)

    @classmethod
    def from_map(cls, cfg: MapConfig) -> Settings:
        sp = cfg.spec
        return cls(cfg.name, cfg.environment, sp.dynamics, sp.gains, sp.synthesis, sp.figures,
                   sp.decomposition.refine, sp.decomposition.max_cells)


def compute(s: Settings, up: dict[str, Any], ctx: RunContext) -> Controllers:
    from ..synthesis.parallel import design_cluster, design_parallel

    try:
        if ctx.scheduler is not None:
            return design_cluster(s.name, up["decompose"], up["plan"], s, ctx.scheduler,
                                  progress=ctx.progress)
        return design_parallel(s.name, up["decompose"], up["plan"], s, ctx.jobs,
                               progress=ctx.progress)
    except DesignError as err:  # a solver failure: name the map
        raise err.located(s.name) from None


def radius_figure(s, dec, ctrl: Controllers) -> dict[str, bytes]:
    """With certified sets (the handoff design): the speed certified in every direction
    (``start_speed``, 5b). Else, for a model with radii (first order): the map coloured by
    each cell's design radius (margin design) or its largest radius (paper design),
    FORMULATION 4d; goal cells (0 by design; a goal region has its own radius) are
    hatched. ``s``: settings with ``name``, ``environment`` and ``figures``."""
    if any(c.entry_set is not None for c in ctrl.cells):
        return figure(s, "start_speed", lambda: plots.start_speed_figure(
            s.environment, dec, ctrl, s.name))
    if not ctrl.model.radii:
        return {}
    import numpy as np

    margin = ctrl.design == MARGIN
    vals = np.array([np.nan if c.status != OPTIMAL else
                     (c.rho_design if margin else (c.rho_max or 0.0)) for c in ctrl.cells])
    label = ("rho_design (landmark error tolerated, map units)" if margin
             else "rho* (largest landmark error any gains could tolerate, map units)")
    goals = [c.spec.id for c in ctrl.cells if c.spec.mode == GOAL]
    return figure(s, "rho_design", lambda: plots.value_map_figure(
        s.environment, dec, vals, label, s.name, goals))


def files(s: Settings, ctrl: Controllers, up: dict[str, Any]) -> dict[str, bytes]:
    from .. import artifacts

    return {
        "controllers.json": json_bytes(artifacts.controllers_to_json(ctrl)),
        "summary.md": summary(s, ctrl).encode(),
        **radius_figure(s, up["decompose"], ctrl),
    }


def load(folder: Path) -> Controllers:
    from .. import artifacts

    return artifacts.controllers_from_json(read_json(folder / "controllers.json"))


def counts(ctrl: Controllers) -> dict[str, Any]:
    return {"cells": len(ctrl.cells), "optimal": sum(c.status == OPTIMAL for c in ctrl.cells),
            "infeasible": len(ctrl.infeasible)}


def summary(s: Settings, ctrl: Controllers) -> str:
    return summaries.synthesis_summary(ctrl)


def verdict(s: Settings, ctrl: Controllers, ctx: RunContext) -> None:
    bad = ctrl.infeasible
    if bad and not ctx.allow_infeasible and not ctx.refining:
        first = bad[0].violations[0]["message"] if bad[0].violations else (
            f"cell {bad[0].spec.id}: the solver finds the LP infeasible, but no constraint "
            "fails measurably at the cell's vertices (numerically ill-posed: gains, bounds "
            "and map size of very different magnitudes)")
        from ..refine import refine_hint

        hint = refine_hint(ctrl.design, None, ctrl=ctrl, enabled=s.refine,
                           max_cells=s.max_cells)
        raise DesignError(f"{len(bad)} of {len(ctrl.cells)} cells are infeasible (see "
                          f"synthesize/summary.md); first: {first}; {hint}; "
                          "--allow-infeasible continues anyway", where=s.name)


STAGE = Stage(
    name="synthesize",
    requires=("decompose", "plan"),
    settings=Settings.from_map,
    compute=compute,
    files=files,
    load=load,
    counts=counts,
    summary=summary,
    verdict=verdict,
    help="solve the robust LP of every cell (CasADi conic, HiGHS) and break ties",
    command="""Solve the robust LP of every cell of MAP (runs decompose and plan if needed).

    Checks first that the gains stabilize their transversal dynamics. Writes
    synthesize/controllers.json (FORMULATION 9) and synthesize/summary.md. Exits 1 if a
    cell is infeasible (the summary says which constraint fails where, and what to change),
    unless --allow-infeasible.
    """,
)
