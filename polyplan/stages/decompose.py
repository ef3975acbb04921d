"""The decompose stage: the free space -> strictly convex, conforming cells."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..pipeline.stage import Stage, figure, json_bytes, plots, read_json, summaries
from ..vocab import STABILIZE

if TYPE_CHECKING:
    from ..config import FiguresSpec, MapConfig
    from ..geometry.decompose import Decomposition
    from ..geometry.polygon import Environment


@dataclass(frozen=True)
class Settings:
    name: str
    environment: Environment  # cleaned (and shrunk by robot.radius)
    method: str
    goal: tuple[float, float] | None  # the stabilize goal (cells are split at it)
    cells: tuple | None  # decomposition.cells: the user's cells, or None
    min_angle: float
    max_cell_diameter: float | None
    figures: FiguresSpec
    #: the goal region's radius (``auto`` or a length), or None: the goal is a vertex
    goal_radius: float | str | None = None
    #: the largest radius ``auto`` may take (what the gains can drive: FORMULATION 4e)
    goal_radius_limit: float | None = None

    @classmethod
    def from_map(cls, cfg: MapConfig) -> Settings:
        d = cfg.spec.decomposition
        return cls(cfg.name, cfg.environment, d.method,
                   cfg.objective.goal if cfg.objective.kind == STABILIZE else None,
                   None if d.cells is None else tuple(d.cells), d.min_angle,
                   d.max_cell_diameter, cfg.spec.figures, cfg.spec.goal_region,
                   cfg.spec.goal_radius_limit)


def compute(s: Settings, up: dict[str, Any], ctx) -> Decomposition:
    from ..geometry.decompose import decompose
    from ..memo import once

    user = None if s.cells is None else [(f"decomposition.cells[{i}]", c)
                                         for i, c in enumerate(s.cells)]
    # the decomposition validation computed, if any (memo.py)
    return once(decompose, s.environment, s.method, s.goal, user, s.min_angle,
                s.max_cell_diameter, s.goal_radius, s.goal_radius_limit)


def files(s: Settings, dec: Decomposition, up: dict[str, Any]) -> dict[str, bytes]:
    from .. import artifacts
    from ..gcpause import paused

    with paused():  # the figure's objects on top of the map's: collections that free nothing
        return {
            "cells.json": json_bytes(artifacts.decomposition_to_json(dec, s.environment)),
            "summary.md": summary(s, dec).encode(),
            **figure(s, "cells", lambda: plots.cells_figure(s.environment, dec, s.name)),
        }


def load(folder: Path) -> Decomposition:
    from .. import artifacts

    return artifacts.decomposition_from_json(read_json(folder / "cells.json"))


def counts(dec: Decomposition) -> dict[str, Any]:
    return {"cells": len(dec.cells), "vertices": len(dec.vertices),
            "shared_faces": len(dec.adjacency)}


def summary(s: Settings, dec: Decomposition) -> str:
    return summaries.decomposition_summary(s.name, s.environment, dec)


STAGE = Stage(
    name="decompose",
    requires=(),
    settings=Settings.from_map,
    compute=compute,
    files=files,
    load=load,
    counts=counts,
    summary=summary,
    help="partition the free space into strictly convex, conforming cells",
    command="""Partition the free space of MAP into strictly convex cells.

    Writes decompose/cells.json (vertices, cells as CCW vertex ids, adjacency) and
    decompose/cells.png.
    """,
)
