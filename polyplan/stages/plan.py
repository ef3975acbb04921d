"""The plan stage: one exit face per cell (towards the goal, or around the patrol cycle)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..pipeline.stage import Stage, figure, json_bytes, plots, read_json
from ..vocab import GOAL

if TYPE_CHECKING:
    from ..config import FiguresSpec, MapConfig, ObjectiveSpec
    from ..geometry.polygon import Environment
    from ..planning import Plan


@dataclass(frozen=True)
class Settings:
    name: str
    environment: Environment  # patrol around a hole: where the hole is
    objective: ObjectiveSpec
    figures: FiguresSpec

    @classmethod
    def from_map(cls, cfg: MapConfig) -> Settings:
        return cls(cfg.name, cfg.environment, cfg.objective, cfg.spec.figures)


def compute(s: Settings, up: dict[str, Any], ctx) -> Plan:
    from ..memo import once
    from ..planning import make_plan

    # the plan validation computed, if any (memo.py)
    return once(make_plan, up["decompose"], s.environment, s.objective)


def files(s: Settings, plan: Plan, up: dict[str, Any]) -> dict[str, bytes]:
    from .. import artifacts
    from ..gcpause import paused

    dec = up["decompose"]
    with paused():  # the figure's objects on top of the map's: collections that free nothing
        return {
            "plan.json": json_bytes(artifacts.plan_to_json(plan, dec)),
            **figure(s, "plan", lambda: plots.plan_figure(s.environment, dec, plan, s.name)),
        }


def load(folder: Path) -> Plan:
    from .. import artifacts

    return artifacts.plan_from_json(read_json(folder / "plan.json"))


def counts(plan: Plan) -> dict[str, Any]:
    return {"cells": len(plan.cells), "goal_cells": sum(p.mode == GOAL for p in plan.cells),
            "cycle_cells": len(plan.cycle or ())}


STAGE = Stage(
    name="plan",
    requires=("decompose",),
    settings=Settings.from_map,
    compute=compute,
    files=files,
    load=load,
    counts=counts,
    help="choose one exit face per cell (towards the goal, or around the patrol cycle)",
    command="""Give every cell of MAP one exit face (runs decompose first if needed).

    Writes plan/plan.json (per cell: mode, exit face, next cell, goal vertex) and
    plan/plan.png.
    """,
)
