"""The refine stage: the cells that are infeasible or not certified are split and solved
again (only the touched cells); its value is the final design the later stages use."""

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
    relabel,
    summaries,
)
from .check import uncertified
from .synthesize import radius_figure

if TYPE_CHECKING:
    from ..config import (
        DynamicsSpec,
        FiguresSpec,
        GainsSpec,
        MapConfig,
        ObjectiveSpec,
        SynthesisSpec,
    )
    from ..geometry.polygon import Environment
    from ..refine import Refinement


@dataclass(frozen=True)
class Settings:
    """Passed as the ``spec`` of :func:`~polyplan.refine.refine` (which reads
    ``synthesis``, and redesigns the cut cells with ``dynamics``, ``gains``, ``synthesis``)."""

    name: str
    environment: Environment
    objective: ObjectiveSpec  # the new cells are planned again
    dynamics: DynamicsSpec
    gains: GainsSpec
    synthesis: SynthesisSpec
    enabled: bool  # decomposition.refine
    max_rounds: int
    min_cell_size: float  # decomposition.min_cell_size, default 1e-3 of the map's size
    max_cells: int
    figures: FiguresSpec

    @classmethod
    def from_map(cls, cfg: MapConfig) -> Settings:
        sp, d = cfg.spec, cfg.spec.decomposition
        size = d.min_cell_size if d.min_cell_size is not None else 1e-3 * cfg.environment.scale
        return cls(cfg.name, cfg.environment, cfg.objective, sp.dynamics, sp.gains,
                   sp.synthesis, d.refine, d.max_rounds, size, d.max_cells, sp.figures)


def compute(s: Settings, up: dict[str, Any], ctx: RunContext) -> Refinement:
    from ..refine import refine

    try:
        return refine(s.name, s.environment, s.objective, s, up["decompose"], up["plan"],
                      up["synthesize"], up["check"], enabled=s.enabled,
                      max_rounds=s.max_rounds, min_cell_size=s.min_cell_size,
                      max_cells=s.max_cells, progress=relabel(ctx.progress, "refine"))
    except DesignError as err:
        raise err.located(s.name) from None


def files(s: Settings, ref: Refinement, up: dict[str, Any]) -> dict[str, bytes]:
    from .. import artifacts

    dec = ref.decomposition
    out = {
        "refinement.json": json_bytes(_refinement_json(ref)),
        "cells.json": json_bytes(artifacts.decomposition_to_json(dec, s.environment)),
        "plan.json": json_bytes(artifacts.plan_to_json(ref.plan, dec)),
        "controllers.json": json_bytes(artifacts.controllers_to_json(ref.controllers)),
        "check.json": json_bytes(artifacts.check_to_json(s.name, ref.check)),
        "summary.md": summary(s, ref).encode(),
    }
    if ref.rounds:
        out.update(figure(s, "cells", lambda: plots.refinement_figure(
            s.environment, up["decompose"], ref, s.name)))
        out.update(radius_figure(s, dec, ref.controllers))
    return out


def _refinement_json(ref: Refinement) -> dict:
    """``refinement.json``: the artifact's fields, and ``stop``, the stop as one line."""
    from .. import artifacts

    return {**artifacts.refinement_to_json(ref), "stop": ref.stop_reason}


def load(folder: Path) -> Refinement:
    from .. import artifacts

    dec = artifacts.decomposition_from_json(read_json(folder / "cells.json"))
    data = read_json(folder / "refinement.json")
    ref = artifacts.refinement_from(
        data, dec,
        artifacts.plan_from_json(read_json(folder / "plan.json")),
        artifacts.controllers_from_json(read_json(folder / "controllers.json")),
        artifacts.check_from_json(read_json(folder / "check.json")))
    ref.stop_reason = str(data.get("stop", ""))
    return ref


def counts(ref: Refinement) -> dict[str, Any]:
    return {"rounds": ref.rounds, "cells_before": ref.cells_before,
            "cells": len(ref.decomposition.cells),
            "certified": len(ref.check.certificates) - len(ref.check.failed)}


def summary(s: Settings, ref: Refinement) -> str:
    return summaries.refine_summary(s.name, ref)


def verdict(s: Settings, ref: Refinement, ctx: RunContext) -> None:
    from ..refine import stop_line

    failed = uncertified(ref.check, ctx)
    if failed:
        why = dict(ref.unresolved)
        c = failed[0]
        after = (f" after {ref.rounds} refinement round(s)" if ref.enabled
                 else " (decomposition.refine is off)")
        stop = stop_line(ref, max_rounds=s.max_rounds, min_cell_size=s.min_cell_size,
                         max_cells=s.max_cells) if ref.enabled else ""
        # a stop that explains the whole map is the line; the others add the first failure
        first = ("" if ref.stopped in ("depth", "stalled", "solver")
                 else f"; first: {why.get(c.cell, c.cell)}")
        head = (f"{len(failed)} of {len(ref.controllers.cells)} cell(s) not certified{after} "
                f"(see refine/summary.md)")
        if not stop:
            raise DesignError(f"{head}; first: {why.get(c.cell, c.cell)}", where=s.name)
        raise DesignError(f"{head}: {stop}{first}", where=s.name)


def final(up: dict[str, Any]):
    """The design the later stages use: the refine stage's decomposition, plan, controllers
    and check."""
    ref = up["refine"]
    return ref.decomposition, ref.plan, ref.controllers, ref.check


STAGE = Stage(
    name="refine",
    requires=("decompose", "plan", "synthesize", "check"),
    settings=Settings.from_map,
    compute=compute,
    files=files,
    load=load,
    counts=counts,
    summary=summary,
    verdict=verdict,
    takes_verdicts=lambda s: s.enabled,  # synthesize's and check's failures are its input
    help="split the cells that are infeasible or not certified; redo only the touched cells",
    command="""Split the cells of MAP that are infeasible or not certified, and try again.

    Runs decompose, plan, synthesize and check first (their failures are refine's input,
    not errors). Only the cells that changed are solved again. Writes refine/refinement.json
    (rounds, every split and why, what still fails), the final cells.json, plan.json,
    controllers.json and check.json, summary.md and cells.png. Exits 1 if a cell is still
    not certified. decomposition.refine: false turns it off.
    """,
)
